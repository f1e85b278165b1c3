# Any gymnasium environment through torchrl's GymEnv (rl/envs/gym_env.py): Box observations
# flattened into ("observation", "state"), Box actions, chunks as long as the policy makes them, no DIK.
#   rerank-collect task=gym task.id=Pendulum-v1 policy=sb3 policy.path=ppo.zip episodes=50 out=data/pendulum_ppo
# Datasets and critics record the task as "gym:<id>". Gym envs have no variants (variant 0 is both
# seen and unseen); MuJoCo-backed envs save and restore their simulator state (branched evaluation,
# videos), others do not; an SB3 agent replans every step.
defaults:
  - gym_schema
  - _self_
name: gym
id: ???                   # a gymnasium id, e.g. Pendulum-v1, or module:Id for another package's envs
max_episode_steps: null   # null: the env's own TimeLimit (required when it has none)
# auto: info["is_success"] when the env reports it, else no success signal (arms are judged by
# return); terminated: reaching a terminal state before the time limit (goal-reaching envs only);
# info; none. See rl/envs/gym_env.py.
success: auto
