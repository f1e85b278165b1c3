"""``rerank-collect backend=ray`` on a real two-node Ray cluster on loopback (``ray start --head``
plus a second ``ray start --address=127.0.0.1:PORT`` node, started and stopped here): the driver
SIGKILLed mid-collection and started again resumes into the uninterrupted local dataset, with
tasks on both nodes."""

import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import torch

from rl.data.dataset import EpisodeDataset
from rl.data.store import committed_shards, read_meta

#: one xdist worker runs every Ray test in turn: two Ray runtimes at once would share the machine's ports and CPUs
pytestmark = [pytest.mark.xdist_group("ray"), pytest.mark.slow]  # slow: a two-node cluster, minutes; .ci/run runs it (-m slow)

EPISODES = 24
BIN = Path(sys.executable).parent
HANG_GUARD_S = 900  # the longest a step here may take: far above a loaded machine's minutes, a hang guard only


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes_of(marker: str) -> list[int]:
    """The processes whose command line holds ``marker``, and all their descendants."""
    parent, cmd = {}, {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                cmd[int(entry)] = Path(f"/proc/{entry}/cmdline").read_bytes().decode(errors="replace")
                parent[int(entry)] = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    found = {p for p, c in cmd.items() if marker in c}
    while True:
        more = {p for p, pp in parent.items() if pp in found} - found
        if not more:
            return sorted(found)
        found |= more


@pytest.fixture(scope="module")
def cluster():
    """Two Ray nodes of one CPU each on 127.0.0.1, sharing a fresh token; yields (address, env)."""
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths live under it
    port = _free_port()
    env = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(16)}
    common = ["--num-cpus=1", "--node-ip-address=127.0.0.1", "--disable-usage-stats"]
    try:
        for args in (
            ["--head", f"--port={port}", "--include-dashboard=false", f"--temp-dir={temp}"],
            [f"--address=127.0.0.1:{port}"],
        ):
            r = subprocess.run(
                [str(BIN / "ray"), "start", *args, *common], env=env, capture_output=True, text=True, timeout=HANG_GUARD_S
            )
            assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        yield f"127.0.0.1:{port}", env
    finally:  # this cluster's processes only (not `ray stop`, which stops every Ray on the machine)
        pids = _processes_of(temp)
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for pid in pids:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            time.sleep(1.0)


def _collect_cmd(out: Path, address: str) -> list[str]:
    return [
        str(BIN / "rerank-collect"),
        "task=lift_cube",
        f"episodes={EPISODES}",
        "workers=2",
        "envs_per_worker=2",
        "shard_episodes=2",
        "seed=3",
        f"out={out}",
        "progress=false",
        "backend=ray",
        f"ray.address={address}",
        f"hydra.run.dir={out}_hydra",
    ]


def test_a_driver_killed_on_a_two_node_cluster_resumes_into_the_local_dataset(cluster, tmp_path):
    from rl.data.collection import collect

    address, env = cluster
    reference = EpisodeDataset.open(
        collect(
            {
                "task": {"name": "lift_cube", "shaped_reward": False},
                "policy": {
                    "name": "scripted",
                    "_target_": "rl.policies.scripted.make_scripted",
                    "task_name": "lift_cube",
                    "noise": 1.0,
                    "chunk_len": 16,
                },
                "episodes": EPISODES,
                "workers": 1,
                "envs_per_worker": 3,
                "variant_set": "seen",
                "out": str(tmp_path / "local"),
                "seed": 3,
                "gamma": 0.99,
                "replan_every": 8,
                "shard_episodes": 5,
                "progress": False,
            }
        )
    )
    out = tmp_path / "cluster"
    log = tmp_path / "driver.log"
    with open(log, "w") as fh:
        proc = subprocess.Popen(_collect_cmd(out, address), env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    # the kill lands on an observed event, the first shard committed on disk, never after a delay
    deadline = time.monotonic() + HANG_GUARD_S
    while not committed_shards(out):
        if proc.poll() is not None or time.monotonic() > deadline:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail(
                f"the driver committed no shard (exit {proc.poll()}, hang guard {HANG_GUARD_S} s): " + log.read_text()[-3000:]
            )
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = EpisodeDataset.open(out)
    assert 0 < partial.num_episodes < EPISODES, f"the kill should land mid-run, {partial.num_episodes} episodes committed"
    done = subprocess.run(_collect_cmd(out, address), env=env, capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    resumed = EpisodeDataset.open(out)
    assert resumed.episode_ids() == list(range(EPISODES)) and resumed.manifest["episodes"] == EPISODES
    for table in ("steps", "decisions"):
        a, b = getattr(resumed, table)(), getattr(reference, table)()
        assert a.shape == b.shape
        for key in b.keys(True, True):
            assert torch.equal(a[key], b[key]), f"{table} {key} differs from the local backend's"
    nodes = {read_meta(s)["node"] for s in committed_shards(out)}
    assert len(nodes) == 2, f"the two workers' tasks should have run on both nodes, got {nodes}"
