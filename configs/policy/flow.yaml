# Conditional flow-matching chunk policy (rl/policies/flow/). Every field, its meaning and its
# default: rl.policies.flow.FlowConfig (training and sampling: network size, chunk frame, steps,
# temperature), plus `checkpoint` (the .pt to load, written by rerank-train-policy). A loaded
# policy keeps its trained fields; `temperature` and `device` given here apply to it.
#   rerank-train-policy policy=flow dataset=data/lift_scripted
#   rerank-collect policy=flow policy.checkpoint=PATH/policy.pt policy.temperature=0.5
defaults:
  - flow_schema
  - _self_
