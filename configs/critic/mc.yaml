# Monte Carlo return critic (rl/critics/mc.py): a vectorised ensemble regressing return_to_go.
# Every field, its meaning and its default: rl.critics.config.MCConfig (the schema below), e.g.
#   critic.loss=mse  critic.ensemble_size=3  critic.chunk_frame=relative
# chunk_frame / object_block null: the task's setting (configs/task/<task>.yaml).
defaults:
  - mc_schema
  - _self_
