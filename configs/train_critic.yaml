# rerank-train-critic: fit a critic on a collected dataset's decision table.
#   rerank-train-critic critic=mc dataset=data/lift_scripted
#   rerank-train-critic -m critic=mc,cql_latent seed=0,1,2 dataset=data/lift_scripted
# every setting, its default and meaning: rl/critics/train_config.py TrainCriticConfig, the critic's
# own in configs/critic/<name>.yaml (or: rerank-train-critic --cfg job)
defaults:
  - train_critic_schema
  - critic: mc
  - _self_

hydra:
  run:
    dir: outputs/train_critic/${critic.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train_critic/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
