# The task's scripted stochastic chunk policy.
name: scripted
_target_: rl.policies.scripted.make_scripted
task_name: ${task.name}
noise: 1.0
chunk_len: 16
