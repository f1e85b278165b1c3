# rerank-collect: run a base policy on a task and record rewarded episodes.
#   rerank-collect task=lift_cube policy=scripted episodes=200 workers=2 out=data/lift_scripted seed=0
# every setting, its default and meaning: rl/data/config.py CollectConfig (or: rerank-collect --cfg job)
defaults:
  - collect_schema
  - task: lift_cube
  - policy: scripted
  - _self_

hydra:
  run:
    dir: outputs/collect/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/collect/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
