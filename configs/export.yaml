# rerank-export: write a dataset in a format other tools read (rl/data/formats/).
#   rerank-export dataset=data/lift_scripted format=lerobot out=data/lift_scripted_lerobot
#   rerank-export dataset=data/lift_scripted format=minari out=data/minari
# LeRobot: out= is the dataset folder (meta/, data/). Minari: out= is a datasets root (null:
# $MINARI_DATASETS_PATH or ~/.minari/datasets); the dataset is <out>/<minari.dataset_id>.
# What the format has no place for (decision rows, simulator states, variants, episode ids, the
# manifest) goes to a side file (meta/chunk_rerank.json for LeRobot, chunk_rerank.json next to
# Minari's data/), which rerank-import reads; side_data=false leaves it out and lists what is dropped.
# every setting, its default and meaning: rl/data/formats/config.py ExportConfig (or: rerank-export --cfg job)
defaults:
  - export_schema
  - _self_

hydra:
  run:
    dir: outputs/export/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
