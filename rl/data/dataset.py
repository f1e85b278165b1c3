"""``EpisodeDataset``: the reader API over a dataset folder, with splits by episode and variant."""

from __future__ import annotations

import json
import warnings
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict

from rl import keys
from rl.data import store


@dataclass
class Split:
    train: TensorDict
    val: TensorDict
    val_episodes: list[int]
    val_variants: list[int]


def _by_episode(td: TensorDict) -> TensorDict:
    """Rows reordered by episode id; an episode's rows keep their order (a stable sort)."""
    if td.batch_size[0] == 0 or keys.EPISODE not in td.keys():
        return td
    ep = td.get(keys.EPISODE)
    if bool((ep[1:] >= ep[:-1]).all()):
        return td
    return td[torch.argsort(ep, stable=True)]


def split_mask(
    episodes: torch.Tensor, variants: torch.Tensor | None, by: str = "episode", val_fraction: float = 0.2, seed: int = 0
) -> tuple[torch.Tensor, list[int], list[int]]:
    """``(held-out row mask, held-out episodes, held-out variants)`` of rows with these per-row
    episode (and variant) ids: :func:`split_table`'s choice, from the id columns alone, so that a
    table too large for memory splits exactly as the same table in memory does."""
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    g = torch.Generator().manual_seed(seed)
    if by == "episode":
        eps = torch.unique(episodes)
        perm = eps[torch.randperm(len(eps), generator=g)]
        n_val = max(1, int(round(val_fraction * len(eps))))
        val_eps = perm[:n_val]
        mask = torch.isin(episodes, val_eps)
        val_vars: list[int] = []
    elif by == "variant":
        if variants is None:
            raise ValueError("split by variant needs a 'variant' column in the data")
        unique = torch.unique(variants)
        if len(unique) < 2:
            raise ValueError(f"split by variant needs >= 2 variants in the data, found {unique.tolist()}")
        perm = unique[torch.randperm(len(unique), generator=g)]
        n_val = max(1, int(round(val_fraction * len(unique))))
        val_v = perm[:n_val]
        mask = torch.isin(variants, val_v)
        val_eps = torch.unique(episodes[mask])
        val_vars = sorted(val_v.tolist())
    else:
        raise ValueError(f"split 'by' must be 'episode' or 'variant', got {by!r}")
    return mask, sorted(val_eps.tolist()), val_vars


def split_table(td: TensorDict, by: str = "episode", val_fraction: float = 0.2, seed: int = 0) -> Split:
    """Hold out whole episodes (``by="episode"``) or whole variants (``by="variant"``) of any
    table with ``"episode"`` and ``"variant"`` columns; the held-out episodes depend only on the
    episode (or variant) ids present and the seed, so every table of one dataset splits alike.

    Never random rows: rows of one episode are strongly correlated, so a row-level split
    would leak (the seed's lesson 3).
    """
    variants = td[keys.VARIANT] if by == "variant" else None
    mask, val_eps, val_vars = split_mask(td[keys.EPISODE], variants, by, val_fraction, seed)
    return Split(td[~mask], td[mask], val_eps, val_vars)


class EpisodeDataset:
    """A collected dataset: ``steps()`` and ``decisions()`` tables plus its manifest."""

    def __init__(self, root: Path, manifest: dict, shards: list[Path]):
        self.root = Path(root)
        self.manifest = manifest
        self.shards = shards
        self._steps: TensorDict | None = None
        self._decisions: TensorDict | None = None

    @classmethod
    def open(cls, path: str | Path) -> "EpisodeDataset":
        root = Path(path)
        mpath = root / store.MANIFEST
        if not mpath.exists():
            raise FileNotFoundError(
                f"{root} is not a chunk-rerank dataset: no {store.MANIFEST} (collect one with rerank-collect)"
            )
        manifest = json.loads(mpath.read_text())
        if manifest.get("schema_version") != store.SCHEMA_VERSION:
            raise ValueError(
                f"{root}: schema_version {manifest.get('schema_version')} but this reader needs {store.SCHEMA_VERSION}"
            )
        return cls(root, manifest, store.committed_shards(root))

    # ------------------------------------------------------------------ tables
    def steps(self) -> TensorDict:
        """Every step row, ordered by episode id (then step): the same table however the
        episodes were spread over workers, shards and resumed runs."""
        if self._steps is None:
            self._steps = _by_episode(store.cat_tables([store.load_table(s, "steps") for s in self.shards]))
        return self._steps

    def decisions(self) -> TensorDict:
        """Every decision row, ordered by episode id (then decision step), like :meth:`steps`."""
        if self._decisions is None:
            self._decisions = _by_episode(store.cat_tables([store.load_table(s, "decisions") for s in self.shards]))
        return self._decisions

    # ------------------------------------------------------------------ summary
    def episode_ids(self) -> list[int]:
        return sorted(e for s in self.shards for e in store.read_meta(s)["episodes"])

    @property
    def num_episodes(self) -> int:
        return sum(len(store.read_meta(s)["episodes"]) for s in self.shards)

    def success_rate(self) -> float:
        metas = [store.read_meta(s) for s in self.shards]
        n = sum(len(m["episodes"]) for m in metas)
        return sum(sum(m["success"]) for m in metas) / n if n else float("nan")

    @property
    def task(self) -> str:
        return self.manifest["task"]

    @property
    def hash(self) -> str:
        """Identifies the data: manifest config plus the committed episode ids."""
        return store.config_hash(
            {
                "manifest": {
                    k: v for k, v in self.manifest.items() if k not in ("episodes", "success_rate", "env_steps", "updated")
                },
                "episodes": self.episode_ids(),
            }
        )

    # ------------------------------------------------------------------ splits
    def split(self, by: str = "episode", val_fraction: float = 0.2, seed: int = 0, table: str = "decisions") -> Split:
        """Hold out whole episodes (``by="episode"``) or whole variants (``by="variant"``) of the
        decision (or step) table; see :func:`split_table`."""
        return split_table(self.decisions() if table == "decisions" else self.steps(), by, val_fraction, seed)

    def __repr__(self) -> str:
        return f"EpisodeDataset({self.root}, task={self.manifest.get('task')}, episodes={self.num_episodes}, shards={len(self.shards)})"


class UnionDataset(EpisodeDataset):
    """Several datasets of one task read as one: rows keep their dataset in ``"source"`` (its index)
    and get episode ids ``source * EPISODE_STRIDE + episode``, so whole-episode splits stay whole and
    no two datasets' episodes collide. Task, gamma, chunk length and state layout must agree; the
    union's tables hold the columns all parts share, and a :class:`UnionColumnsWarning` names the
    columns dropped and the parts that lack them (see :func:`shared_columns`)."""

    EPISODE_STRIDE = 10**9
    MUST_AGREE = ("task", "gamma", "chunk_len", "replan_every", "state_layout")

    def __init__(self, parts: list[EpisodeDataset]):
        if not parts:
            raise ValueError("a dataset union needs at least one dataset")
        first = parts[0]
        for other in parts[1:]:
            diff = [
                f"{k}: {first.manifest.get(k)!r} vs {other.manifest.get(k)!r}"
                for k in self.MUST_AGREE
                if first.manifest.get(k) != other.manifest.get(k)
            ]
            if diff:
                raise ValueError(f"{first.root} and {other.root} cannot train one model: " + "; ".join(diff))
        manifest = {
            **first.manifest,
            "sources": [str(p.root) for p in parts],
            "policies": [p.manifest.get("policy") for p in parts],
        }
        super().__init__(first.root, manifest, [s for p in parts for s in p.shards])
        self.parts = parts

    def _union(self, table: str) -> TensorDict:
        tables = []
        for i, part in enumerate(self.parts):
            td = getattr(part, table)().clone()
            td.set(keys.EPISODE, td.get(keys.EPISODE) + i * self.EPISODE_STRIDE)
            td.set(keys.SOURCE, torch.full((td.shape[0],), i, dtype=torch.int64))
            tables.append(td)
        shared, dropped = shared_columns([column_specs(td) for td in tables], [str(p.root) for p in self.parts])
        if dropped:
            warn_dropped(dropped, table)
        return torch.cat([td.select(*shared) for td in tables], 0)

    def steps(self) -> TensorDict:
        if self._steps is None:
            self._steps = self._union("steps")
        return self._steps

    def decisions(self) -> TensorDict:
        if self._decisions is None:
            self._decisions = self._union("decisions")
        return self._decisions

    def episode_ids(self) -> list[int]:
        return [i * self.EPISODE_STRIDE + e for i, p in enumerate(self.parts) for e in p.episode_ids()]

    @property
    def hash(self) -> str:
        return store.config_hash([p.hash for p in self.parts])


class UnionColumnsWarning(UserWarning):
    """A dataset union left out columns that not every part has alike."""


def column_specs(td: TensorDict) -> dict[Hashable, tuple[tuple[int, ...], torch.dtype]]:
    """Each leaf column of ``td``: its shape per row and dtype."""
    return {k: (tuple(td.get(k).shape[1:]), td.get(k).dtype) for k in td.keys(include_nested=True, leaves_only=True)}


def shared_columns(specs: Sequence[Mapping[Hashable, tuple]], names: Sequence[str]) -> tuple[list, dict[Hashable, str]]:
    """``(shared, dropped)``: the columns every part (``specs[i]``, named ``names[i]``) has with
    one row shape and dtype, in the first part's order, and each other column with why it is
    left out ("missing from <parts>", or the parts' differing shapes). A policy's own
    diagnostics (a reranked policy's ``"info"``, absent from another policy's data or sized by
    its N) are the usual ones."""
    first, *rest = specs
    shared = [k for k, spec in first.items() if all(other.get(k) == spec for other in rest)]
    every = list(dict.fromkeys(k for s in specs for k in s))
    dropped = {}
    for k in every:
        if k in shared:
            continue
        missing = [n for s, n in zip(specs, names) if k not in s]
        kinds = {s[k] for s in specs if k in s}
        why = [f"missing from {', '.join(missing)}"] if missing else []
        if len(kinds) > 1:
            why.append(
                "differs: "
                + "; ".join(f"{n} {tuple(s[k][0])} {str(s[k][1]).replace('torch.', '')}" for s, n in zip(specs, names) if k in s)
            )
        dropped[k] = ", ".join(why)
    return shared, dropped


def column_name(key: Hashable) -> str:
    """A column key as it reads in a message: ``info.chosen`` for a nested key."""
    return ".".join(key) if isinstance(key, tuple) else str(key)


def warn_dropped(dropped: Mapping[Hashable, str], table: str) -> None:
    """Say which columns a union leaves out of its ``table`` table, and why (one warning)."""
    what = "; ".join(f"{column_name(k)!r} ({why})" for k, why in dropped.items())
    warnings.warn(
        f"the dataset union's {table} table leaves out the columns its parts do not share alike: {what}",
        UnionColumnsWarning,
        stacklevel=3,
    )


def open_datasets(paths) -> EpisodeDataset:
    """One dataset folder, or a list of them read as a :class:`UnionDataset`."""
    if isinstance(paths, (list, tuple)):
        parts = [EpisodeDataset.open(p) for p in paths]
        return parts[0] if len(parts) == 1 else UnionDataset(parts)
    return EpisodeDataset.open(paths)
