# rerank-export: write a dataset in a format other tools read (rl/data/formats/).
#   rerank-export dataset=data/lift_scripted format=lerobot out=data/lift_scripted_lerobot
#   rerank-export dataset=data/lift_scripted format=minari out=data/minari
# LeRobot: out= is the dataset folder (meta/, data/). Minari: out= is a datasets root (null:
# $MINARI_DATASETS_PATH or ~/.minari/datasets); the dataset is <out>/<minari.dataset_id>.
# What the format has no place for (decision rows, simulator states, variants, episode ids, the
# manifest) goes to a side file (meta/chunk_rerank.json for LeRobot, chunk_rerank.json next to
# Minari's data/), which rerank-import reads; side_data=false leaves it out and lists what is dropped.
defaults:
  - export_schema
  - _self_

dataset: ???
format: ???            # lerobot | minari
out: null
overwrite: false       # replace an existing dataset of the same format at out
side_data: true
lerobot:
  fps: null            # null: the task's control rate (30 Hz), a gym env's render_fps
  robot_type: null     # null: dual_so101_sim (robot tasks), none (gym tasks)
  task: null           # the task string in meta/tasks.parquet; null: the task's name
  data_files_size_in_mb: 100
  chunks_size: 1000
minari:
  dataset_id: null     # null: chunk-rerank/<dataset folder name>-v0
  data_format: arrow   # arrow | parquet | hdf5 (hdf5 needs h5py)
  author: null
  author_email: null
  code_permalink: null
  description: null    # null: task, policy and episode count

hydra:
  run:
    dir: outputs/export/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
