# rerank-import: read a LeRobot v3.0 or Minari dataset into a dataset folder rerank-train-critic trains on.
#   rerank-import format=lerobot path=data/lift_scripted_lerobot out=data/lift_from_lerobot
#   rerank-import format=minari path=chunk-rerank/lift_scripted-v0 out=data/lift_from_minari
# A dataset exported by rerank-export comes back bit for bit (its side file holds the decision
# rows). Any other dataset with rewards is read from its frames; its decision rows are cut every
# replan_every steps with the next chunk_len actions as the chunk. The import prints, and writes to
# <out>/import_report.json, what it restored, filled in or left out.
# every setting, its default and meaning: rl/data/formats/config.py ImportConfig (or: rerank-import --cfg job)
defaults:
  - import_schema
  - _self_

hydra:
  run:
    dir: outputs/import/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
