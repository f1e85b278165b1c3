"""One entry point that turns a path or a policy config into a :class:`ChunkPolicy`.

Accepted forms:

* a path ending in ``.pt``/``.pth``: a flow checkpoint (:meth:`FlowChunkPolicy.load`);
* a path ending in ``.zip``: an SB3 model (:meth:`SB3ChunkPolicy.load`);
* a mapping or Hydra ``DictConfig`` with ``name``:

  - ``flow``: ``checkpoint`` (path), optional ``expect_layout``, ``device``. The training
    fields of ``configs/policy/flow.yaml`` (:class:`FlowConfig`) may be present and are not
    used: the checkpoint holds the trained values.
  - ``sb3``: ``path`` (the ``.zip``), optional ``algo``, ``td3_noise_std``, ``device``.
  - ``scripted``: ``task`` (or ``task_name``) and optional ``noise``, ``chunk_len``, ...; passed to
    ``rl.policies.scripted.make_scripted``.
  - any other registered name (:data:`rl.policies.registry.POLICIES`): its schema's fields.

  A ``seed`` key seeds the built policy. Each policy's schema types the rest (an unknown key is an
  error); the shorthands above are the registration's ``mapping`` extra.

Hydra's reserved keys (``_target_`` and the like) are dropped, so the same group configs that
``hydra.utils.instantiate`` reads also load here.

Keyword arguments are merged over the config (or passed to the loader for a path).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

from rl.policies.base import ChunkPolicy, ModePolicy


def load(path_or_config: str | os.PathLike[str] | Mapping[str, Any] | Any, **kw: Any) -> ChunkPolicy:
    """Build the policy a path or a config names (see the module docstring)."""
    from rl.policies.config import policy_config
    from rl.policies.registry import POLICIES
    from rl.registry import resolve

    if isinstance(path_or_config, (str, os.PathLike)):
        return _load_path(os.fspath(path_or_config), kw)
    cfg = {k: v for k, v in _as_dict(path_or_config).items() if not _is_hydra_key(k)}
    cfg.update(kw)
    seed = cfg.pop("seed", None)  # not a config field: the built policy is seeded
    if "name" not in cfg:
        raise ValueError(f"policy config needs a 'name' (one of {POLICIES.names()}); got keys {sorted(cfg)}")
    part = POLICIES.get(str(cfg["name"]))
    shorthand = part.extra("mapping")  # the loader's conveniences of this policy (a required key's message)
    cfg, check = resolve(shorthand)(cfg) if shorthand is not None else (cfg, None)
    policy = part.build(policy_config(cfg))
    if check is not None:
        check(policy)
    if seed is not None and hasattr(policy, "seed"):
        policy.seed(int(seed))
    return policy


def scripted_mapping(cfg: dict[str, Any]) -> tuple[dict[str, Any], None]:
    """``task`` as the schema's ``task_name``, which must be given."""
    if "task" in cfg:
        cfg["task_name"] = cfg.pop("task")
    if "task_name" not in cfg:
        raise ValueError("policy 'scripted' needs 'task': the task name (e.g. 'reach')")
    return cfg, None


def sb3_mapping(cfg: dict[str, Any]) -> tuple[dict[str, Any], None]:
    """``path`` must be given."""
    if cfg.get("path") is None:
        raise ValueError("policy 'sb3' needs 'path': the .zip written by model.save()")
    return cfg, None


def flow_mapping(cfg: dict[str, Any]) -> tuple[dict[str, Any], Any]:
    """``checkpoint`` must be given; the training fields (the checkpoint's) are dropped, and an
    ``expect_layout`` is checked against the loaded checkpoint's layout."""
    if cfg.get("checkpoint") is None:
        raise ValueError("policy 'flow' needs 'checkpoint': the path of a .pt written by rerank-train-policy")
    expect = cfg.pop("expect_layout", None)
    where = f"flow checkpoint {cfg['checkpoint']}"

    def check(policy: Any) -> None:
        if expect is not None:
            policy.layout.check(_as_dict(expect), what=where)

    return _sampling_only(cfg), check


def build_policy(policy_cfg: Any, seed: int, *, deterministic: bool = False) -> ChunkPolicy:
    """A policy from its config (typed, or a recorded mapping typed by its ``name``), built by its
    registered builder (:data:`rl.policies.registry.POLICIES`; ``policy=reranked`` is rerank's) and
    seeded where it takes a seed. ``deterministic`` gives the policy's mode instead (every draw its
    most likely chunk, :class:`~rl.policies.base.ModePolicy`).
    """
    from rl.policies.config import policy_config
    from rl.policies.registry import POLICIES

    typed_cfg = policy_config(policy_cfg)
    policy = POLICIES.get(typed_cfg.name).build(typed_cfg)
    if hasattr(policy, "seed"):
        policy.seed(seed)
    return ModePolicy(policy) if deterministic else policy


def build_scripted(cfg: Any) -> ChunkPolicy:
    """``policy=scripted``: the task's scripted policy (:func:`rl.policies.scripted.make_scripted`)."""
    from rl.policies.scripted import make_scripted

    return make_scripted(cfg.task_name, noise=cfg.noise, chunk_len=cfg.chunk_len, task_id=cfg.task_id, noise_hold=cfg.noise_hold)


def build_flow(cfg: Any) -> ChunkPolicy:
    """``policy=flow``: a trained checkpoint; its training fields come from it, the sampling ones
    (``device``, ``temperature``, ``num_steps``) from ``cfg``."""
    from rl.policies.flow import FlowChunkPolicy

    if cfg.checkpoint is None:
        raise ValueError("policy 'flow' needs 'checkpoint': the path of a .pt written by rerank-train-policy")
    return FlowChunkPolicy.load(cfg.checkpoint, None, device=cfg.device, temperature=cfg.temperature, num_steps=cfg.num_steps)


def build_sb3(cfg: Any) -> ChunkPolicy:
    """``policy=sb3``: an SB3 agent's ``.zip``."""
    from rl.policies.sb3 import SB3ChunkPolicy

    algo = None if cfg.algo is None else str(cfg.algo)
    return SB3ChunkPolicy.load(cfg.path, algo, td3_noise_std=cfg.td3_noise_std, device=cfg.device)


def as_chunk_policy(policy: Any) -> ChunkPolicy:
    """``policy`` itself when it is a chunk policy; a Stable-Baselines3 model (PPO, A2C, SAC, TD3)
    wrapped in :class:`~rl.policies.sb3.SB3ChunkPolicy`; anything else a ``TypeError``."""
    if hasattr(policy, "chunk_len") and callable(getattr(policy, "sample", None)):
        return policy
    from stable_baselines3.common.base_class import BaseAlgorithm

    if isinstance(policy, BaseAlgorithm):
        from rl.policies.sb3 import SB3ChunkPolicy

        return SB3ChunkPolicy(policy)
    raise TypeError(
        f"{type(policy).__name__} is not a chunk policy (sample(obs, n), chunk_len, action_dim) nor a Stable-Baselines3 model"
    )


def _is_hydra_key(key: str) -> bool:
    """Hydra's reserved keys (``_target_``, ``_partial_``, ...): instructions to Hydra, not arguments."""
    return len(key) > 2 and key.startswith("_") and key.endswith("_")


def _sampling_only(cfg: dict[str, Any]) -> dict[str, Any]:
    """A flow config without its training fields, which a loaded checkpoint holds (and which may
    be any values: ``hidden: 999`` is not applied)."""
    from rl.policies.flow.config import FlowPolicyConfig
    from rl.policies.flow.config import FlowConfig

    training = {f.name for f in dataclasses.fields(FlowConfig)} - {"device", "temperature", "num_steps"}
    known = {f.name for f in dataclasses.fields(FlowPolicyConfig)}
    return {k: v for k, v in cfg.items() if k not in training or k not in known}


def _load_path(path: str, kw: dict[str, Any]) -> ChunkPolicy:
    from rl.policies.registry import file_policy, file_suffixes

    part = file_policy(path)
    if part is None:
        kinds = ", ".join(f"{suffixes} for {name}" for name, suffixes in file_suffixes().items())
        raise ValueError(
            f"cannot tell the policy kind of {path!r} from its suffix: use {kinds}, "
            "or pass a config with a registered policy name"
        )
    return part.load(path, **kw)


def _as_dict(cfg: Any) -> dict[str, Any]:
    """A plain dict of a mapping; a Hydra ``DictConfig`` is resolved into plain containers first."""
    from omegaconf import DictConfig, OmegaConf

    if isinstance(cfg, DictConfig):
        out = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
        assert isinstance(out, dict)
        return {str(k): v for k, v in out.items()}
    if isinstance(cfg, Mapping):
        return dict(cfg)
    raise TypeError(f"load() takes a path (str or os.PathLike) or a mapping/DictConfig with 'name', got {type(cfg).__name__}")
