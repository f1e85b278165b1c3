# A Meta-World v3 task (rl/envs/metaworld.py): 50 seen goals (MT1's training goals) and 50 unseen
# ones, Meta-World's success signal, its scripted expert as policy=scripted (run ahead to make chunks).
#   rerank-collect task=metaworld task.id=assembly-v3 policy=scripted policy.noise=0.5 policy.chunk_len=8 replan_every=8 out=data/assembly
# Needs Meta-World: pip install 'chunk-rerank[metaworld]' (MuJoCo 3.3), or on MuJoCo 4 pip install --no-deps metaworld==3.1.1.
# every setting, its default and meaning: rl/envs/config.py MetaWorldTaskConfig (task.id is required)
defaults:
  - metaworld_schema
  - _self_
