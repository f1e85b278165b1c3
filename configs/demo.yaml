# rerank-demo: the whole idea on a laptop in minutes. Each stage reads the previous stage's
# files, so any stage can be rerun alone:  rerank-demo stages=[eval]
defaults:
  - task: lift_cube
  - policy: scripted
  - _self_

out: outputs/demo
stages: [collect, train, eval]
force: false              # redo stages whose outputs exist
workers: 2
envs_per_worker: 8
seed: 0
collect:
  episodes: 800           # seen variants
train:
  critic: mc
  epochs: 50
  overrides:              # chosen on seen-variant validation splits (docs/architecture.md)
    chunk_frame: object
    object_block: cube_pos_camera
    loss: hl_gauss
eval:
  episodes: 100           # unseen variants, paired
  n: [4, 16]
  oracle_samples: 4
  modes: [online, offline]
