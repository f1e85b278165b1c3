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
torch_threads: auto      # auto: half the usable cores, at least 1 (training; rl/threads.py); or an integer
out: null              # write critic.pt and metrics.json here instead of the Hydra run folder
# within_state.states=20 within_state.n=16 within_state.rollouts=2 (the defaults): the within-state ranking
# estimate on held-out states after training (rl.critics.within_state; states=0 skips it), in metrics.json and the log;
# within_state.common_noise=true: a state's candidates meet the same continuation noise (common random numbers)

hydra:
  run:
    dir: outputs/train_critic/${critic.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train_critic/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
