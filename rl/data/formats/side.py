"""The side file: what a LeRobot or Minari dataset has no place for, kept next to it.

An exported dataset holds the frames (observations, actions, rewards, done flags) in the
target format's own fields. What those fields cannot hold goes here, so that an import
restores the project's tables bit for bit:

* the original manifest (task, policy, gamma, chunk length, replan stride, state layout, ...);
* per episode: its id (the formats number episodes 0..E-1), its variant, its start-state
  digest, and (LeRobot, whose frames end with the last step's observation) the observation
  after its last step;
* the decisions' own columns: ``t``, the full sampled ``chunk`` ``[T, D]`` (formats hold only
  the executed target of each step), ``sim_state``, the reranker's ``info`` diagnostics;
* any step or decision column that the rebuild (:mod:`rl.data.formats.rebuild`) does not
  reproduce exactly from the format's fields (normally none; the exporter checks every column).

Layout, in a folder ``F`` (LeRobot: ``meta/``; Minari: the dataset's folder, next to ``data/``)::

    F/chunk_rerank.json               what is here, the manifest, the per-episode lists, the column specs
    F/chunk_rerank/episodes.parquet   episode, variant, final next observation (when stored)
    F/chunk_rerank/decisions.parquet  episode, t, chunk, sim_state, info.*, residual decision columns
    F/chunk_rerank/steps.parquet      residual step columns (only when there are some)

Tools that do not know this file ignore it; an import that finds no side file (or one whose
episodes do not match the frames, as after editing the dataset with other tools) imports the
dataset as a foreign one and says what it filled in.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq
import torch
from tensordict import TensorDict

from rl import __version__ as package_version
from rl import keys
from rl.data.formats.columns import ColumnSpec, Key, differing_keys, leaves, table_of, tensordict_of
from rl.data.formats.rebuild import DERIVED_DECISION_KEYS, build_decisions, complete_steps, episode_bounds, positions

SIDE_JSON = "chunk_rerank.json"
SIDE_DIR = "chunk_rerank"
KIND = "chunk-rerank side data"
VERSION = 1


@dataclass
class SideData:
    """Everything of a project dataset that the target format's fields do not hold."""

    manifest: dict
    episodes: list[int]
    variants: list[int]
    lengths: list[int]
    start_digests: list[str]
    step_specs: list[ColumnSpec]  # the original step table's leaves
    decision_specs: list[ColumnSpec]  # the original decision table's leaves
    columns: list[ColumnSpec]  # the format's own columns and the keys they hold
    decisions: TensorDict  # episode, t, chunk and the other columns of the decisions' own
    final_obs: TensorDict | None = None  # [E], where the format does not hold it
    residual_steps: TensorDict | None = None
    notes: str = ""

    @property
    def gamma(self) -> float:
        return float(self.manifest["gamma"])

    def matches(self, episode_lengths: list[int]) -> bool:
        """Whether these side data describe frames with these episode lengths (in order)."""
        return list(episode_lengths) == list(self.lengths)

    def column(self, name: str) -> ColumnSpec | None:
        return next((c for c in self.columns if c.column == name), None)


def _specs(td: TensorDict) -> list[ColumnSpec]:
    return [ColumnSpec.of(k, v) for k, v in leaves(td)]


def _start_digests(ds) -> dict[int, str]:
    from rl.data import store

    out: dict[int, str] = {}
    for shard in ds.shards:
        meta = store.read_meta(shard)
        out.update(zip(meta["episodes"], meta.get("start_digests", [""] * len(meta["episodes"]))))
    return out


def plan(ds, frame_keys: list[Key], columns: list[ColumnSpec], *, final_obs_in_format: bool) -> SideData:
    """The side data of exporting ``ds`` to a format whose fields hold the step columns
    ``frame_keys`` (stored as ``columns``), with or without each episode's final observation.
    A format without a ``"step"`` column among ``frame_keys`` gives steps ``0..n-1`` per episode.

    Rebuilds the tables from exactly what the import will have and keeps every column the
    rebuild does not reproduce bit for bit.
    """
    steps, decisions = ds.steps(), ds.decisions()
    gamma = float(ds.manifest["gamma"])
    starts, ends, ids = episode_bounds(steps.get(keys.EPISODE))
    last = torch.tensor(ends, dtype=torch.int64) - 1
    final_obs = steps.get(("next", keys.OBS))[last].clone()
    variants = steps.get(keys.VARIANT)[torch.tensor(starts, dtype=torch.int64)]
    frames = TensorDict({}, batch_size=steps.batch_size)
    for k in [*frame_keys, (keys.EPISODE,)]:
        frames.set(k, steps.get(k))
    if (keys.STEP,) not in frame_keys:
        frames.set(keys.STEP, positions([e - s for s, e in zip(starts, ends)]))
    rebuilt = complete_steps(frames, gamma=gamma, final_obs=final_obs, variants=variants)
    residual = differing_keys(steps, rebuilt)
    own = [k for k in decisions.keys() if k not in DERIVED_DECISION_KEYS]
    side_dec = decisions.select(keys.EPISODE, keys.DECISION_T, keys.CHUNK, *own)
    rebuilt_dec = build_decisions(steps, gamma=gamma, side=side_dec)
    for k in differing_keys(decisions, rebuilt_dec):
        side_dec.set(k, decisions.get(k))
    digests = _start_digests(ds)
    return SideData(
        manifest=dict(ds.manifest),
        episodes=ids,
        variants=variants.tolist(),
        lengths=[e - s for s, e in zip(starts, ends)],
        start_digests=[digests.get(e, "") for e in ids],
        step_specs=_specs(steps),
        decision_specs=_specs(decisions),
        columns=columns,
        decisions=side_dec,
        final_obs=None if final_obs_in_format else final_obs,
        residual_steps=steps.select(*residual) if residual else None,
    )


def dropped_without(side: SideData) -> list[str]:
    """What an export without the side file loses (reported instead of written)."""
    out = [
        "the manifest (task, policy, gamma, chunk length, replan stride, state layout)",
        "episode ids and variants (the format numbers episodes 0..E-1)",
        "decision rows' t, full sampled chunks"
        + "".join(f", {k}" for k in side.decisions.keys() if k not in (keys.EPISODE, keys.DECISION_T, keys.CHUNK)),
    ]
    if side.final_obs is not None:
        out.append("the observation after each episode's last step")
    if side.residual_steps is not None:
        out.append("step columns " + ", ".join(".".join(k) for k, _ in leaves(side.residual_steps)))
    return out


def write(folder: Path, side: SideData) -> list[Path]:
    """Write ``side`` into ``folder``; returns the files written."""
    folder = Path(folder)
    (folder / SIDE_DIR).mkdir(parents=True, exist_ok=True)
    tables: dict[str, TensorDict] = {"decisions": side.decisions}
    ep_td = TensorDict(
        {
            keys.EPISODE: torch.tensor(side.episodes, dtype=torch.int64),
            keys.VARIANT: torch.tensor(side.variants, dtype=torch.int64),
        },
        batch_size=[len(side.episodes)],
    )
    if side.final_obs is not None:
        ep_td.set(("next", keys.OBS), side.final_obs)
    tables["episodes"] = ep_td
    if side.residual_steps is not None:
        tables["steps"] = side.residual_steps
    written, specs = [], {}
    for name, td in tables.items():
        specs[name] = _specs(td)
        path = folder / SIDE_DIR / f"{name}.parquet"
        pq.write_table(table_of(td, specs[name]), path)
        written.append(path)
    doc = {
        "kind": KIND,
        "version": VERSION,
        "written_by": f"chunk-rerank {package_version}",
        "about": (
            "What the dataset's own fields cannot hold: chunk-rerank's manifest, episode ids, variants and "
            "start digests, the decision rows' t and full sampled chunks (with sim_state and info where "
            "recorded), and any column the format does not reproduce exactly. rerank-import restores the "
            "dataset from the format's fields plus these; other tools can ignore them. "
            "See rl/data/formats/side.py." + (" " + side.notes if side.notes else "")
        ),
        "manifest": side.manifest,
        "episodes": side.episodes,
        "variants": side.variants,
        "lengths": side.lengths,
        "start_digests": side.start_digests,
        "step_columns": [s.to_dict() for s in side.step_specs],
        "decision_columns": [s.to_dict() for s in side.decision_specs],
        "format_columns": [s.to_dict() for s in side.columns],
        "tables": {name: [s.to_dict() for s in sp] for name, sp in specs.items()},
    }
    (folder / SIDE_JSON).write_text(json.dumps(doc, indent=1, default=str))
    written.append(folder / SIDE_JSON)
    return written


def read(folder: Path) -> SideData | None:
    """The side data in ``folder``, or ``None`` when there is none."""
    path = Path(folder) / SIDE_JSON
    if not path.exists():
        return None
    doc = json.loads(path.read_text())
    if doc.get("kind") != KIND or int(doc.get("version", -1)) > VERSION:
        raise ValueError(
            f"{path} is not chunk-rerank side data of version <= {VERSION} (kind {doc.get('kind')!r}, "
            f"version {doc.get('version')!r}); upgrade chunk-rerank or remove the file to import the frames only"
        )
    tables = {}
    for name, sp in doc["tables"].items():
        specs = [ColumnSpec.from_dict(s) for s in sp]
        tables[name] = tensordict_of(pq.read_table(Path(folder) / SIDE_DIR / f"{name}.parquet"), specs)
    ep_td = tables["episodes"]
    final_obs = ep_td.get(("next", keys.OBS)) if ("next", keys.OBS) in ep_td.keys(True) else None
    return SideData(
        manifest=doc["manifest"],
        episodes=[int(e) for e in doc["episodes"]],
        variants=[int(v) for v in doc["variants"]],
        lengths=[int(n) for n in doc["lengths"]],
        start_digests=list(doc["start_digests"]),
        step_specs=[ColumnSpec.from_dict(s) for s in doc["step_columns"]],
        decision_specs=[ColumnSpec.from_dict(s) for s in doc["decision_columns"]],
        columns=[ColumnSpec.from_dict(s) for s in doc["format_columns"]],
        decisions=tables["decisions"],
        final_obs=final_obs,
        residual_steps=tables.get("steps"),
    )
