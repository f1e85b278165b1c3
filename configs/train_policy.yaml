# rerank-train-policy: behaviour-clone a flow-matching chunk policy on a collected dataset.
#   rerank-train-policy policy=flow dataset=data/lift_scripted
#   fine-tune a trained flow on the successful episodes of other data (its weights and normalisers kept):
#   rerank-train-policy policy=flow dataset=data/lift_reranked init=PATH/policy.pt bc.filter=success policy.epochs=30 policy.lr=3e-4
defaults:
  - train_policy_schema
  - policy: flow
  - _self_

dataset: ???           # a dataset folder, or a list: 'dataset=[data/a,data/b]'
seed: 0
val_fraction: 0.1
success_only: false     # filtered BC: train on the successful episodes only (the same as bc.filter=success)
bc:                     # which episodes are imitated and how much each counts (rl.data.imitation)
  filter: all           # all | success | top_fraction (the top_fraction of episodes by discounted return)
  top_fraction: 0.5
  weighting: none       # none | exp_return: episode weight exp(beta * (R - max R)), normalised to mean 1
  beta: 10.0
init: null              # a flow policy.pt to fine-tune (its architecture, frame and normalisers) instead of a new one
rows: decisions         # decisions: the chunks the data's policy sampled | steps: windows of executed targets at every step
progress: true
torch_threads: auto      # auto: half the usable cores, at least 1 (training; rl/threads.py); or an integer
out: null

hydra:
  run:
    dir: outputs/train_policy/${policy.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train_policy/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
