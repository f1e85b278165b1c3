# The task's scripted stochastic chunk policy.
defaults:
  - scripted_schema
  - _self_
name: scripted
_target_: rl.policies.scripted.make_scripted
task_name: ${task.name}
noise: 1.0
chunk_len: 16
