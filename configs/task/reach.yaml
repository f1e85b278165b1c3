defaults:
  - robot_schema
  - _self_
name: reach
shaped_reward: false
chunk_frame: relative
