"""Collection: record rewarded episodes of a base policy into an episode dataset (``rerank-collect``).

Workers are processes (:mod:`rl.data.collect_worker`), each stepping ``envs_per_worker``
simulations together; each commits whole episodes as shards (see :mod:`rl.data.store`). Our own
pool rather than torchrl's multi-process collectors: those yield fixed-size frame batches, our
commit unit is an episode.
Episode ``e`` always gets the same variant and seed (derived from ``seed`` and ``e``), so a
resumed collection runs exactly the missing episodes.

Ctrl-C or SIGTERM (:mod:`rl.interrupts`): every worker commits the episodes it finished that are
in no shard yet as one last, shorter shard, and the command prints one line (what was kept,
``rerun the same command to resume``) and exits with status 130, no traceback. The rerun collects
exactly the other episodes and the dataset is the uninterrupted one (episodes are read in id
order, whatever shards they landed in).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import shutil
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rl import __version__ as package_version
from rl import interrupts
from rl.config import plain, typed
from rl.data import store
from rl.data.collect_worker import collect_worker, shard_name
from rl.data.config import CollectConfig
from rl.data.pool import run_workers
from rl.data.ray_pool import backend_runtime, check_backend, check_ray_config, run_ray_workers
from rl.envs.config import task_key
from rl.envs.gym_task import prepare_config
from rl.envs.registry import task_class, task_from_config
from rl.interrupts import Interrupted
from rl.policies.config import policy_config
from rl.policies.loading import build_policy
from rl.threads import config_threads

# manifest fields that must agree for a resume to continue an existing dataset
IDENTITY_FIELDS = ("task", "variant_set", "policy", "gamma", "replan_every", "seed", "chunk_len")


def worker_start_method(cfg: CollectConfig) -> str:
    """How the collector starts its extra workers: ``worker_start`` of the config, where ``auto``
    forks on Linux (the parent has run no torch yet and workers use one torch thread, see
    :mod:`rl.data.pool`) and spawns elsewhere or when workers use several torch threads."""
    import multiprocessing as mp
    import sys

    choice = str(cfg.worker_start)
    if choice != "auto":
        return choice
    forkable = sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods()
    one_thread = config_threads(cfg, processes=max(1, int(cfg.workers))).threads == 1
    return "fork" if forkable and one_thread else "spawn"


@dataclass
class Totals:
    """Running sums over committed shards' metadata, so that the manifest written after every
    shard costs O(1), not O(shards) (a million-episode collection commits ~31k shards)."""

    episodes: int = 0
    successes: int = 0
    env_steps: int = 0

    def add(self, meta: dict) -> "Totals":
        self.episodes += len(meta["episodes"])
        self.successes += sum(meta["success"])
        self.env_steps += int(meta["steps"])
        return self

    @classmethod
    def of(cls, metas: Iterable[dict]) -> "Totals":
        totals = cls()
        for m in metas:
            totals.add(m)
        return totals


def task_has_success(task_cfg: Any) -> bool:
    """Whether the task reports success (a gym env without ``is_success`` does not)."""
    return bool(getattr(task_from_config(task_cfg), "has_success", True))


def progress_postfix(has_success: bool, successes: int, finished: int, steps: int, seconds: float) -> dict[str, str]:
    """The collection bar's figures: the success rate only where the task has a success signal
    (a rate of 0.00 would read as a policy that always fails), and env steps per second."""
    postfix = {"success": f"{successes / max(finished, 1):.2f}"} if has_success else {}
    return {**postfix, "steps_s": f"{steps / max(seconds, 1e-9):.0f}"}


def _manifest(cfg: CollectConfig, out: Path, chunk_len: int, totals: Totals | None = None) -> dict:
    """The manifest of ``out``; ``chunk_len``: the built policy's (:func:`collect` reads it off the
    policy); ``totals``: the committed shards' sums when the caller keeps them (the collector
    does), else read from every shard's ``meta.json``."""
    if totals is None:
        totals = Totals.of(store.read_meta(s) for s in store.committed_shards(out))
    n = totals.episodes
    key = task_key(cfg.task)
    variant_set = str(cfg.variant_set)
    has_success = task_has_success(cfg.task)
    return {
        "schema_version": store.SCHEMA_VERSION,
        "package_version": package_version,
        "task": key,  # gym tasks: "gym:<id>"
        "task_config": plain(cfg.task),
        "variant_set": variant_set,
        "variant_ids": [v.id for v in task_class(key).variants(variant_set)],
        "state_layout": [list(x) for x in task_class(key).state_layout],
        "policy": plain(cfg.policy),
        "gamma": float(cfg.gamma),
        "chunk_len": int(chunk_len),
        "replan_every": int(cfg.replan_every),
        "seed": int(cfg.seed),
        "episodes_requested": int(cfg.episodes),
        "episodes": n,
        # null for a task without a success signal (a gym env that reports no is_success)
        "success_rate": (totals.successes / n) if n and has_success else None,
        "env_steps": totals.env_steps,
        "updated": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def collect(cfg: CollectConfig | Mapping[str, Any]) -> Path:
    """Run (or resume) the collection ``cfg`` describes (a :class:`~rl.data.config.CollectConfig`,
    or a mapping of its fields over the schema's defaults: an unknown key is refused); returns the
    dataset path."""
    cfg = typed(CollectConfig, cfg)
    out = Path(cfg.out).expanduser().resolve()
    cfg = prepare_config(cfg)  # gym tasks: an SB3 base replans every step
    task_class(task_key(cfg.task))  # unknown task (or gym id): clear error before any process starts
    # the chunk length is the built policy's, never guessed from its config (a bad policy config fails here too)
    chunk_len = int(build_policy(cfg.policy, seed=int(cfg.seed)).chunk_len)
    if cfg.variant_set not in ("seen", "unseen"):
        raise ValueError(f"variant_set must be 'seen' or 'unseen', got {cfg.variant_set!r}")
    check_backend(cfg)
    config_threads(cfg)  # a bad torch_threads fails before the dataset folder is touched
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / store.MANIFEST
    if manifest_path.exists():
        fresh = _manifest(cfg, out, chunk_len, Totals())  # identity fields only: the shards are read once, below
        old = json.loads(manifest_path.read_text())
        diff = [f for f in IDENTITY_FIELDS if _recorded(old, f) != fresh.get(f)]
        if diff and not cfg.overwrite:
            raise ValueError(
                f"{out} holds a dataset collected with a different config ({', '.join(f'{f}: {old.get(f)!r} -> {fresh.get(f)!r}' for f in diff)}); "
                "choose another out=, or pass overwrite=true to delete it"
            )
        if diff:
            shutil.rmtree(out / store.SHARDS, ignore_errors=True)
    store.clean_partial_shards(out)
    metas = [store.read_meta(s) for s in store.committed_shards(out)]
    done = {e for m in metas for e in m["episodes"]}
    todo = [e for e in range(int(cfg.episodes)) if e not in done]
    totals = Totals.of(metas)
    store.write_json_atomic(manifest_path, _manifest(cfg, out, chunk_len, totals))
    if not todo:
        print(f"{out}: all {cfg.episodes} episodes already collected")
        return out
    t0 = time.time()
    with interrupts.handled():  # SIGINT, SIGTERM: the finished episodes committed, one line, status 130 (rl.interrupts)
        try:
            _gather(cfg, out, chunk_len, todo, done, totals)
        except Interrupted:
            interrupts.exit_interrupted(_keep_interrupted(cfg, out, chunk_len))
    store.clean_partial_shards(out)  # every writer has finished: what a killed one left half-written goes
    manifest = _manifest(cfg, out, chunk_len)  # from disk: exactly what was committed
    manifest["collect_seconds"] = time.time() - t0
    store.write_json_atomic(manifest_path, manifest)
    rate = manifest["success_rate"]
    outcome = f"success rate {rate:.3f}" if rate is not None else "no success signal"
    print(f"dataset {out}: {manifest['episodes']} episodes, {outcome}, {manifest['env_steps']} env steps")
    return out


def _recorded(manifest: dict, name: str) -> Any:
    """Identity field ``name`` of a recorded manifest as a fresh one writes it: a policy config
    recorded from a mapping that left out some of its schema's fields (an older collection called
    with a partial dict) gets the schema's defaults for them, so that resuming it compares equal."""
    value = manifest.get(name)
    if name == "policy" and isinstance(value, Mapping):
        try:
            return plain(policy_config(value))
        except ValueError:  # not a config this version types (a removed key, an unresolvable default): compared as recorded
            return value
    return value


def _gather(cfg: CollectConfig, out: Path, chunk_len: int, todo: list[int], done: set[int], totals: Totals) -> None:
    """Collect the episodes ``todo`` into ``out`` (``done``: those committed, ``totals``: their
    sums; both kept up to date), on the config's backend, with the progress bar."""
    manifest_path = out / store.MANIFEST
    workers = max(1, min(int(cfg.workers), len(todo)))
    parts = [todo[w::workers] for w in range(workers)]
    threads = config_threads(cfg, processes=workers)  # chosen once here (not set: workers may yet fork from this process)
    print(threads.describe())
    cfg = dataclasses.replace(cfg, torch_threads=threads.threads)
    backend = str(cfg.backend)
    has_success = task_has_success(cfg.task)
    reported: set[int] = set()  # Ray: episodes the bar counted (a re-run task reports its episodes again)
    # Ray starts before the bar, so that its start-up lines print above it, not into it
    with backend_runtime(cfg), _progress_bar(cfg, len(done)) as bar:
        t0, steps, successes, finished = time.time(), 0, 0, 0

        def progress(n: int, n_steps: int, n_success: int) -> None:
            nonlocal steps, successes, finished
            steps += n_steps
            successes += n_success
            finished += n
            if bar is not None:
                bar.update(n)
                bar.set_postfix(progress_postfix(has_success, successes, finished, steps, time.time() - t0))

        def committed(meta: dict) -> None:
            totals.add(meta)  # the shard's meta.json, as committed
            done.update(meta["episodes"])
            store.write_json_atomic(manifest_path, _manifest(cfg, out, chunk_len, totals))

        def handle(kind: str, payload) -> None:
            if kind == "episode":
                progress(1, payload["steps"], int(payload["success"]))
            elif kind == "episodes":  # Ray: a worker's report of its finished episodes
                new = [i for i, e in enumerate(payload["episodes"]) if e not in reported]
                reported.update(payload["episodes"][i] for i in new)
                if new:
                    progress(len(new), sum(payload["steps"][i] for i in new), sum(bool(payload["success"][i]) for i in new))
            elif kind == "shard":
                committed(payload)
            elif kind in ("shard_data", "shard_staged"):  # the Ray backend: the driver commits (or publishes) every shard
                meta = payload[-1]
                seen = done.intersection(meta["episodes"])
                if seen:  # a re-run task's replay of a shard already committed: each episode once
                    if seen != set(meta["episodes"]):
                        raise RuntimeError(
                            f"a shard repeats episodes {sorted(seen)} already committed but not all of its "
                            f"{len(meta['episodes'])}; the dataset at {out} is unchanged, rerun to resume"
                        )
                    if kind == "shard_staged":
                        shutil.rmtree(payload[0], ignore_errors=True)
                    return
                name = shard_name(int(meta["worker"]), meta["episodes"][0])
                if kind == "shard_staged":
                    store.publish_shard(out, Path(payload[0]), name)
                else:
                    store.commit_shard(out, name, payload[0], payload[1], meta)
                committed(meta)

        if backend == "ray":
            ray_cfg = check_ray_config(cfg.ray)
            commit = "shared" if ray_cfg.shared_filesystem else "driver"
            every = float(ray_cfg.progress_every_s) if bar is not None else None
            run_ray_workers(
                collect_worker,
                [(cfg, w, parts[w], str(out), commit, every) for w in range(workers)],
                handle,
                "collection",
                ray_cfg,
            )
        else:
            run_workers(
                collect_worker,
                [(cfg, w, parts[w], str(out)) for w in range(workers)],
                handle,
                "collection",
                start_method=worker_start_method(cfg),
            )


def _progress_bar(cfg: CollectConfig, initial: int):
    """The collection's bar (a context: closed however the block ends), or ``None`` without ``progress``."""
    if not cfg.progress:
        return contextlib.nullcontext(None)
    from tqdm import tqdm

    return tqdm(total=int(cfg.episodes), initial=initial, desc=f"collect {cfg.task.name}", unit="ep")


def _keep_interrupted(cfg: CollectConfig, out: Path, chunk_len: int) -> str:
    """After an interrupt, once every worker has committed what it finished: the manifest from the
    shards on disk, and the line that says what was kept."""
    store.clean_partial_shards(out)
    metas = [store.read_meta(s) for s in store.committed_shards(out)]
    totals = Totals.of(metas)
    store.write_json_atomic(out / store.MANIFEST, _manifest(cfg, out, chunk_len, totals))
    return (
        f"rerank-collect: interrupted: {totals.episodes} of {cfg.episodes} episodes kept in {out} "
        f"({len(metas)} shard{'' if len(metas) == 1 else 's'}); rerun the same command to resume"
    )
