# every setting, its default and meaning: rl/envs/config.py RobotTaskConfig
defaults:
  - robot_schema
  - _self_
name: fold_towel
# chunk positions relative to the current tool positions (critics and learned policies whose own
# chunk_frame is null)
chunk_frame: relative
