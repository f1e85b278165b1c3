# A Stable-Baselines3 agent (rl/policies/sb3.py) as a chunk policy of length 1.
#   rerank-collect task=gym task.id=Pendulum-v1 policy=sb3 policy.path=ppo.zip out=data/pendulum_ppo
# every setting, its default and meaning: rl/policies/config.py SB3PolicyConfig
defaults:
  - sb3_schema
  - _self_
