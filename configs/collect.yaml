# rerank-collect: run a base policy on a task and record rewarded episodes.
#   rerank-collect task=lift_cube policy=scripted episodes=200 workers=2 out=data/lift_scripted seed=0
defaults:
  - collect_schema
  - task: lift_cube
  - policy: scripted
  - _self_

episodes: 200
workers: 2            # parallel processes (worker 0 runs in the collector's own process)
# Simulations stepped together inside one env step. Each step has a fixed cost of several ms
# (the policy call, DIK's iterations, torchrl) whatever the batch, next to ~0.25 ms of physics
# per simulation (lift_cube), so a large batch is what lets a worker keep up with its physics:
# on lift_cube 8 -> 128 envs raised collector throughput about 2x; 128 -> 256 raised physics'
# share of a worker's wall time from ~0.74 to ~0.78 (issue #16; 512: ~0.79, for twice the
# episodes a kill can lose), its own mj_step staying at ~0.94 of a hot single simulator's.
# Slots with no episode left cost no physics. Lower it for very few episodes or memory-heavy tasks.
envs_per_worker: 256
# Start a slot's next episode only at the next multiple of replan_every, so that all slots
# decide together: one policy call per replan_every steps instead of about one per step for
# scattered subsets (a slot idles replan_every/2 steps per episode on average, without physics).
align_decisions: true
variant_set: seen     # seen | unseen
out: data/${task.name}_${policy.name}
seed: 0
gamma: 0.99
replan_every: 8       # execute the first k steps of each T-step chunk, then decide again
# Whole episodes committed per shard. Writing a shard costs ~1 ms per table column whatever its
# size, so small shards cost the collector ~10%; a kill loses the episodes in flight (up to
# envs_per_worker per worker) and the uncommitted ones, so 32 adds little to that.
shard_episodes: 32
overwrite: false      # a different config in an existing folder is an error unless true
progress: true
torch_threads: auto      # auto: the usable cores shared among the workers, at least 1 (rl/threads.py); or an integer
# auto | fork | spawn. auto forks on Linux when each worker gets 1 torch thread: a spawned worker spends 3-4 s
# importing torch and torchrl before its first step, a forked one starts at once.
worker_start: auto
# local: worker processes on this machine. ray: one Ray task per worker, on a Ray started here
# (ray.address null) or a cluster (auto / HOST:PORT); workers send results to this process, which
# writes them, so the nodes need no shared filesystem (docs/scaling.md).
backend: local
ray:
  address: null           # null: start Ray here (ray.num_cpus CPUs); auto: this node's cluster; HOST:PORT: that cluster's head
  num_cpus: null
  cpus_per_worker: 1
  memory_per_worker_mb: null
  resources_per_worker: {}
  max_retries: 3          # a worker whose process or node dies is re-run (its episodes are kept once)
  shared_filesystem: false  # collection: true when out= is the same folder on every node (workers write shards)
  progress_every_s: 0.5   # collection's bar: a worker reports its finished episodes at most this often (0: every episode, a message each for the driver)

hydra:
  run:
    dir: outputs/collect/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/collect/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
