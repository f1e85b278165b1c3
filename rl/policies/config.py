"""The policy configs (``configs/policy/*.yaml``): scripted and an SB3 agent. The flow's
(:class:`~rl.policies.flow.config.FlowPolicyConfig`) is beside its training config, and ``rerank``
adds its reranked policy's (:class:`rerank.config.RerankedPolicyConfig`).

Torch-free, for the commands' front door. :func:`policy_schema` gives the schema a policy config's
``name`` selects (:data:`rl.policies.registry.POLICIES`); :func:`policy_config` types a recorded one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, is_dataclass
from enum import StrEnum
from typing import Any, ClassVar, Optional

from omegaconf import MISSING

from rl.config import typed


class SB3Algo(StrEnum):
    ppo = "ppo"
    a2c = "a2c"
    sac = "sac"
    td3 = "td3"


@dataclass
class ScriptedPolicyConfig:
    """``policy=scripted`` (``configs/policy/scripted.yaml``): the task's scripted stochastic chunk
    policy (:func:`rl.policies.scripted.make_scripted`, which ``_target_`` names for Hydra's ``instantiate``).

    Attributes:
        task_name: the task whose scripted policy this is (the composed config's ``task.name``).
        noise: the scale of each decision's random draws (grasp offsets, heights, timing; 0: none).
        chunk_len: steps per chunk.
        task_id, noise_hold: Meta-World's experts (:mod:`rl.policies.lookahead`): the task id
            (``task.id``), and how many steps a noise draw is held (1 .. ``chunk_len``).
    """

    name: str = "scripted"
    _target_: str = "rl.policies.scripted.make_scripted"
    task_name: str = "${task.name}"
    noise: float = 1.0
    chunk_len: int = 16
    task_id: Optional[str] = "${oc.select:task.id,null}"
    noise_hold: int = 1

    AT_LEAST: ClassVar[dict[str, int]] = {"chunk_len": 1, "noise_hold": 1}


@dataclass
class SB3PolicyConfig:
    """``policy=sb3`` (``configs/policy/sb3.yaml``): a Stable-Baselines3 agent (:mod:`rl.policies.sb3`)
    as a chunk policy of length 1.

    Attributes:
        path: the ``.zip`` written by ``model.save()`` (required).
        algo: ``ppo``, ``a2c``, ``sac`` or ``td3``; ``null``: detected from the zip.
        td3_noise_std: TD3/DDPG exploration std in the ``[-1, 1]`` action scale.
        device: the torch device the agent runs on.
    """

    name: str = "sb3"
    path: str = MISSING
    algo: Optional[SB3Algo] = None
    td3_noise_std: float = 0.1
    device: str = "cpu"


def policy_schema(name: str) -> type:
    """The schema of policy option ``name`` (:data:`rl.policies.registry.POLICIES`); an unknown one is
    a ``ValueError`` naming the registered ones. Only that schema's module is imported."""
    from rl.policies.registry import POLICIES
    from rl.suggest import did_you_mean

    names = POLICIES.configured_names()
    if name not in names:
        hint = did_you_mean(name, names)
        raise ValueError(
            f"unknown policy {name!r}; the policy names are {', '.join(sorted(names))}" + (f": {hint}" if hint else "")
        )
    return POLICIES.get(name).config


def policy_config(value: Any) -> Any:
    """A policy config as its schema's instance (one given as a mapping is typed by its ``name``)."""
    if is_dataclass(value) and not isinstance(value, type):
        schema = policy_schema(str(getattr(value, "name", "")))
        if not isinstance(value, schema):
            raise TypeError(f"a policy config named {value.name!r} must be a {schema.__name__}, got a {type(value).__name__}")
        return value
    if not isinstance(value, Mapping) or "name" not in value:
        from rl.policies.registry import POLICIES

        names = POLICIES.configured_names()
        raise ValueError(f"a policy config needs a 'name' (one of {', '.join(sorted(names))}), got {value!r}")
    return typed(policy_schema(str(value["name"])), value)
