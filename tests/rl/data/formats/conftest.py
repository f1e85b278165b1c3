"""Small real datasets for the format tests: collected lift_cube and Pendulum episodes, and a lift
dataset with the columns a reranked collection adds (decision ``info``) plus ones no rebuild can
reproduce, written as a dataset folder the way the collector writes one."""

import json

import pytest
import torch

from rl import keys
from rl.data import store
from rl.data.collection import collect
from rl.data.dataset import EpisodeDataset
from rl.data.formats.columns import leaves, same_leaf


def _cfg(out, task, policy, episodes, **extra):
    return {
        "task": task,
        "policy": policy,
        "episodes": episodes,
        "workers": 1,
        "envs_per_worker": 3,
        "variant_set": "seen",
        "out": str(out),
        "seed": 0,
        "gamma": 0.99,
        "replan_every": 8,
        "shard_episodes": 2,
        "progress": False,
        **extra,
    }


@pytest.fixture(scope="session")
def lift(tmp_path_factory):
    out = tmp_path_factory.mktemp("formats") / "lift"
    policy = {
        "name": "scripted",
        "_target_": "rl.policies.scripted.make_scripted",
        "task_name": "lift_cube",
        "noise": 1.0,
        "chunk_len": 16,
    }
    return EpisodeDataset.open(collect(_cfg(out, {"name": "lift_cube", "shaped_reward": True}, policy, 5)))


@pytest.fixture(scope="session")
def pendulum(tmp_path_factory):
    """A gym task: Box observations, chunk length 1, target == action (an untrained PPO acting)."""
    from stable_baselines3 import PPO

    root = tmp_path_factory.mktemp("formats")
    PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=32, seed=0, device="cpu", policy_kwargs={"net_arch": [8]}).save(
        root / "ppo.zip"
    )
    task = {"name": "gym", "id": "Pendulum-v1", "max_episode_steps": 25}
    return EpisodeDataset.open(collect(_cfg(root / "pendulum", task, {"name": "sb3", "path": str(root / "ppo.zip")}, 3)))


@pytest.fixture(scope="session")
def decorated(lift, tmp_path_factory):
    """``lift`` plus decision ``info`` diagnostics (as a reranked policy records), a float64 step
    column, and ``return_to_go`` and ``step`` values no rebuild reproduces (as if another tool had
    written them)."""
    out = tmp_path_factory.mktemp("formats") / "decorated"
    steps, dec = lift.steps().clone(), lift.decisions().clone()
    nd = dec.shape[0]
    dec.set(("info", "chosen"), torch.arange(nd, dtype=torch.int64) % 4)
    dec.set(("info", "score_mean"), torch.linspace(-1, 1, nd, dtype=torch.float32))
    steps.set("extra_f64", torch.randn(steps.shape[0], 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)))
    ep = steps.get(keys.EPISODE)
    steps.get(keys.STEP)[ep == ep[0]] += 100  # as if its recording had started late: Minari has no step column
    rtg = steps.get(keys.RETURN_TO_GO)
    rtg[3] = -0.0  # bits only: -0.0 is what a rebuild never writes there
    rtg[5] = float("nan")
    ids = sorted(set(ep.tolist()))
    for i in range(0, len(ids), 3):
        group = ids[i : i + 3]
        sm, dm = torch.isin(ep, torch.tensor(group)), torch.isin(dec.get(keys.EPISODE), torch.tensor(group))
        success = [bool(steps.get(keys.SUCCESS_NEXT)[ep == e].any()) for e in group]
        store.commit_shard(
            out, f"d{i:03d}", steps[sm], dec[dm], {"episodes": group, "success": success, "steps": int(sm.sum()), "worker": 0}
        )
    (out / store.MANIFEST).write_text(json.dumps({**lift.manifest, "policy": {"name": "decorated"}}))
    return EpisodeDataset.open(out)


def _assert_same_tables(a: EpisodeDataset, b: EpisodeDataset) -> None:
    """Same step and decision tables: the same keys in the same order, dtypes, shapes and bits."""
    for table in ("steps", "decisions"):
        x, y = getattr(a, table)(), getattr(b, table)()
        assert [k for k, _ in leaves(x)] == [k for k, _ in leaves(y)], table
        bad = [k for k, v in leaves(x) if not same_leaf(v, y.get(k))]
        assert not bad, f"{table}: {bad} differ"


def _same_manifest(a: EpisodeDataset, b: EpisodeDataset) -> bool:
    return a.manifest == {k: v for k, v in b.manifest.items() if k != "imported_from"}


@pytest.fixture
def assert_same_tables():
    return _assert_same_tables


@pytest.fixture
def same_manifest():
    return _same_manifest
