"""One entry point that turns a path or a policy config into a :class:`ChunkPolicy`.

Accepted forms:

* a path ending in ``.pt``/``.pth``: a flow checkpoint (:meth:`FlowChunkPolicy.load`);
* a path ending in ``.zip``: an SB3 model (:meth:`SB3ChunkPolicy.load`);
* a mapping or Hydra ``DictConfig`` with ``name``:

  - ``flow``: ``checkpoint`` (path), optional ``expect_layout``, ``device``. The training
    fields of ``configs/policy/flow.yaml`` (:class:`FlowConfig`) may be present and are not
    used: the checkpoint holds the trained values.
  - ``sb3``: ``path`` (the ``.zip``), optional ``algo``, ``td3_noise_std``, ``device``,
    ``env_action_space``.
  - ``scripted``: ``task`` (or ``task_name``) and optional ``noise``, ``seed``, ...; passed to
    ``rl.policies.scripted.make_scripted(task, noise=..., seed=...)``.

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

POLICY_NAMES = ("flow", "sb3", "scripted")
FLOW_SUFFIXES = (".pt", ".pth")
SB3_SUFFIXES = (".zip",)


def load(path_or_config: str | os.PathLike[str] | Mapping[str, Any] | Any, **kw: Any) -> ChunkPolicy:
    """Build the policy a path or a config names (see the module docstring)."""
    if isinstance(path_or_config, (str, os.PathLike)):
        return _load_path(os.fspath(path_or_config), kw)
    cfg = {k: v for k, v in _as_dict(path_or_config).items() if not _is_hydra_key(k)}
    cfg.update(kw)
    name = cfg.pop("name", None)
    if name is None:
        raise ValueError(f"policy config needs a 'name' (one of {POLICY_NAMES}); got keys {sorted(cfg)}")
    if name == "flow":
        return _load_flow_config(cfg)
    if name == "sb3":
        return _load_sb3_config(cfg)
    if name == "scripted":
        return _load_scripted(cfg)
    raise ValueError(f"unknown policy name {name!r}; valid names are {list(POLICY_NAMES)}")


def build_policy(policy_cfg: Any, seed: int, *, deterministic: bool = False) -> ChunkPolicy:
    """A policy from its config (typed, or a recorded mapping typed by its ``name``), seeded where
    it takes a seed.

    The base policies (``name`` scripted, flow, sb3) load through :func:`rl.policies.load`;
    anything else is built by its Hydra ``_target_`` (how ``policy=reranked`` reaches ``rerank``
    without ``rl`` importing it). ``deterministic`` gives the policy's mode instead (every draw its
    most likely chunk, :class:`~rl.policies.base.ModePolicy`).
    """
    from rl.config import plain
    from rl.policies.config import policy_config

    typed_cfg = policy_config(policy_cfg)
    cfg = plain(typed_cfg)
    if typed_cfg.name in POLICY_NAMES:
        policy = load(cfg)
    else:
        from hydra.utils import instantiate

        policy = instantiate({k: v for k, v in cfg.items() if k != "name"}, _convert_="all")
    if hasattr(policy, "seed"):
        policy.seed(seed)
    return ModePolicy(policy) if deterministic else policy


def as_chunk_policy(policy: Any) -> ChunkPolicy:
    """``policy`` itself when it is a chunk policy; a Stable-Baselines3 model (PPO, A2C, SAC, TD3)
    wrapped in :class:`~rl.policies.sb3.SB3ChunkPolicy`; anything else a ``TypeError``."""
    if hasattr(policy, "chunk_len") and callable(getattr(policy, "sample", None)):
        return policy
    from stable_baselines3.common.base_class import BaseAlgorithm

    if isinstance(policy, BaseAlgorithm):
        from rl.policies.sb3 import SB3ChunkPolicy

        return SB3ChunkPolicy(policy)
    raise TypeError(f"{type(policy).__name__} is not a chunk policy (sample(obs, n), chunk_len, action_dim) "
                    "nor a Stable-Baselines3 model")


def _is_hydra_key(key: str) -> bool:
    """Hydra's reserved keys (``_target_``, ``_partial_``, ...): instructions to Hydra, not arguments."""
    return len(key) > 2 and key.startswith("_") and key.endswith("_")


def _load_path(path: str, kw: dict[str, Any]) -> ChunkPolicy:
    lower = path.lower()
    if lower.endswith(FLOW_SUFFIXES):
        from rl.policies.flow import FlowChunkPolicy

        return FlowChunkPolicy.load(path, **kw)
    if lower.endswith(SB3_SUFFIXES):
        from rl.policies.sb3 import SB3ChunkPolicy

        return SB3ChunkPolicy.load(path, **kw)
    raise ValueError(
        f"cannot tell the policy kind of {path!r} from its suffix: use {FLOW_SUFFIXES} for a flow checkpoint, "
        f"{SB3_SUFFIXES} for an SB3 model, or pass a config with name in {list(POLICY_NAMES)}"
    )


def _as_dict(cfg: Any) -> dict[str, Any]:
    """A plain dict of a mapping; a Hydra ``DictConfig`` is resolved into plain containers first."""
    from omegaconf import DictConfig, OmegaConf

    if isinstance(cfg, DictConfig):
        out = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
        assert isinstance(out, dict)
        return {str(k): v for k, v in out.items()}
    if isinstance(cfg, Mapping):
        return dict(cfg)
    raise TypeError(
        f"load() takes a path (str or os.PathLike) or a mapping/DictConfig with 'name', got {type(cfg).__name__}"
    )


def _take(cfg: dict[str, Any], allowed: set[str], ignored: set[str], name: str) -> dict[str, Any]:
    unknown = sorted(set(cfg) - allowed - ignored)
    if unknown:
        raise ValueError(f"unknown keys {unknown} for policy {name!r}; it takes {sorted(allowed)}")
    return {k: v for k, v in cfg.items() if k in allowed and v is not None}


def _load_flow_config(cfg: dict[str, Any]) -> ChunkPolicy:
    from rl.policies.flow import FlowChunkPolicy, FlowConfig

    sampling = {"device", "temperature", "num_steps"}  # applied to a loaded policy; its other fields are trained
    training_fields = {f.name for f in dataclasses.fields(FlowConfig)} - sampling
    args = _take(cfg, {"checkpoint", "expect_layout"} | sampling, training_fields, "flow")
    if "checkpoint" not in args:
        raise ValueError("policy 'flow' needs 'checkpoint': the path of a .pt written by rerank-train-policy")
    expect = args.get("expect_layout")
    return FlowChunkPolicy.load(args["checkpoint"], None if expect is None else _as_dict(expect),
                                device=args.get("device", FlowConfig.device), temperature=args.get("temperature"),
                                num_steps=args.get("num_steps"))


def _load_sb3_config(cfg: dict[str, Any]) -> ChunkPolicy:
    from rl.policies.sb3 import SB3ChunkPolicy

    args = _take(cfg, {"path", "algo", "td3_noise_std", "device", "env_action_space"}, set(), "sb3")
    if "path" not in args:
        raise ValueError("policy 'sb3' needs 'path': the .zip written by model.save()")
    path = args.pop("path")
    algo = args.pop("algo", None)
    return SB3ChunkPolicy.load(path, algo, **args)


def _load_scripted(cfg: dict[str, Any]) -> ChunkPolicy:
    from rl.policies.scripted import make_scripted

    task = cfg.pop("task", None)
    if task is None:
        task = cfg.pop("task_name", None)
    if task is None:
        raise ValueError("policy 'scripted' needs 'task': the task name (e.g. 'reach')")
    return make_scripted(task, **{k: v for k, v in cfg.items() if v is not None})
