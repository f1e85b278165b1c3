# rerank-train-policy: behaviour-clone a flow-matching chunk policy on a collected dataset.
#   rerank-train-policy policy=flow dataset=data/lift_scripted
defaults:
  - train_policy_schema
  - policy: flow
  - _self_

dataset: ???
seed: 0
val_fraction: 0.1
success_only: false     # filtered BC: train on the successful episodes only
rows: decisions         # decisions: the chunks the data's policy sampled | steps: windows of executed targets at every step
progress: true
torch_threads: 2
out: null

hydra:
  run:
    dir: outputs/train_policy/${policy.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train_policy/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
