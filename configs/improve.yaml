# rerank-improve: self-improvement by expert iteration. Round 0 evaluates the base and the base
# reranked by the critic; each further round, on seen variants, collects with the current reranked
# policy, fine-tunes the base on that data (filtered or return-weighted BC), retrains the critic on
# all rollouts so far, and evaluates base and reranked on the same unseen starts (rerank/improve.py).
#   rerank-improve task=lift_cube base=PATH/flow.pt critic_path=PATH/critic.pt rounds=3 episodes_per_round=1000
# (critic_path, as in rerank-eval: a bare critic= would name the critic config group)
# A rerun of the same command (same out=) skips finished stages and resumes a killed one.
defaults:
  - improve_schema
  - task: lift_cube
  - _self_

base: ???                 # round 0's base: a flow policy.pt (rerank-train-policy)
critic_path: ???          # round 0's critic: a critic.pt (rerank-train-critic) trained on the base's own rollouts
initial_data: []          # the datasets that critic was trained on: kept in every critic retraining
out: outputs/improve/${task.name}
rounds: 3                 # improvement rounds after round 0 (raise it on a finished run to continue it)
episodes_per_round: 1000  # reranked episodes collected per round (seen variants)
n: 16                     # candidates per decision of the reranked policy (collection and evaluation)
selector: safe         # safe | argmax | softmax | lcb (rerank.select), or {name: safe, kappa: 1.0}
temperature: null         # the flow's sampling temperature; null: the checkpoint's
seed: 0                   # round k collects with seed + 1000 k and fine-tunes and retrains with seed + k
workers: 2
backend: local            # local: worker processes here; ray: Ray tasks, set up by ray.* (its fields: configs/collect.yaml, docs/scaling.md)
gamma: 0.99
replan_every: 8
collect:
  envs_per_worker: 128
  shard_episodes: 32
distil:                   # the base's fine-tuning (its architecture, frame and normalisers kept)
  filter: success         # all | success | top_fraction (filtered BC)
  top_fraction: 0.5
  weighting: none         # none | exp_return: episode weight exp(beta * (R - max R))
  beta: 10.0
  data: round             # round: that round's collection | all: every round's collection so far
  rows: decisions
  epochs: 50
  lr: 3.0e-4
  batch_size: 256
  weight_decay: 1.0e-4
  grad_clip: 1.0
  ema: 0.999
  val_fraction: 0.1
  device: auto
critic_fit:               # the critic retrained from scratch with the initial critic's own config
  overrides: null         # critic fields over that config, e.g. critic_fit.overrides={epochs: 30} (checked against its schema)
  split_by: episode
  val_fraction: 0.2
  device: null
eval:                     # every round on the same unseen starts (paired with round 0 by episode)
  episodes: 200
  envs_per_worker: 16
  oracle_samples: 1       # > 1 adds the best-of-N oracle arm (pass@N over that many base replicates)
  random_arm: false
  seed: 0
progress: true
torch_threads: auto      # auto: half the usable cores, at least 1 (training; rl/threads.py); or an integer

hydra:
  run:
    dir: outputs/improve/hydra/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
