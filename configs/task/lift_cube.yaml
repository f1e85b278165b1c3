name: lift_cube
shaped_reward: false
