# The task's scripted stochastic chunk policy.
# every setting, its default and meaning: rl/policies/config.py ScriptedPolicyConfig
defaults:
  - scripted_schema
  - _self_
