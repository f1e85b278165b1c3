"""A collection worker: the generator each worker process (or Ray task) of :func:`rl.data.collection.collect`
runs, stepping ``envs_per_worker`` simulations together and committing whole episodes as shards
(:mod:`rl.data.store`), or handing them to the driver that commits them (Ray).

Episode ``e`` records the same whichever worker, batch, backend or resumed run it lands in: its
spec (:func:`rl.data.rollout.episode_spec`) and its policy noise (:mod:`rl.policies.noise`) come
from ``seed`` and ``e`` alone.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import torch

from rl import interrupts
from rl.data import store
from rl.data.config import CollectConfig
from rl.data.pool import Message
from rl.data.ray_pool import current_node
from rl.data.rollout import EpisodeRecord, RolloutRunner, episode_spec
from rl.envs.config import env_options, task_key
from rl.envs.env import make_env
from rl.interrupts import Interrupted
from rl.policies.loading import build_policy
from rl.seeding import digest, mix
from rl.threads import config_threads, set_torch_threads


def collect_worker(
    cfg: CollectConfig, worker: int, episodes: list[int], out: str, commit: str = "here", report_every: float | None = None
) -> Iterator[Message]:
    """Collect ``episodes``, yielding progress and one message per shard of ``shard_episodes``
    whole episodes. ``commit``: who writes the shards.

    - ``here`` (the local backend): committed to ``out`` here, then ``("shard", meta)``; and
      ``("episode", summary)`` per finished episode, for the progress bar.
    - ``driver`` (Ray, default): ``("shard_data", (steps, decisions, meta))`` for the driver to
      commit, since the worker's machine may not see ``out``.
    - ``shared`` (Ray, ``ray.shared_filesystem``: ``out`` is the same folder on every node):
      written here under a temporary name, ``("shard_staged", (path, meta))``, and published by
      the driver with a rename, so shard data never passes through the driver and a worker whose
      driver died (or a re-run's duplicate) publishes nothing.

    On Ray, ``report_every`` (seconds; ``None``: no bar to feed) batches the bar's
    ``("episodes", report)`` messages (:class:`EpisodeReports`). Interrupted (:mod:`rl.interrupts`)
    while committing ``here``, the finished episodes not yet in a shard are committed as a last,
    shorter shard: a resumed run collects exactly the others, and episode ``e`` records the same
    in any shard, so the dataset is the uninterrupted one.
    """
    # collect() resolved torch_threads for every worker (rl.threads); a direct call may still say auto
    set_torch_threads(config_threads(cfg, processes=max(1, int(cfg.workers))), log=False)
    runner = _runner(cfg, worker, episodes)
    buffer: list[EpisodeRecord] = []
    reports = EpisodeReports(report_every) if commit != "here" and report_every is not None else None
    specs = [episode_spec(task_key(cfg.task), str(cfg.variant_set), int(cfg.seed), e) for e in episodes]
    try:
        for rec in runner.episodes(specs):
            buffer.append(rec)
            if commit == "here":
                yield "episode", {"success": rec.success, "steps": int(rec.steps.shape[0])}
            elif reports is not None:
                reports.add(rec)
                if reports.due():
                    yield reports.take()
            if len(buffer) >= int(cfg.shard_episodes):
                if reports is not None and reports.episodes:  # the bar before the shard, whatever the interval
                    yield reports.take()
                yield _shard(buffer, worker, out, commit)
        if reports is not None and reports.episodes:
            yield reports.take()
        if buffer:
            yield _shard(buffer, worker, out, commit)
    except Interrupted:
        if commit == "here" and buffer:  # (a Ray worker is not interrupted: the driver cancels it)
            _shard(buffer, worker, out, commit)
        raise


def _runner(cfg: CollectConfig, worker: int, episodes: list[int]) -> RolloutRunner:
    """The worker's batched env, its policy and the rollout runner over them (at most one slot per episode)."""
    task = cfg.task
    env = make_env(
        task_key(task),
        num_envs=min(int(cfg.envs_per_worker), max(1, len(episodes))),
        variant_set=str(cfg.variant_set),
        shaped_reward=bool(task.shaped_reward),
        seed=int(cfg.seed) * 1000 + worker,
        **env_options(task),
    )
    policy = build_policy(cfg.policy, seed=int(cfg.seed) * 1000 + worker)
    # per-episode noise (rl.policies.noise): an episode records the same whichever worker, batch,
    # backend or resumed run it lands in
    return RolloutRunner(
        env,
        policy,
        replan_every=int(cfg.replan_every),
        gamma=float(cfg.gamma),
        align_decisions=bool(cfg.align_decisions),
        noise_seed=mix(int(cfg.seed), digest("collect")),
    )


def _shard(buffer: list[EpisodeRecord], worker: int, out: str, commit: str) -> Message:
    """The buffered episodes as one shard, committed (or staged, or handed over) as ``commit`` says; empties ``buffer``."""
    steps = torch.cat([r.steps for r in buffer])
    decisions = torch.cat([r.decisions for r in buffer])
    meta = {
        "episodes": [r.episode for r in buffer],
        "success": [bool(r.success) for r in buffer],
        "start_digests": [r.start_digest for r in buffer],
        "steps": int(steps.shape[0]),
        "worker": worker,
    }
    if commit != "here":
        meta["node"] = current_node()
    # the commit and the buffer's clearing as one: an interrupt finds each episode either
    # committed or still in the buffer, never both
    with interrupts.deferred():
        if commit == "driver":
            msg: Message = ("shard_data", (steps, decisions, meta))
        elif commit == "shared":
            msg = ("shard_staged", (str(store.stage_shard(Path(out), "staged", steps, decisions, meta)), meta))
        else:
            store.commit_shard(Path(out), shard_name(worker, meta["episodes"][0]), steps, decisions, meta)
            msg = ("shard", meta)
        buffer.clear()
    return msg


@dataclass
class EpisodeReports:
    """A Ray worker's finished episodes not yet reported to the driver's progress bar, sent as one
    ``("episodes", {"episodes", "steps", "success"})`` message at most every ``every`` seconds
    (and before each shard): one message per episode would add a Ray message per episode to the
    driver, whose CPU time per episode is what bounds a large collection (docs/scaling.md), and the
    shard messages alone move the bar only per shard. The episode ids let the driver count a
    re-run task's replays once."""

    every: float
    episodes: list[int] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    last: float = field(default_factory=time.monotonic)

    def add(self, rec: EpisodeRecord) -> None:
        self.episodes.append(int(rec.episode))
        self.steps.append(int(rec.steps.shape[0]))
        self.success.append(bool(rec.success))

    def due(self) -> bool:
        return bool(self.episodes) and time.monotonic() - self.last >= self.every

    def take(self) -> Message:
        report = {"episodes": self.episodes, "steps": self.steps, "success": self.success}
        self.episodes, self.steps, self.success, self.last = [], [], [], time.monotonic()
        return "episodes", report


def shard_name(worker: int, first_episode: int) -> str:
    """A shard's folder name: its writer, first episode and a nonce (a resumed or retried run
    never reuses a name)."""
    return f"w{worker:02d}-e{first_episode:07d}-{uuid.uuid4().hex[:8]}"
