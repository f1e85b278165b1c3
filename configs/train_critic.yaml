# rerank-train-critic: fit a critic on a collected dataset's decision table.
#   rerank-train-critic critic=mc dataset=data/lift_scripted
#   rerank-train-critic -m critic=mc,cql_latent seed=0,1,2 dataset=data/lift_scripted
defaults:
  - train_critic_schema
  - critic: mc
  - _self_

dataset: ???           # a dataset folder, or a list: 'dataset=[data/a,data/b]' (rows keep their "source")
seed: 0                # overrides critic.seed
split_by: episode      # episode | variant | auto (variant if the data has >= 4 variants, else episode)
val_fraction: 0.2
split_seed: 0
logger: csv            # csv | tensorboard | wandb | none  (torchrl loggers)
progress: true
torch_threads: 2
out: null              # write critic.pt and metrics.json here instead of the Hydra run folder

hydra:
  run:
    dir: outputs/train_critic/${critic.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train_critic/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
