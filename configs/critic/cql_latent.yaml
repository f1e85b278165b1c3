# Latent plan critic after TACO-RL (rl/critics/latent.py): plan VAE warm start, then twin CQL(H) Q(s, z).
# Every field, its meaning and its default: rl.critics.config.CQLLatentConfig (the schema below).
# chunk_frame / object_block null: the task's setting (configs/task/<task>.yaml).
defaults:
  - cql_latent_schema
  - _self_
