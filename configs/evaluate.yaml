# rerank-eval: offline (return prediction), branched (ground truth by simulator branching) and
# online (paired success of base / random-of-N / reranked-of-N / best-of-N oracle).
#   rerank-eval task=lift_cube policy=scripted critic_path=PATH/critic.pt variants=unseen episodes=200 'n=[2,4,8,16,32]'
# every setting, its default and meaning: rerank/config.py EvaluateConfig (or: rerank-eval --cfg job)
defaults:
  - evaluate_schema
  - task: lift_cube
  - policy: scripted     # the base policy
  - _self_

hydra:
  run:
    dir: outputs/evaluate/${task.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
