name: reach
shaped_reward: false
