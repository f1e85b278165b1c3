name: fold_towel
shaped_reward: false
