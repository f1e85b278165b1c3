"""``rerank-collect``: record rewarded episodes of a base policy (see :mod:`rl.data.collection`).

    rerank-collect task=lift_cube policy=scripted episodes=200 workers=2 out=data/lift_scripted seed=0

The collector is named as a string: it (and torch, torchrl, MuJoCo with it) is imported only once
the config has been composed and checked (:func:`rl.cli.hydra_command`).
"""

from rl.cli import hydra_command

main = hydra_command("collect", "rl.data.collection:collect", "rerank-collect")

if __name__ == "__main__":
    main()
