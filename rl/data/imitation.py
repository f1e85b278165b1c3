"""Behaviour cloning from a dataset folder, as ``rerank-train-policy`` does: fit a chunk policy to
the dataset's episodes (all of them, or only the successful ones for filtered BC), from scratch
or fine-tuning a trained policy (``init``).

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

Which episodes are imitated, and how much each counts (``bc`` in the config, :class:`BCRule`), the
improve step of expert iteration / ReST-style self-training (``rerank-improve``):

* ``filter``: ``all``; ``success`` (filtered BC: the episodes that succeeded, the usual choice
  with a binary success signal: it imitates exactly the behaviour that reached the goal and needs
  no scale for the reward); ``top_fraction`` (the ``ceil(top_fraction * E)`` episodes of highest
  discounted return, ties broken by the lower episode id: for returns without a success
  threshold, and to keep only the fastest successes when most episodes succeed).
* ``weighting``: ``none``, or ``exp_return``: reward-weighted regression, episode ``e`` weighted by
  ``exp(beta * (R_e - max R))`` (normalised to mean 1 over the training rows; the loss is the
  weighted mean over rows). ``R_e`` is the episode's discounted return, so with the sparse success
  reward a success counts more the sooner it came and a failure by ``exp(-beta * max R)``;
  ``beta`` sets how sharply. Episode returns rather than each decision's return-to-go: a
  decision's return-to-go grows towards the end of any successful episode, which says when it
  was taken, not how good its chunk was.

Filter and weights are computed from the whole dataset's episodes (thresholds and ``max R`` are
global), then applied to the training and held-out rows of the split.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from tensordict import TensorDict

from rl import keys
from rl.config import plain, typed
from rl.data.config import BCFilter, TrainPolicyConfig
from rl.data.dataset import EpisodeDataset, open_datasets, split_table
from rl.outputs import run_dir, write_json
from rl.policies.config import policy_config
from rl.threads import config_threads, set_torch_threads

FILTERS = ("all", "success", "top_fraction")
WEIGHTINGS = ("none", "exp_return")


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
    # indexed by position among the episodes present: a union's ids are offset by 1e9 per dataset
    _, slot = torch.unique(ep, return_inverse=True)
    succeeded = torch.zeros(int(slot.max()) + 1, dtype=torch.bool)
    succeeded[slot[steps.get(("next", "success")).reshape(n)]] = True
    return TensorDict(
        {
            keys.OBS: steps.get(keys.OBS),
            keys.CHUNK: steps.get(keys.TARGET)[window],
            keys.EPISODE: ep,
            keys.VARIANT: steps.get(keys.VARIANT),
            keys.SUCCESS: succeeded[slot],
        },
        batch_size=[n],
    )


def training_rows(ds: EpisodeDataset, rows: str) -> TensorDict:
    """The rows a chunk policy is fitted on (see the module docstring)."""
    if rows == "decisions":
        return ds.decisions()
    if rows == "steps":
        return step_windows(ds.steps(), int(ds.manifest["chunk_len"]))
    raise ValueError(f"rows must be 'steps' or 'decisions', got {rows!r}")


@dataclass(frozen=True)
class BCRule:
    """Which episodes behaviour cloning imitates and how much each counts (see the module docstring)."""

    filter: str = "all"
    top_fraction: float = 0.5
    weighting: str = "none"
    beta: float = 10.0

    def __post_init__(self) -> None:
        if self.filter not in FILTERS:
            raise ValueError(f"bc.filter must be one of {list(FILTERS)}, got {self.filter!r}")
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"bc.weighting must be one of {list(WEIGHTINGS)}, got {self.weighting!r}")
        if not 0.0 < float(self.top_fraction) <= 1.0:
            raise ValueError(f"bc.top_fraction must be in (0, 1], got {self.top_fraction!r}")
        if not float(self.beta) >= 0.0:
            raise ValueError(f"bc.beta must be >= 0, got {self.beta!r}")

    @classmethod
    def from_config(cls, cfg: TrainPolicyConfig) -> "BCRule":
        """The rule of a ``rerank-train-policy`` config: its ``bc`` section, with the older
        ``success_only: true`` meaning ``bc.filter=success``."""
        bc = cfg.bc
        rule_filter = str(bc.filter)
        if cfg.success_only:
            if bc.filter not in (BCFilter.all, BCFilter.success):
                raise ValueError(f"success_only=true contradicts bc.filter={str(bc.filter)!r}; set only one of them")
            rule_filter = "success"
        return cls(filter=rule_filter, top_fraction=bc.top_fraction, weighting=str(bc.weighting), beta=bc.beta)


@dataclass
class EpisodeOutcomes:
    """Per episode of a decision table: its id, success and discounted return (the return-to-go
    of its first decision), ids ascending."""

    episodes: torch.Tensor
    success: torch.Tensor
    returns: torch.Tensor

    @classmethod
    def of(cls, decisions: TensorDict) -> "EpisodeOutcomes":
        ep = decisions.get(keys.EPISODE).reshape(-1)
        ids, inv = torch.unique(ep, return_inverse=True)
        t = decisions.get(keys.DECISION_T).reshape(-1)
        first_t = torch.full((len(ids),), torch.iinfo(torch.int64).max).scatter_reduce(0, inv, t, "amin")
        is_first = t == first_t[inv]
        returns = torch.zeros(len(ids), dtype=torch.float64)
        returns[inv[is_first]] = decisions.get(keys.RETURN_TO_GO).reshape(-1)[is_first].double()
        success = torch.zeros(len(ids), dtype=torch.bool)
        success[inv[decisions.get(keys.SUCCESS).reshape(-1)]] = True
        return cls(ids, success, returns)

    def selected(self, rule: BCRule) -> torch.Tensor:
        """The ids of the episodes ``rule.filter`` keeps."""
        if rule.filter == "all":
            return self.episodes
        if rule.filter == "success":
            return self.episodes[self.success]
        k = math.ceil(float(rule.top_fraction) * len(self.episodes))
        order = sorted(range(len(self.episodes)), key=lambda i: (-float(self.returns[i]), int(self.episodes[i])))
        return torch.sort(self.episodes[torch.tensor(order[:k], dtype=torch.long)]).values

    def weights(self, rule: BCRule) -> torch.Tensor:
        """Per episode (aligned with :attr:`episodes`): ``exp(beta * (R_e - max R))``, or ones."""
        if rule.weighting == "none" or len(self.returns) == 0:
            return torch.ones(len(self.episodes), dtype=torch.float64)
        return torch.exp(float(rule.beta) * (self.returns - self.returns.max()))

    def lookup(self, episodes: torch.Tensor) -> torch.Tensor:
        """The position in :attr:`episodes` of each id of ``episodes`` (all must be present)."""
        return torch.searchsorted(self.episodes, episodes.reshape(-1))


def select_rows(rows: TensorDict, outcomes: EpisodeOutcomes, rule: BCRule) -> tuple[TensorDict, torch.Tensor | None]:
    """The rows of the episodes ``rule`` keeps and their weights (``None`` when unweighted)."""
    keep = torch.isin(rows.get(keys.EPISODE).reshape(-1), outcomes.selected(rule))
    kept = rows[keep]
    if rule.weighting == "none":
        return kept, None
    w = outcomes.weights(rule)[outcomes.lookup(kept.get(keys.EPISODE))]
    return kept, w.float()


def train_policy_from_config(cfg: TrainPolicyConfig | Mapping[str, Any]) -> tuple[Path, dict]:
    """Behaviour-clone (or, with ``init``, fine-tune) a flow policy on ``dataset`` (a folder, or a
    list read as one :class:`~rl.data.dataset.UnionDataset`) under the ``bc`` rule; writes
    ``policy.pt`` and ``metrics.json`` into the run folder.

    ``cfg``: the command's config (:class:`~rl.data.config.TrainPolicyConfig`), or a mapping of
    its fields, typed with the schema's defaults (an unknown key is a ``ValueError``)."""
    from rl.policies.flow import FlowChunkPolicy, FlowConfig, train_flow

    if isinstance(cfg, Mapping) and isinstance(cfg.get("policy"), Mapping):  # before typing another policy's schema
        _check_flow(cfg["policy"].get("name"))
    cfg = typed(TrainPolicyConfig, cfg)
    set_torch_threads(config_threads(cfg, training=True))  # one training process
    policy_cfg = policy_config(cfg.policy)
    _check_flow(policy_cfg.name)
    # the flow's own fields (a checkpoint named in the policy config is not read: init= fine-tunes); seed overrides policy.seed
    flow_cfg = dataclasses.replace(FlowConfig.of(policy_cfg), seed=int(cfg.seed))
    rule = BCRule.from_config(cfg)
    init = None
    if cfg.init:
        init_path = Path(cfg.init).expanduser()
        if not init_path.is_file():
            raise FileNotFoundError(f"no flow checkpoint to fine-tune at {init_path} (init=)")
        init = FlowChunkPolicy.load(init_path)
    ds = open_datasets(cfg.dataset)
    outcomes = EpisodeOutcomes.of(ds.decisions())
    split = split_table(training_rows(ds, str(cfg.rows)), by="episode", val_fraction=float(cfg.val_fraction), seed=int(cfg.seed))
    (train, w_train), (val, w_val) = select_rows(split.train, outcomes, rule), select_rows(split.val, outcomes, rule)
    if train.shape[0] == 0:
        raise ValueError(
            f"bc.filter={rule.filter} keeps no training episode of {cfg.dataset} "
            f"({int(outcomes.success.sum())} of {len(outcomes.episodes)} episodes succeeded)"
        )
    out = run_dir(cfg)
    collected = ds.manifest.get("task_config") or {}  # the task's frame as collected, where it names one
    frame = {k: collected[k] for k in ("chunk_frame", "object_block") if collected.get(k)} or None
    policy, metrics = train_flow(
        flow_cfg,
        train,
        val,
        progress=bool(cfg.progress),
        task=ds.task,
        task_frame=frame,
        init=init,
        weights=w_train,
        val_weights=w_val if val.shape[0] else None,
    )
    path = policy.save(out / "policy.pt")
    kept = outcomes.selected(rule)
    metrics.update(
        dataset=ds.manifest.get("sources", str(ds.root)),
        dataset_hash=ds.hash,
        command_config=plain(cfg),
        init=None if init is None else str(Path(cfg.init).expanduser().resolve()),
        bc={
            "filter": rule.filter,
            "top_fraction": rule.top_fraction,
            "weighting": rule.weighting,
            "beta": rule.beta,
            "episodes": len(outcomes.episodes),
            "episodes_kept": len(kept),
            "successes": int(outcomes.success.sum()),
            "rows_kept": int(train.shape[0] + val.shape[0]),
            "train_episodes": sorted(torch.unique(train.get(keys.EPISODE)).tolist()),
        },
    )
    write_json(out / "metrics.json", metrics)
    print(f"flow policy: final val loss {metrics['val_loss'][-1] if metrics.get('val_loss') else float('nan'):.4f}")
    print(f"checkpoint: {path}")
    return path, metrics


def _check_flow(name: Any) -> None:
    if name is not None and name != "flow":
        raise ValueError(f"rerank-train-policy trains policy=flow; got policy={name!r}")
