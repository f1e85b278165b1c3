# A base policy reranked by a critic checkpoint:
#   rerank-collect policy=reranked policy.critic_path=PATH/critic.pt policy.n=16
# every setting, its default and meaning: rerank/config.py RerankedPolicyConfig
defaults:
  - reranked_schema
  - _self_
