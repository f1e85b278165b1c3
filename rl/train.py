"""``rerank-train-critic`` and ``rerank-train-policy``: the Hydra training commands.

    rerank-train-critic critic=mc dataset=data/lift_scripted
    rerank-train-policy policy=flow dataset=data/lift_scripted

The work is done by :func:`rl.critics.fit.train_critic_from_config` and
:func:`rl.data.imitation.train_policy_from_config`, each imported only once the config has been
composed and checked (:func:`rl.cli.hydra_command`), and called with the command's schema
instance (:class:`~rl.critics.train_config.TrainCriticConfig`, :class:`~rl.data.config.TrainPolicyConfig`).
"""

from rl.cli import hydra_command

train_critic_main = hydra_command("train_critic", "rl.critics.fit:train_critic_from_config", "rerank-train-critic")
train_policy_main = hydra_command("train_policy", "rl.data.imitation:train_policy_from_config", "rerank-train-policy")

if __name__ == "__main__":  # python -m rl.train is rerank-train-critic; rerank-train-policy has no module form
    train_critic_main()
