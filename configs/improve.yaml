# rerank-improve: self-improvement by expert iteration. Round 0 evaluates the base and the base
# reranked by the critic; each further round, on seen variants, collects with the current reranked
# policy, fine-tunes the base on that data (filtered or return-weighted BC), retrains the critic on
# all rollouts so far, and evaluates base and reranked on the same unseen starts (rerank/improve.py).
#   rerank-improve task=lift_cube base=PATH/flow.pt critic_path=PATH/critic.pt rounds=3 episodes_per_round=1000
# (critic_path, as in rerank-eval: a bare critic= would name the critic config group)
# A rerun of the same command (same out=) skips finished stages and resumes a killed one.
# every setting, its default and meaning: rerank/config.py ImproveConfig (or: rerank-improve --cfg job)
defaults:
  - improve_schema
  - task: lift_cube
  - _self_

hydra:
  run:
    dir: outputs/improve/hydra/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
