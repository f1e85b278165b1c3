# rerank-eval: offline (return prediction), branched (ground truth by simulator branching) and
# online (paired success of base / random-of-N / reranked-of-N / best-of-N oracle).
#   rerank-eval task=lift_cube policy=scripted critic_path=PATH/critic.pt variants=unseen episodes=200 'n=[2,4,8,16,32]'
defaults:
  - evaluate_schema
  - task: lift_cube
  - policy: scripted     # the base policy
  - _self_

critic_path: ???         # the critic.pt written by rerank-train-critic, an SB3 agent's .zip, or sb3_q (the SB3 base's own Q nets)
extra_critics: []        # more checkpoints scored offline and branched on the same data
variants: unseen         # seen | unseen
episodes: 200            # paired start states
n: [2, 4, 8, 16, 32]
oracle_samples: 16       # base episodes per start for best-of-N (pass@N needs N <= oracle_samples)
random_arm: true         # random-of-N for every N
mode_arm: false          # the base's deterministic chunk (its mode) as an arm
mode_candidate_arm: false  # reranked-of-N with the base's mode among the candidates (N + 1 of them)
online_extra_critics: false  # reranked-of-N arms for every extra critic too (else they are scored offline only)
modes: [online, offline, branched]
branched:
  states: 50             # M saved held-out states
  n: 16                  # candidates per state
  rollouts: 4            # R rollouts per candidate, base policy continuing
  min_candidate_spread: 0.005  # a state is drawn only where a candidate's tool path strays this far from another's (m)
  common_noise: false    # true: a state's candidates meet the same continuation noise in their r-th rollout (common random numbers)
selector: safe           # the reranked arms' selector: safe | argmax | softmax | lcb (rerank.select), or {name: lcb, kappa: 1.0}; safe: {name: safe, kappa: 1.0, mode_kappa: 4.0, margin: 0.0, gate: true}
extra_selectors: []      # one more reranked-of-N arm per selector and online critic, e.g. '[argmax,lcb,softmax]' (arms reranked/<name>, reranked[<critic>]/<name>)
# Episode videos: the first K paired episodes, base and reranked-of-N from the same start, as MP4,
# GIF and a frame strip in videos/ (linked from report.html and report.md), the N candidates drawn
# at each decision. Rendered after the episodes by replaying their recorded commands.
videos: 0
video:
  n: null                # the reranked arm shown (null: the largest N)
  width: 256             # pixels per camera frame
  height: 256
  stride: 2              # render every stride-th control step (30 Hz / 2 = 15 fps)
  cameras: [top, overview]  # the task camera (the pose contract's frame) and a free overview camera
  fps: 15
  gif: true
  gif_scale: 0.5
  shadows: false         # shadow maps cost ~90% of a software-rendered frame
  traces: true
workers: 2
envs_per_worker: 8
backend: local            # local: worker processes here; ray: Ray tasks, set up by ray.* (its fields: configs/collect.yaml, docs/scaling.md)
replan_every: 8
gamma: 0.99
seed: 0
out: null                # the Hydra run folder when null
progress: true
torch_threads: auto      # auto: the usable cores shared among the workers, at least 1 (rl/threads.py); or an integer

hydra:
  run:
    dir: outputs/evaluate/${task.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
