"""How the costs of a dataset grow with its size (issue #16); prints one JSON object, progress on stderr.

For each size (``--sizes``, default 1,000 / 10,000 / 50,000 lift_cube episodes):

- collection time: the smallest size is really collected by ``rl.data.collection.collect``
  (lift_cube, scripted policy, the settings of ``configs/collect.yaml``, ``--workers`` 2) and timed
  wall-clock; the larger sizes are *projected* from its measured episodes/s (``collect_s`` with
  ``collect_measured: false``): they are built synthetically, each a whole number of copies of the
  collected shards written with ``rl.data.store.commit_shard``, episode ids offset per copy (all
  distinct), decision observations and chunks perturbed by N(0, 1e-3) noise so that copies differ.
- disk: bytes of the dataset folder's files (manifest and shards, the training cache excluded)
  and, after training, of the consolidated training table (``rl.data.table``).
- critic training, each in a fresh subprocess (so that its peak RSS is its own; read with
  ``os.wait4``'s ``ru_maxrss``, which Linux reports in KiB) running ``rerank-train-critic``'s code
  (``train_critic_from_config``) with the default config (``configs/train_critic.yaml``, MC
  critic) but ``epochs = 1``: ``epoch_s`` is one whole training epoch's optimiser time
  (``metrics.train_time_s``, evaluation excluded; measured, not extrapolated), ``wall_s`` the
  subprocess's whole run (import, table build or open, statistics, the epoch, validation,
  checkpoint). The streaming path builds the training table on its first run (``table_build_s``).
- ``old_in_memory``: the same training through the in-memory path (``ds.split`` of
  ``ds.decisions()``, then ``train_critic``), for sizes up to ``--old-max-episodes``: what
  streaming saves.

``growth_vs_smallest`` divides each size's figures by the smallest's; ``rss_sublinear`` is true when
the largest size's peak-RSS ratio is below the square root of its episode ratio (50x the episodes:
below 7.1x the memory); ``rss_bytes_per_extra_episode`` is the slope between the smallest and the
largest size (for the in-memory path too, over the sizes it ran).
The machine is shared (2 cores), so times are noisy; peak RSS is not.

    python benchmarks/cost_growth.py [--sizes 1000 10000 50000] [--workdir DIR] [--keep]
                                     [--old-max-episodes 10000] [--workers 2]

``--old-max-episodes 50000`` runs the in-memory path at every default size (it peaks at ~6 GB at
50k episodes); the whole run takes ~4 minutes and ~6 GB of disk at its largest.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see critic_train_throughput.py: a shared 2-core machine

import torch  # noqa: E402

from rl import keys  # noqa: E402
from rl.data import store  # noqa: E402

PERTURB = 1e-3
PERTURBED = (keys.STATE, keys.POSE, keys.JOINTS, keys.CHUNK)


def log(msg: str) -> None:
    print(f"[cost_growth {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def folder_bytes(path: Path, skip: tuple[str, ...] = ()) -> int:
    """Bytes of the regular files under ``path``, top-level entries named in ``skip`` left out."""
    total = 0
    for top in path.iterdir():
        if top.name in skip:
            continue
        files = [top] if top.is_file() else [p for p in top.rglob("*") if p.is_file()]
        total += sum(p.stat().st_size for p in files)
    return total


def collection_config(episodes: int, workers: int, out: Path) -> Any:
    """``rerank-collect task=lift_cube policy=scripted`` as composed from configs/collect.yaml (a
    :class:`~rl.data.config.CollectConfig`)."""
    from rl.cli import compose

    return compose(
        "collect",
        ["task=lift_cube", "policy=scripted", f"episodes={episodes}", f"workers={workers}", f"out={out}", "progress=false"],
    )


def collect_real(episodes: int, workers: int, out: Path) -> float:
    from rl.data.collection import collect

    start = time.perf_counter()
    with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON
        collect(collection_config(episodes, workers, out))
    return time.perf_counter() - start


def synthesize(base: Path, episodes: int, out: Path, seed: int = 0) -> int:
    """A dataset of about ``episodes`` episodes made of whole copies of ``base``'s shards; returns
    its episode count. Copy ``r`` offsets episode ids by ``r * stride`` (``stride`` above every
    base id) and perturbs the decisions' observations and chunks."""
    shards = store.committed_shards(base)
    metas = [store.read_meta(s) for s in shards]
    stride = max(e for m in metas for e in m["episodes"]) + 1
    base_eps = sum(len(m["episodes"]) for m in metas)
    copies = -(-episodes // base_eps)
    g = torch.Generator().manual_seed(seed)
    out.mkdir(parents=True, exist_ok=True)
    n = 0
    for r in range(copies):
        for shard, meta in zip(shards, metas):
            steps = store.load_table(shard, "steps").to_tensordict()
            dec = store.load_table(shard, "decisions").to_tensordict()
            off = r * stride
            steps.set(keys.EPISODE, steps.get(keys.EPISODE) + off)
            dec.set(keys.EPISODE, dec.get(keys.EPISODE) + off)
            if r:
                for k in PERTURBED:
                    if k in dec.keys(include_nested=True):
                        x = dec.get(k)
                        dec.set(k, x + PERTURB * torch.randn(x.shape, generator=g))
            new_meta = {**meta, "episodes": [e + off for e in meta["episodes"]]}
            store.commit_shard(out, f"c{r:04d}-{shard.name}", steps, dec, new_meta)
            n += len(meta["episodes"])
        log(f"  synthetic {out.name}: copy {r + 1}/{copies}")
    manifest = json.loads((base / store.MANIFEST).read_text())
    all_metas = [store.read_meta(s) for s in store.committed_shards(out)]
    manifest.update(
        episodes=n,
        episodes_requested=n,
        env_steps=sum(m["steps"] for m in all_metas),
        success_rate=sum(sum(m["success"]) for m in all_metas) / n,
        synthetic_copies_of=str(base),
    )
    store.write_json_atomic(out / store.MANIFEST, manifest)
    return n


# ------------------------------------------------------------------------------ the training child
def train_child(dataset: str, mode: str, out: str) -> None:
    """One training run (this process is the measured subprocess); prints its figures as JSON."""

    from rl.cli import compose
    from rl.critics.fit import choose_split, train_critic_from_config
    from rl.critics.train import train_critic
    from rl.data.dataset import EpisodeDataset
    from rl.data.table import decision_table

    cfg = compose(
        "train_critic",
        [f"dataset={dataset}", "critic=mc", "critic.epochs=1", "logger=none", "progress=false", "torch_threads=2", f"out={out}"],
    )  # rerank-train-critic's default config, one epoch
    start = time.perf_counter()
    build_s = None
    if mode == "stream":
        t = time.perf_counter()
        decision_table(EpisodeDataset.open(dataset))  # built here on the first run, opened by the training
        build_s = time.perf_counter() - t
        with contextlib.redirect_stdout(sys.stderr):
            _, metrics = train_critic_from_config(cfg)
    else:  # the in-memory path: the whole decision table, split, features, all in memory
        torch.set_num_threads(int(cfg.torch_threads))
        ds = EpisodeDataset.open(dataset)
        _, split = choose_split(ds, str(cfg.split_by), cfg.val_fraction, cfg.split_seed)
        critic_cfg = dataclasses.replace(cfg.critic, seed=cfg.seed, gamma=float(ds.manifest["gamma"]))
        collected = ds.manifest.get("task_config") or {}
        frame = {k: collected[k] for k in ("chunk_frame", "object_block") if collected.get(k)} or None
        _, metrics = train_critic(critic_cfg, split.train, split.val, progress=False, task=ds.task, task_frame=frame)
    status = Path("/proc/self/status")
    hwm = (
        next((int(line.split()[1]) for line in status.read_text().splitlines() if line.startswith("VmHWM")), None)
        if status.exists()
        else None
    )
    print(
        json.dumps(
            {
                "epoch_s": metrics["train_time_s"],
                "train_rows": metrics["train_rows"],
                "val_rows": metrics["val_rows"],
                "table_build_s": build_s,
                "val_spearman": metrics["val_spearman"],
                "vm_hwm_kib": hwm,
                "child_s": time.perf_counter() - start,
            }
        )
    )


def run_child(dataset: Path, mode: str, out: Path) -> dict:
    """The training child in a fresh process: its figures plus its own peak RSS (``wait4``)."""
    start = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, __file__, "--train-child", str(dataset), "--mode", mode, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    stdout = proc.stdout.read() if proc.stdout else ""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"training child ({mode}, {dataset}) failed with exit code {proc.returncode}")
    result = json.loads(stdout.strip().splitlines()[-1])
    result.update(wall_s=time.perf_counter() - start, peak_rss_bytes=int(usage.ru_maxrss) * 1024)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 50_000], help="episodes per dataset")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--old-max-episodes", type=int, default=10_000, help="largest size also trained in memory (0: none)")
    ap.add_argument("--workdir", type=Path, default=None, help="where the datasets go (default: a temp folder)")
    ap.add_argument("--keep", action="store_true", help="keep the datasets afterwards")
    ap.add_argument("--train-child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--mode", default="stream", choices=["stream", "memory"], help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.train_child:
        train_child(args.train_child, args.mode, args.out)
        return
    sizes = sorted(set(args.sizes))
    if sizes[0] < 1:
        raise SystemExit(f"--sizes must be positive episode counts, got {args.sizes}")
    created = args.workdir is None or not args.workdir.exists()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="cost_growth-"))
    ours = [work / f"lift_{n}" for n in sizes] + [work / f"run_{m}_{n}" for m in ("stream", "memory") for n in sizes]
    clash = [str(p) for p in ours if p.exists()]
    if clash:
        raise SystemExit(f"--workdir {work} already holds {clash}: give an empty or new folder (nothing is overwritten)")
    work.mkdir(parents=True, exist_ok=True)
    try:
        results = measure(sizes, args.workers, args.old_max_episodes, work)
    finally:
        if not args.keep:  # only what this run wrote
            for p in [work] if created else ours:
                shutil.rmtree(p, ignore_errors=True)
    print(json.dumps(results, indent=2))


def measure(sizes: list[int], workers: int, old_max: int, work: Path) -> dict:
    base = work / f"lift_{sizes[0]}"
    log(f"collecting {sizes[0]} lift_cube episodes ({workers} workers)")
    collect_s = collect_real(sizes[0], workers, base)
    eps_per_s = sizes[0] / collect_s
    rows = []
    for size in sizes:
        path = base
        if size != sizes[0]:
            path = work / f"lift_{size}"
            log(f"building a synthetic {size}-episode dataset")
            synthesize(base, size, path)
        episodes = json.loads((path / store.MANIFEST).read_text())["episodes"]
        row = {
            "episodes": episodes,
            "collect_s": collect_s if size == sizes[0] else episodes / eps_per_s,
            "collect_measured": size == sizes[0],
            "disk_bytes": folder_bytes(path, skip=("cache",)),
        }
        log(f"training (streaming) on {episodes} episodes")
        row["stream"] = run_child(path, "stream", work / f"run_stream_{size}")
        row["table_bytes"] = folder_bytes(path / "cache")
        if old_max and size <= old_max:
            log(f"training (in memory) on {episodes} episodes")
            row["old_in_memory"] = run_child(path, "memory", work / f"run_memory_{size}")
        rows.append(row)
        log(f"  {json.dumps(row)}")
        if path != base:
            shutil.rmtree(path, ignore_errors=True)  # the disk is shared: one large dataset at a time
    first = rows[0]
    growth = {
        str(r["episodes"]): {
            "episodes": r["episodes"] / first["episodes"],
            "peak_rss": r["stream"]["peak_rss_bytes"] / first["stream"]["peak_rss_bytes"],
            "peak_rss_old_in_memory": (
                r["old_in_memory"]["peak_rss_bytes"] / first["old_in_memory"]["peak_rss_bytes"]
                if "old_in_memory" in r and "old_in_memory" in first
                else None
            ),
            "disk": r["disk_bytes"] / first["disk_bytes"],
            "epoch_s": r["stream"]["epoch_s"] / first["stream"]["epoch_s"],
        }
        for r in rows
    }
    last = growth[str(rows[-1]["episodes"])]
    old = [r for r in rows if "old_in_memory" in r]

    def slope(a: dict, b: dict, mode: str) -> float | None:
        return None if b is a else (b[mode]["peak_rss_bytes"] - a[mode]["peak_rss_bytes"]) / (b["episodes"] - a["episodes"])

    return {
        "command": " ".join(["python", "benchmarks/cost_growth.py", *sys.argv[1:]]),
        "task": "lift_cube",
        "policy": "scripted",
        "workers": workers,
        "critic": "mc (configs/train_critic.yaml defaults, epochs=1)",
        "collect_episodes_per_s": eps_per_s,
        "collect_s_larger_sizes": "projected from collect_episodes_per_s",
        "epoch_s": "one whole epoch's optimiser time, measured",
        "torch_threads": 2,
        "sizes": rows,
        "growth_vs_smallest": growth,
        "rss_sublinear": bool(len(rows) > 1 and last["peak_rss"] < last["episodes"] ** 0.5),
        "rss_sublinear_rule": "peak RSS ratio of the largest to the smallest size < sqrt(their episode ratio)",
        "rss_bytes_per_extra_episode": {
            "stream": slope(rows[0], rows[-1], "stream"),
            "old_in_memory": slope(old[0], old[-1], "old_in_memory") if old else None,
        },
    }


if __name__ == "__main__":
    main()
