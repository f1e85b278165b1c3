# every setting, its default and meaning: rl/envs/config.py RobotTaskConfig
defaults:
  - robot_schema
  - _self_
name: lift_cube
# Chunk positions relative to the cube (its position in the policy camera frame): the frame in
# which critics (and learned policies) whose own chunk_frame is null see this task's chunks; the
# best of absolute / relative / object on held-out lift data (docs/architecture.md).
chunk_frame: object
object_block: cube_pos_camera
