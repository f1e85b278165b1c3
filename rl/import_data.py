"""``rerank-import``: read a LeRobot v3.0 or Minari dataset into a dataset folder (see :mod:`rl.data.formats`).

    rerank-import format=lerobot path=data/lift_scripted_lerobot out=data/lift_from_lerobot

(The module is not called ``import`` because that is a Python keyword.) The importer is imported
only once the config has been composed and checked (:func:`rl.cli.hydra_command`).
"""

from rl.cli import hydra_command

main = hydra_command("import", "rl.data.formats:import_dataset", "rerank-import")

if __name__ == "__main__":
    main()
