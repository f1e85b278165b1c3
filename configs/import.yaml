# rerank-import: read a LeRobot v3.0 or Minari dataset into a dataset folder rerank-train-critic trains on.
#   rerank-import format=lerobot path=data/lift_scripted_lerobot out=data/lift_from_lerobot
#   rerank-import format=minari path=chunk-rerank/lift_scripted-v0 out=data/lift_from_minari
# A dataset exported by rerank-export comes back bit for bit (its side file holds the decision
# rows). Any other dataset with rewards is read from its frames; its decision rows are cut every
# replan_every steps with the next chunk_len actions as the chunk. The import prints, and writes to
# <out>/import_report.json, what it restored, filled in or left out.
defaults:
  - import_schema
  - _self_

format: ???            # lerobot | minari
path: ???              # lerobot: the dataset folder; minari: the dataset folder, or a dataset id under $MINARI_DATASETS_PATH
out: ???
overwrite: false
task: null             # the task name recorded in the manifest; null: the data's own (lerobot:<folder>, gym:<env id>, minari:<id>)
gamma: null            # null: the exported data's, else 0.99
chunk_len: null        # null: the exported data's decisions, else 16
replan_every: null     # null: the exported data's decisions, else 8
shard_episodes: 32

hydra:
  run:
    dir: outputs/import/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
