"""Episode recordings: what an evaluation keeps of an episode to film it afterwards (:mod:`rerank.videos`
replays and renders them), and their files.

A recording holds the episode's start, its joint commands, at each decision the chunk (and for a
reranked arm all N candidates with the critic's scores), its outcome and its start digest: plain
tensors in a dict, written with ``torch.save``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import torch

from rl import keys
from rl.data.rollout import EpisodeRecord

RECORDING_FORMAT = "chunk-rerank/recording"


def recording_from_episode(
    rec: EpisodeRecord, task: str, key: str, label: str, seed: int, state: np.ndarray | None = None
) -> dict:
    """What a replay needs of a finished episode: its start, its joint commands, its decisions
    (step, pose, chunk; and the candidates, their scores and the chosen index where the policy
    recorded them), its outcome and start digest. Plain tensors, for ``torch.save``."""
    d = rec.decisions
    out = {
        "format": RECORDING_FORMAT,
        "task": task,
        "key": key,
        "label": label,
        "episode": int(rec.episode),
        "variant": int(rec.variant),
        "seed": int(seed),
        "state": None if state is None else torch.as_tensor(state),
        "start_digest": rec.start_digest,
        "success": bool(rec.success),
        "return": float(rec.episode_return),
        "steps": int(rec.steps.shape[0]),
        "actions": rec.steps[keys.ACTION].to(torch.float32).clone(),
        "decision_t": d[keys.DECISION_T].clone(),
        "decision_pose": d[keys.POSE].clone() if keys.POSE in d.keys(True) else None,
        "chunks": d[keys.CHUNK].clone(),
        "candidates": None,
        "scores": None,
        "chosen": None,
    }
    if keys.DECISION_INFO in d.keys():
        info = d[keys.DECISION_INFO]
        if "candidates" in info.keys():
            out["candidates"] = info["candidates"].clone()
        out["scores"] = info["candidate_mean"].clone()
        out["chosen"] = info["chosen_index"].clone()
    return out


def recording_path(folder: Path, key: str, episode: int) -> Path:
    return Path(folder) / f"e{int(episode):05d}_{re.sub(r'[^A-Za-z0-9]+', '_', key).strip('_')}.pt"


def save_recording(path: Path, recording: dict) -> None:
    """Write atomically (a kill leaves the old file or none, never half of one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(recording, tmp)
    os.replace(tmp, path)


def load_recording(path: Path) -> dict:
    rec = torch.load(path, weights_only=False)
    if not isinstance(rec, dict) or rec.get("format") != RECORDING_FORMAT:
        raise ValueError(f"{path} is not an episode recording ({RECORDING_FORMAT})")
    return rec
