# A base policy reranked by a critic checkpoint:
#   rerank-collect policy=reranked policy.critic_path=PATH/critic.pt policy.n=16
defaults:
  - reranked_schema
  - _self_
name: reranked
_target_: rerank.policy.build_reranked
_recursive_: false     # build_reranked builds the base itself
base:
  name: scripted
  task_name: ${task.name}
  noise: 1.0
  chunk_len: 16
critic_path: ???       # a critic.pt written by rerank-train-critic; an SB3 agent's .zip or sb3_q (the SB3 base's own Q nets)
n: 16
selector: safe         # safe (the critic only where it is confidently better than the base's own draw) | argmax | softmax | lcb, or {name: lcb, kappa: 1.0}
proposal: base         # base | prior (latent critic only)
include_mode: false    # the base's deterministic chunk joins the n samples as a candidate
record_candidates: false  # every candidate chunk in the decision info (what episode videos draw)
chunk_len: 16
