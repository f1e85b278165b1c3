"""``rerank-export``: write a dataset as a LeRobot v3.0 or Minari dataset (see :mod:`rl.data.formats`).

    rerank-export dataset=data/lift_scripted format=lerobot out=data/lift_scripted_lerobot
"""

from rl.cli import hydra_command
from rl.data.formats import export_dataset

main = hydra_command("export", export_dataset, "rerank-export")

if __name__ == "__main__":
    main()
