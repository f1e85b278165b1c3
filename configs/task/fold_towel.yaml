defaults:
  - robot_schema
  - _self_
name: fold_towel
shaped_reward: false
# chunk positions relative to the current tool positions (critics and learned policies whose own
# chunk_frame is null)
chunk_frame: relative
