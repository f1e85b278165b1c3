# rerank-render: render recorded episodes of a dataset by replaying their recorded joint commands
# (no policy needed), each as MP4, GIF and a frame strip, the executed chunk drawn at each decision.
#   rerank-render dataset=data/lift_scripted 'episodes=[0,1,2]'
# every setting, its default and meaning: rerank/config.py RenderConfig (or: rerank-render --cfg job)
defaults:
  - render_schema
  - _self_

hydra:
  run:
    dir: outputs/render/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
