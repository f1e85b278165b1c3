# Conditional flow-matching chunk policy (rl/policies/flow/). Every field, its meaning and its
# default: rl.schemas.FlowPolicyConfig, i.e. the training fields of rl.policies.flow.FlowConfig plus
# `checkpoint` (the .pt to load; training writes one) and `temperature` (of the sampling noise).
defaults:
  - flow_schema
  - _self_
