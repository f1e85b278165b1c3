# Any gymnasium environment through torchrl's GymEnv (rl/envs/gym_env.py): Box observations
# flattened into ("observation", "state"), Box actions, chunks as long as the policy makes them, no DIK.
#   rerank-collect task=gym task.id=Pendulum-v1 policy=sb3 policy.path=ppo.zip episodes=50 out=data/pendulum_ppo
# Datasets and critics record the task as "gym:<id>". Gym envs have no variants (variant 0 is both
# seen and unseen); MuJoCo-backed envs save and restore their simulator state (branched evaluation,
# videos), others do not; an SB3 agent replans every step.
# every setting, its default and meaning: rl/envs/config.py GymTaskConfig (task.id is required)
defaults:
  - gym_schema
  - _self_
