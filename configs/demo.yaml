# rerank-demo: the whole idea on a laptop in minutes. Each stage reads the previous stage's
# files, so any stage can be rerun alone:  rerank-demo stages=[eval]
# every setting, its default and meaning: rerank/config.py DemoConfig (or: rerank-demo --cfg job)
defaults:
  - demo_schema
  - task: lift_cube
  - policy: scripted
  - _self_
