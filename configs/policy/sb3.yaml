# A Stable-Baselines3 agent (rl/policies/sb3.py) as a chunk policy of length 1.
#   rerank-collect task=gym task.id=Pendulum-v1 policy=sb3 policy.path=ppo.zip out=data/pendulum_ppo
defaults:
  - sb3_schema
  - _self_
name: sb3
path: ???                 # the .zip written by model.save()
algo: null                # ppo | a2c | sac | td3; null: detected from the zip
td3_noise_std: 0.1        # TD3/DDPG exploration std in the [-1, 1] action scale
device: cpu
