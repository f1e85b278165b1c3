"""The arms of an evaluation: what a job's worker builds (:class:`ArmPolicy`, :func:`arm_policy`),
how arms, selectors and extra critics are named, which arms are filmed, and the noise seed each job
draws under (:func:`noise_key`: common random numbers)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rl.config import plain
from rl.critics.registry import scorer_names
from rl.seeding import digest, mix
from rerank.config import EvaluateConfig, RerankedPolicyConfig


def is_scorer(path: str) -> bool:
    """Whether a critic path names a registered scorer (``sb3_q``, ``random``), not a file."""
    return path in scorer_names()


@dataclass(frozen=True)
class ArmPolicy:
    """What a job's worker builds: a typed policy config, and whether the arm executes the policy's
    mode (:func:`~rl.policies.loading.build_policy`'s ``deterministic``)."""

    config: Any
    deterministic: bool = False


def arm_policy(
    cfg: EvaluateConfig, arm: str, n: int, chunk_len: int, critic: str | None = None, include_mode: bool = False, selector=None
) -> ArmPolicy:
    """The policy of an arm: ``base``, ``mode`` (the base's deterministic chunk), ``random``
    (random-of-N) or ``reranked`` (by ``critic``, default the main one; ``include_mode``: the
    base's mode joins the N candidates; ``selector``: default the config's). ``chunk_len``: the
    built base policy's, recorded in a reranked arm's config."""
    if arm == "base":
        return ArmPolicy(cfg.policy)
    if arm == "mode":
        return ArmPolicy(cfg.policy, deterministic=True)
    return ArmPolicy(
        RerankedPolicyConfig(
            base=plain(cfg.policy),
            critic_path="random" if arm == "random" else (critic or cfg.critic_path),
            n=int(n),
            selector="argmax" if arm == "random" else (cfg.selector if selector is None else selector),
            chunk_len=int(chunk_len),
            include_mode=include_mode,
        )
    )


def selector_label(selector) -> str:
    """How an extra selector's arm is named: ``lcb``, or ``lcb(kappa=2.0)`` for a dict with settings."""
    if isinstance(selector, str):
        return selector
    d = dict(selector)
    name = d.pop("name")
    return name + ("(" + ",".join(f"{k}={v}" for k, v in sorted(d.items())) + ")" if d else "")


def arm_label(key: str) -> str:
    """How a job is named to a person: ``base#0`` -> ``base``, ``reranked@16`` -> ``reranked-of-16``."""
    if key.startswith("base#"):
        return "base" if key == "base#0" else f"base (replicate {key[5:]})"
    arm, _, n = key.rpartition("@")
    return f"{arm}-of-{n}" if arm else key


def video_arms(cfg: EvaluateConfig) -> list[str]:
    """The job keys whose first ``videos`` episodes are recorded: the base and the reranked arm at
    ``video.n`` (``null``: the largest N)."""
    ns = sorted({int(x) for x in cfg.n})
    n = cfg.video.n or ns[-1]
    if int(n) not in ns:
        raise ValueError(f"video.n={n} is not one of the evaluated n={ns}")
    return ["base#0", f"reranked@{int(n)}"]


def extra_critic_label(path: str) -> str:
    """How an extra critic is named in the report: its run folder (``sb3_q`` as is)."""
    return path if is_scorer(path) else Path(path).parent.name


def noise_key(key: str) -> str:
    """The key a job's noise is drawn under. Every arm that draws from the base (the base, random-
    and reranked-of-N at any N, with any critic or selector) shares the base arm's: common random
    numbers, so at the same observation a reranker's candidate 0 is the base's own draw and
    reranked-of-4's candidates are the first 4 of reranked-of-16's (:mod:`rerank.policy`); arm
    differences are then not mixed with sampling noise. The oracle's replicates ``base#j`` and
    the branched rollouts keep their own streams (they must be independent draws)."""
    return "base#0" if "@" in key else key


def arm_noise_seed(cfg: EvaluateConfig, key: str) -> int:
    """The noise seed of a job (an arm, an oracle replicate, the branched rollouts): a stable
    function of the config's seed and the job's :func:`noise_key`, the same in every process and worker."""
    return mix(int(cfg.seed), digest(noise_key(key)))
