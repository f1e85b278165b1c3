"""From a format reader's frames to a project dataset folder (``rerank-import``'s second half).

A reader (:mod:`rl.data.formats.lerobot`, :mod:`rl.data.formats.minari`) hands over a
:class:`Source`: the step columns it found, our side data when the dataset carries matching side
data, and what it knows of the task. :func:`finish_import` rebuilds the step and decision rows
(:mod:`rl.data.formats.rebuild`), restores what the side data kept, and writes the dataset as
``rerank-collect`` does (shards of whole episodes, then ``manifest.json``), into a temporary
folder renamed into place, so a failed import leaves nothing half-written under ``out``.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict

from rl import __version__ as package_version
from rl import keys
from rl.data import store
from rl.data.formats.columns import leaves, select_like
from rl.data.formats.config import ImportConfig
from rl.data.formats.rebuild import DERIVED_DECISION_KEYS, Report, build_decisions, complete_steps, episode_bounds
from rl.data.formats.side import SideData

DEFAULT_GAMMA = 0.99
DEFAULT_CHUNK_LEN = 16
DEFAULT_REPLAN_EVERY = 8


@dataclass
class Source:
    """What a format reader found in a dataset."""

    format: str
    path: str
    frames: TensorDict  # step columns ordered by episode then step, with "episode" and "step"
    side: SideData | None = None
    final_obs: TensorDict | None = None  # [E]: the observation after each episode's last step
    task: str = "unknown"
    task_config: dict = field(default_factory=dict)
    state_layout: list = field(default_factory=list)
    report: Report = field(default_factory=Report)


def check_out(out: Path, overwrite: bool, marker: str, what: str) -> None:
    """Refuse to write into a non-empty ``out`` unless ``overwrite``, and even then unless it holds
    ``marker`` (it is a dataset of the kind being written, never some other folder)."""
    if not out.exists() or not any(out.iterdir()):
        return
    if not overwrite:
        raise ValueError(f"{out} already exists and is not empty; choose another out= or pass overwrite=true to replace it")
    if not (out / marker).exists():
        raise ValueError(f"{out} is not {what} (no {marker}); overwrite=true replaces only such a folder, choose another out=")


def write_dataset(
    out: Path,
    steps: TensorDict,
    decisions: TensorDict,
    manifest: dict,
    *,
    start_digests: list[str] | None = None,
    shard_episodes: int = 32,
    overwrite: bool = False,
) -> Path:
    """Write the tables as a dataset folder (shards of ``shard_episodes`` whole episodes, then the manifest)."""
    out = Path(out).expanduser().resolve()
    check_out(out, overwrite, store.MANIFEST, "a chunk-rerank dataset")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".tmp-{out.name}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        s_starts, s_ends, ids = episode_bounds(steps.get(keys.EPISODE))
        d_starts, d_ends, d_ids = episode_bounds(decisions.get(keys.EPISODE))
        if d_ids != ids:
            raise ValueError("decision rows and step rows hold different episodes")
        success = steps.get(keys.SUCCESS_NEXT)
        for g in range(0, len(ids), max(1, int(shard_episodes))):
            j = min(g + int(shard_episodes), len(ids))
            st, dt = steps[s_starts[g] : s_ends[j - 1]].clone(), decisions[d_starts[g] : d_ends[j - 1]].clone()
            meta = {
                "episodes": ids[g:j],
                "success": [bool(success[s_starts[i] : s_ends[i]].any()) for i in range(g, j)],
                "steps": int(st.shape[0]),
                "worker": 0,
            }
            if start_digests is not None:
                meta["start_digests"] = start_digests[g:j]
            store.commit_shard(tmp, f"i{g:07d}", st, dt, meta)
        store.write_json_atomic(tmp / store.MANIFEST, manifest)
        if out.exists():
            shutil.rmtree(out)
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _episode_success(steps: TensorDict) -> list[bool]:
    starts, ends, _ = episode_bounds(steps.get(keys.EPISODE))
    success = steps.get(keys.SUCCESS_NEXT)
    return [bool(success[s:e].any()) for s, e in zip(starts, ends)]


def finish_import(src: Source, cfg: ImportConfig) -> tuple[Path, Report]:
    """Rebuild ``src`` into the dataset folder ``cfg.out``; returns it and the import report.

    ``cfg`` (an :class:`~rl.data.formats.config.ImportConfig`): ``out``, ``overwrite``, ``gamma``,
    ``chunk_len``, ``replan_every`` (``None``: the side data's, else 0.99 / 16 / 8), ``task``
    (``None``: the side data's or the reader's), ``shard_episodes``.
    """
    side, report = src.side, src.report
    gamma = float(cfg.gamma) if cfg.gamma is not None else (side.gamma if side else DEFAULT_GAMMA)
    exact = side is not None and gamma == side.gamma
    if side is not None and not exact:
        report.filled.append(f"return_to_go, reward_k: recomputed with gamma={gamma} (the data were collected with {side.gamma})")
    steps = _import_steps(src, gamma, exact)
    decisions, chunk_len, replan_every = _import_decisions(src, cfg, steps, gamma, exact)
    origin = {
        "format": src.format,
        "path": src.path,
        "imported": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "package_version": package_version,
        **report.to_dict(),
    }
    manifest = _import_manifest(src, cfg, steps, origin, gamma=gamma, chunk_len=chunk_len, replan_every=replan_every)
    out = write_dataset(
        Path(cfg.out),
        steps,
        decisions,
        manifest,
        start_digests=side.start_digests if side else None,
        shard_episodes=int(cfg.shard_episodes),
        overwrite=bool(cfg.overwrite),
    )
    (out / "import_report.json").write_text(json.dumps(origin, indent=2))
    return out, report


def _import_steps(src: Source, gamma: float, exact: bool) -> TensorDict:
    """The step rows rebuilt from the frames, with what the side data kept put back (``exact``: its gamma is ``gamma``)."""
    side, report = src.side, src.report
    final_obs = src.final_obs if src.final_obs is not None else (side.final_obs if side else None)
    variants = torch.tensor(side.variants, dtype=torch.int64) if side else None
    steps = complete_steps(src.frames, gamma=gamma, final_obs=final_obs, variants=variants, report=None if side else report)
    if side is not None:
        if exact and side.residual_steps is not None:
            for k, v in leaves(side.residual_steps):
                steps.set(k, v)
        steps = select_like(steps, side.step_specs)
        report.restored.append("episode ids, variants and start digests")
        if side.final_obs is not None:
            report.restored.append("the observation after each episode's last step")
    return steps


def _import_decisions(
    src: Source, cfg: ImportConfig, steps: TensorDict, gamma: float, exact: bool
) -> tuple[TensorDict, int, int]:
    """The decision rows, their ``chunk_len`` and ``replan_every``: the recorded ones where the side data's
    decisions fit those, else cut every ``replan_every`` steps."""
    side, report = src.side, src.report
    m = side.manifest if side else {}
    chunk_len = int(cfg.chunk_len) if cfg.chunk_len is not None else int(m.get("chunk_len", DEFAULT_CHUNK_LEN))
    replan_every = int(cfg.replan_every) if cfg.replan_every is not None else int(m.get("replan_every", DEFAULT_REPLAN_EVERY))
    restore = side is not None and (chunk_len, replan_every) == (int(m.get("chunk_len", -1)), int(m.get("replan_every", -1)))
    if restore:
        side_dec = side.decisions if exact else side.decisions.exclude(*DERIVED_DECISION_KEYS)
        decisions = select_like(build_decisions(steps, gamma=gamma, side=side_dec), side.decision_specs)
        report.restored.append(
            "decision rows: " + ", ".join(k for k in side.decisions.keys() if k != keys.EPISODE) + " (the full sampled chunks)"
        )
    else:
        decisions = build_decisions(steps, gamma=gamma, chunk_len=chunk_len, replan_every=replan_every)
        report.filled.append(
            f"decision rows: one every {replan_every} steps, chunk = the next {chunk_len} targets "
            "(the last one repeated past the episode's end)"
        )
        if side is not None:
            report.dropped.append(
                "the recorded decisions (sampled chunks, sim_state, info): chunk_len/replan_every differ from the data's"
            )
    return decisions, chunk_len, replan_every


def _import_manifest(
    src: Source, cfg: ImportConfig, steps: TensorDict, origin: dict, *, gamma: float, chunk_len: int, replan_every: int
) -> dict:
    """The imported dataset's manifest: the side data's, updated, or one written as a collection's would be."""
    side = src.side
    n_eps = len(episode_bounds(steps.get(keys.EPISODE))[2])
    success = _episode_success(steps)
    if side is not None:
        manifest = {
            **side.manifest,
            "gamma": gamma,
            "chunk_len": chunk_len,
            "replan_every": replan_every,
            "imported_from": origin,
        }
    else:
        manifest = {
            "schema_version": store.SCHEMA_VERSION,
            "package_version": package_version,
            "task": str(cfg.task or src.task),
            "task_config": {"name": str(cfg.task)} if cfg.task else (src.task_config or {"name": src.task}),
            "variant_set": "seen",
            "variant_ids": sorted(set(steps.get(keys.VARIANT).tolist())) or [0],
            "state_layout": src.state_layout,
            "policy": {"name": "imported", "format": src.format, "source": src.path},
            "gamma": gamma,
            "chunk_len": chunk_len,
            "replan_every": replan_every,
            "seed": 0,
            "episodes_requested": n_eps,
            "episodes": n_eps,
            "success_rate": (sum(success) / n_eps) if n_eps else None,
            "env_steps": int(steps.shape[0]),
            "updated": origin["imported"],
            "imported_from": origin,
        }
    if side is not None and cfg.task:
        manifest["task"] = str(cfg.task)
    return manifest
