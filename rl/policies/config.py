"""The policy configs (``configs/policy/*.yaml``): scripted, flow, an SB3 agent, and a reranked
policy (built by :mod:`rerank.policy`, named by its ``_target_`` so that ``rl`` never imports ``rerank``).

Torch-free, for the commands' front door. :data:`POLICY_SCHEMAS` maps a policy config's ``name``
to its schema; :func:`policy_config` types a recorded one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar, Optional

from omegaconf import MISSING

from rl.config import typed
from rl.policies.flow.config import FlowConfig



class SB3Algo(StrEnum):
    ppo = "ppo"
    a2c = "a2c"
    sac = "sac"
    td3 = "td3"


@dataclass
class ScriptedPolicyConfig:
    name: str = "scripted"
    _target_: str = "rl.policies.scripted.make_scripted"
    task_name: str = "${task.name}"
    noise: float = 1.0
    chunk_len: int = 16
    # Meta-World's experts (rl.policies.lookahead): the task id, and how many steps a noise draw is held
    task_id: Optional[str] = "${oc.select:task.id,null}"
    noise_hold: int = 1

    AT_LEAST: ClassVar[dict[str, int]] = {"chunk_len": 1, "noise_hold": 1}


@dataclass
class FlowPolicyConfig(FlowConfig):
    """:class:`~rl.policies.flow.config.FlowConfig` (training and sampling) plus the checkpoint to load.

    Loading a checkpoint takes its trained fields from it; ``temperature`` and ``device`` given
    here apply (``temperature: 1.0`` unless set)."""

    name: str = "flow"
    checkpoint: Optional[str] = None


@dataclass
class SB3PolicyConfig:
    name: str = "sb3"
    path: str = MISSING
    algo: Optional[SB3Algo] = None
    td3_noise_std: float = 0.1
    device: str = "cpu"


@dataclass
class RerankedPolicyConfig:
    name: str = "reranked"
    _target_: str = "rerank.policy.build_reranked"
    _recursive_: bool = False
    base: Any = field(default_factory=lambda: {"name": "scripted", "task_name": "${task.name}", "noise": 1.0, "chunk_len": 16})
    critic_path: str = MISSING
    n: int = 16
    selector: Any = "safe"
    proposal: str = "base"
    include_mode: bool = False
    record_candidates: bool = False
    chunk_len: int = 16

    AT_LEAST: ClassVar[dict[str, int]] = {"n": 1, "chunk_len": 1}


#: each policy option's schema, by the option's ``name``
POLICY_SCHEMAS: dict[str, type] = {"scripted": ScriptedPolicyConfig, "flow": FlowPolicyConfig, "sb3": SB3PolicyConfig,
                                   "reranked": RerankedPolicyConfig}


def policy_schema(name: str) -> type:
    """The schema of policy option ``name``; an unknown one is a ``ValueError`` naming the valid ones."""
    if name not in POLICY_SCHEMAS:
        from rl.suggest import did_you_mean

        hint = did_you_mean(name, list(POLICY_SCHEMAS))
        raise ValueError(f"unknown policy {name!r}; the policy names are {', '.join(sorted(POLICY_SCHEMAS))}"
                         + (f": {hint}" if hint else ""))
    return POLICY_SCHEMAS[name]


def policy_config(value: Any) -> Any:
    """A policy config as its schema's instance (one given as a mapping is typed by its ``name``)."""
    if isinstance(value, tuple(POLICY_SCHEMAS.values())):
        return value
    if not isinstance(value, Mapping) or "name" not in value:
        raise ValueError(f"a policy config needs a 'name' (one of {', '.join(sorted(POLICY_SCHEMAS))}), got {value!r}")
    return typed(policy_schema(str(value["name"])), value)
