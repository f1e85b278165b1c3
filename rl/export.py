"""``rerank-export``: write a dataset as a LeRobot v3.0 or Minari dataset (see :mod:`rl.data.formats`).

    rerank-export dataset=data/lift_scripted format=lerobot out=data/lift_scripted_lerobot

The exporter is imported only once the config has been composed and checked (:func:`rl.cli.hydra_command`).
"""

from rl.cli import hydra_command

main = hydra_command("export", "rl.data.formats:export_dataset", "rerank-export")

if __name__ == "__main__":
    main()
