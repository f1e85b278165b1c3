"""rerank's parts in rl's registries, and the selectors' registry (the ``chunk_rerank.parts`` entry point).

* the policy ``reranked`` (:class:`~rerank.config.RerankedPolicyConfig`, built by
  :func:`rerank.policy.build_reranked_policy`);
* the critic ``random``: a uniform scorer, the random-of-N arm (:mod:`rerank.random_critic`);
* :data:`SELECTORS`: how a reranked policy picks among its scored candidates, by name
  (``selector=lcb`` or ``{name: lcb, kappa: 1.0}``): one registration each, built by
  :func:`rerank.select.make_selector`.

Torch-free: registering imports no network or simulator; the builders are imported on first use.
"""

from __future__ import annotations

from rl.registry import Registry

SELECTORS = Registry("selector")
SELECTORS.register("argmax", build="rerank.select:ArgmaxSelector")
SELECTORS.register("softmax", build="rerank.select:SoftmaxSelector")
SELECTORS.register("lcb", build="rerank.select:LCBSelector")
SELECTORS.register("safe", build="rerank.select:SafeSelector")


def register() -> None:
    """Add rerank's policy and critic to rl's registries (called once per process by :func:`rl.registry.load_plugins`)."""
    from rerank.config import RerankedPolicyConfig
    from rl.critics.registry import CRITICS
    from rl.policies.registry import POLICIES

    POLICIES.register("reranked", config=RerankedPolicyConfig, build="rerank.policy:build_reranked_policy", replace=True)
    CRITICS.register("random", scorer="rerank.random_critic:random_scorer", replace=True)
