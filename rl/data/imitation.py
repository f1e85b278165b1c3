"""Behaviour cloning from a dataset folder, as ``rerank-train-policy`` does: fit a chunk policy to
the dataset's episodes (all of them, or only the successful ones for filtered BC).

Two kinds of training rows (``rows`` in ``configs/train_policy.yaml``):

* ``decisions`` (the default): the chunks the data's policy sampled at its decisions (all ``T``
  steps, also the part that was never executed), one row per decision.
* ``steps``: at every control step ``t`` of an episode, the observation and the window of the
  next ``T`` *executed* targets ``target[t : t + T]`` (the episode's last target repeated past its
  end), the way Diffusion Policy and ACT cut demonstrations into chunks: ``replan_every`` times
  more rows, for data that has no sampled chunks. A window that starts between two decisions
  mixes two chunks, and the observation does not show how far the first one had got (the
  scripted lift policy counts its closing steps inside the chunk): a flow trained on the 500
  noise-0 lift demonstrations this way lifted before the gripper had closed and succeeded in 39%
  of unseen-variant episodes, against 95.5% trained on the decisions (docs/architecture.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from tensordict import TensorDict

from rl import keys
from rl.data.dataset import EpisodeDataset, split_table
from rl.outputs import run_dir


def step_windows(steps: TensorDict, chunk_len: int) -> TensorDict:
    """Training rows at every step: ``("observation", ...)``, ``"chunk" [T, D]`` = the next
    ``chunk_len`` executed targets (the last one repeated past the episode's end), ``"episode"``,
    ``"variant"`` and ``"success"`` (the episode's). ``steps``: a step table ordered by episode then step."""
    ep = steps.get(keys.EPISODE)
    n = ep.shape[0]
    is_last = torch.ones(n, dtype=torch.bool)
    is_last[:-1] = ep[1:] != ep[:-1]
    # the index of each row's episode's last row: a reversed running minimum over the last rows
    last_rows = torch.where(is_last, torch.arange(n), torch.full((n,), n, dtype=torch.long))
    last = torch.flip(torch.cummin(torch.flip(last_rows, [0]), 0).values, [0])
    window = (torch.arange(n)[:, None] + torch.arange(chunk_len)[None, :]).minimum(last[:, None])  # [N, T]
    succeeded = torch.zeros(int(ep.max()) + 1, dtype=torch.bool)
    succeeded[ep[steps.get(("next", "success")).reshape(n)]] = True
    return TensorDict({keys.OBS: steps.get(keys.OBS), keys.CHUNK: steps.get(keys.TARGET)[window], keys.EPISODE: ep,
                       keys.VARIANT: steps.get(keys.VARIANT), keys.SUCCESS: succeeded[ep]}, batch_size=[n])


def training_rows(ds: EpisodeDataset, rows: str) -> TensorDict:
    """The rows a chunk policy is fitted on (see the module docstring)."""
    if rows == "decisions":
        return ds.decisions()
    if rows == "steps":
        return step_windows(ds.steps(), int(ds.manifest["chunk_len"]))
    raise ValueError(f"rows must be 'steps' or 'decisions', got {rows!r}")


def train_policy_from_config(cfg: dict) -> tuple[Path, dict]:
    from rl.policies.flow import FlowConfig, train_flow

    torch.set_num_threads(int(cfg.get("torch_threads", 2)))
    policy_cfg = dict(cfg["policy"])
    name = policy_cfg.pop("name", "flow")
    if name != "flow":
        raise ValueError(f"rerank-train-policy trains policy=flow; got policy={name!r}")
    policy_cfg.pop("checkpoint", None)
    policy_cfg["seed"] = int(cfg.get("seed", policy_cfg.get("seed", 0)))
    flow_cfg = FlowConfig.from_mapping(policy_cfg)
    ds = EpisodeDataset.open(cfg["dataset"])
    split = split_table(training_rows(ds, str(cfg.get("rows", "decisions"))), by="episode",
                        val_fraction=float(cfg.get("val_fraction", 0.1)), seed=int(cfg.get("seed", 0)))
    train, val = split.train, split.val
    if bool(cfg.get("success_only", False)):  # filtered BC: imitate only the episodes that succeeded
        train, val = train[train.get(keys.SUCCESS).reshape(-1)], val[val.get(keys.SUCCESS).reshape(-1)]
        if train.shape[0] == 0:
            raise ValueError(f"success_only=true but {cfg['dataset']} has no successful training episode")
    out = run_dir(cfg)
    collected = ds.manifest.get("task_config") or {}  # the task's frame as collected, where it names one
    frame = {k: collected[k] for k in ("chunk_frame", "object_block") if collected.get(k)} or None
    policy, metrics = train_flow(flow_cfg, train, val, progress=bool(cfg.get("progress", True)), task=ds.task, task_frame=frame)
    path = policy.save(out / "policy.pt")
    metrics.update(dataset=str(ds.root), dataset_hash=ds.hash, command_config=cfg)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str))
    print(f"flow policy: final val loss {metrics['val_loss'][-1] if metrics.get('val_loss') else float('nan'):.4f}")
    print(f"checkpoint: {path}")
    return path, metrics
