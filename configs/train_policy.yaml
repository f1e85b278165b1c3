# rerank-train-policy: behaviour-clone a flow-matching chunk policy on a collected dataset.
#   rerank-train-policy policy=flow dataset=data/lift_scripted
#   fine-tune a trained flow on the successful episodes of other data (its weights and normalisers kept):
#   rerank-train-policy policy=flow dataset=data/lift_reranked init=PATH/policy.pt bc.filter=success policy.epochs=30 policy.lr=3e-4
# every setting, its default and meaning: rl/data/config.py TrainPolicyConfig, the policy's own in
# configs/policy/<name>.yaml (or: rerank-train-policy --cfg job)
defaults:
  - train_policy_schema
  - policy: flow
  - _self_

hydra:
  run:
    dir: outputs/train_policy/${policy.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train_policy/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
