"""``rerank-collect``: record rewarded episodes of a base policy (see :mod:`rl.data.collection`).

    rerank-collect task=lift_cube policy=scripted episodes=200 workers=2 out=data/lift_scripted seed=0
"""

from rl.cli import hydra_command
from rl.data.collection import collect

main = hydra_command("collect", collect, "rerank-collect")

if __name__ == "__main__":
    main()
