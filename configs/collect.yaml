# rerank-collect: run a base policy on a task and record rewarded episodes.
#   rerank-collect task=lift_cube policy=scripted episodes=200 workers=2 out=data/lift_scripted seed=0
defaults:
  - task: lift_cube
  - policy: scripted
  - _self_

episodes: 200
workers: 2            # parallel processes
envs_per_worker: 8    # simulations stepped together inside one env step
variant_set: seen     # seen | unseen
out: data/${task.name}_${policy.name}
seed: 0
gamma: 0.99
replan_every: 8       # execute the first k steps of each T-step chunk, then decide again
shard_episodes: 8     # whole episodes committed per shard
overwrite: false      # a different config in an existing folder is an error unless true
progress: true
torch_threads: 1

hydra:
  run:
    dir: outputs/collect/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/collect/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
