# rerank-demo: the whole idea on a laptop in minutes. Each stage reads the previous stage's
# files, so any stage can be rerun alone:  rerank-demo stages=[eval]
defaults:
  - demo_schema
  - task: lift_cube
  - policy: scripted
  - _self_

out: outputs/demo
stages: [collect, train, eval]
force: false              # redo stages whose outputs exist
workers: 2
envs_per_worker: 8
backend: local            # local: worker processes here; ray: Ray tasks, set up by ray.* (its fields: configs/collect.yaml, docs/scaling.md)
seed: 0
collect:
  episodes: 800           # seen variants
train:
  critic: mc
  epochs: 50
  overrides: null         # critic fields, e.g. train.overrides={hidden_sizes: [64, 64]}, over the critic config's (the task's frame and HL-Gauss by default)
eval:
  episodes: 100           # unseen variants, paired
  n: [4, 16]
  oracle_samples: 4
  modes: [online, offline]
