"""SB3ChunkPolicy: draws follow the agent's own distribution, in env units, in one batch."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import A2C, PPO, SAC, TD3
from tensordict import TensorDict

from rl import keys
from rl.policies.base import ChunkPolicy
from rl.policies.loading import load
from rl.policies.sb3 import SB3ChunkPolicy, detect_algo

ENV = "Pendulum-v1"  # obs [3], action Box(-2, 2, (1,))


def pendulum_obs(b: int, seed: int = 0) -> torch.Tensor:
    env = gym.make(ENV)
    rows = [env.reset(seed=seed + i)[0] for i in range(b)]
    env.close()
    return torch.as_tensor(np.stack(rows), dtype=torch.float32)


def as_td(x: torch.Tensor, nested: bool = False) -> TensorDict:
    if nested:
        return TensorDict({"observation": TensorDict({"state": x}, [x.shape[0]])}, [x.shape[0]])
    return TensorDict({"observation": x}, [x.shape[0]])


def clipped_normal_moments(mu: torch.Tensor, sigma: torch.Tensor, lo: float, hi: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std of ``clip(X, lo, hi)`` for ``X ~ N(mu, sigma^2)``."""
    a, b = (lo - mu) / sigma, (hi - mu) / sigma
    Phi = lambda z: 0.5 * (1 + torch.erf(z / math.sqrt(2)))  # noqa: E731
    phi = lambda z: torch.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)  # noqa: E731
    inside = Phi(b) - Phi(a)
    m1 = lo * Phi(a) + hi * (1 - Phi(b)) + mu * inside + sigma * (phi(a) - phi(b))
    m2 = (
        lo**2 * Phi(a)
        + hi**2 * (1 - Phi(b))
        + (mu**2 + sigma**2) * inside
        + 2 * mu * sigma * (phi(a) - phi(b))
        + sigma**2 * (a * phi(a) - b * phi(b))
    )
    return m1, (m2 - m1**2).clamp_min(0).sqrt()


@pytest.fixture(scope="module")
def ppo():
    model = PPO("MlpPolicy", ENV, n_steps=512, batch_size=128, n_epochs=2, seed=0, device="cpu", verbose=0)
    return model.learn(2048)


@pytest.fixture(scope="module")
def sac():
    model = SAC("MlpPolicy", ENV, learning_starts=50, batch_size=64, seed=0, device="cpu", verbose=0)
    return model.learn(300)


@pytest.fixture(scope="module")
def td3():
    model = TD3("MlpPolicy", ENV, learning_starts=50, batch_size=64, seed=0, device="cpu", verbose=0)
    return model.learn(200)


def test_ppo_samples_match_distribution(ppo):
    policy = SB3ChunkPolicy(ppo)
    assert isinstance(policy, ChunkPolicy) and (policy.chunk_len, policy.action_dim) == (1, 1)
    x = pendulum_obs(16)
    with torch.no_grad():
        dist = ppo.policy.get_distribution(x).distribution
    mu, sigma = dist.mean[:, 0], dist.stddev[:, 0]
    m_clip, s_clip = clipped_normal_moments(mu, sigma, -2.0, 2.0)

    torch.manual_seed(0)
    out = policy.sample(as_td(x), 64)
    assert out.shape == (16, 64, 1, 1) and out.dtype == torch.float32
    assert out.min() >= -2.0 and out.max() <= 2.0
    a = out[:, :, 0, 0]
    z = (a.mean(1) - m_clip) / (s_clip / 8)  # per state, 64 draws: z ~ N(0, 1)
    print(f"PPO: mu {mu[:3].tolist()}, sigma {sigma[:3].tolist()}, max |z| {z.abs().max():.2f}")
    assert z.abs().max() < 4.5 and (z**2).mean() < 2.5
    ratio = a.std(1) / s_clip
    assert ((ratio > 0.65) & (ratio < 1.35)).all(), ratio

    # tight check on one state with many draws (row order: draws of row i stay in row i)
    i = int((mu.abs() / sigma).argmin())  # the state where clipping matters least
    a = policy.sample(as_td(x[i : i + 1]), 4096)[0, :, 0, 0]
    assert abs(a.mean() - m_clip[i]) < 4 * s_clip[i] / 64
    assert abs(a.std() / s_clip[i] - 1) < 0.06


def test_ppo_obs_keys_and_errors(ppo):
    policy = SB3ChunkPolicy(ppo)
    x = pendulum_obs(4)
    policy.seed(3)
    flat = policy.sample(as_td(x), 8)
    policy.seed(3)
    nested = policy.sample(as_td(x, nested=True), 8)
    assert torch.equal(flat, nested)
    with pytest.raises(ValueError, match="expected"):
        policy.sample(as_td(torch.zeros(2, 5)), 4)
    with pytest.raises(ValueError, match="NaN"):
        policy.sample(as_td(torch.full((1, 3), math.nan)), 4)
    narrow = SB3ChunkPolicy(ppo, spaces.Box(-0.5, 0.5, (1,), np.float32))
    out = narrow.sample(as_td(x), 256)
    assert out.min() >= -0.5 and out.max() <= 0.5
    with pytest.raises(ValueError, match="shape"):
        SB3ChunkPolicy(ppo, spaces.Box(-1, 1, (2,), np.float32))


def test_sac_samples_are_squashed_actor_draws(sac):
    policy = SB3ChunkPolicy(sac)
    x = pendulum_obs(2, seed=10)
    out = policy.sample(as_td(x), 2048)
    assert out.shape == (2, 2048, 1, 1)
    assert out.min() >= -2.0 and out.max() <= 2.0
    assert (out.std(1) > 0).all()
    with torch.no_grad():
        mean, log_std, _ = sac.policy.actor.get_action_dist_params(x)
    g = torch.atanh((out[:, :, 0, 0] / 2.0).clamp(-1 + 1e-6, 1 - 1e-6))  # back to the Gaussian
    print(f"SAC: actor mean {mean[:, 0].tolist()}, std {log_std.exp()[:, 0].tolist()}")
    assert torch.allclose(g.mean(1), mean[:, 0], atol=4 * log_std.exp().max().item() / math.sqrt(2048) + 0.02)
    assert torch.allclose(g.std(1), log_std.exp()[:, 0], rtol=0.1)


def test_td3_noise(td3):
    x = pendulum_obs(3, seed=20)
    det, _ = td3.predict(x.numpy(), deterministic=True)
    quiet = SB3ChunkPolicy(td3, td3_noise_std=0.0).sample(as_td(x), 5)
    assert torch.allclose(quiet[:, :, 0, 0], torch.as_tensor(det).expand(3, 5), atol=1e-5)
    noisy = SB3ChunkPolicy(td3, td3_noise_std=0.1).sample(as_td(x), 2048)[:, :, 0, 0]
    assert noisy.min() >= -2.0 and noisy.max() <= 2.0
    scaled_mu = torch.as_tensor(det[:, 0]) / 2.0
    for i in range(3):
        if abs(scaled_mu[i]) < 0.6:  # clipping at +-1 negligible: noise std 0.1 in [-1, 1] = 0.2 in env units
            assert abs(noisy[i].std().item() - 0.2) < 0.02
            assert abs(noisy[i].mean().item() - det[i, 0]) < 0.03
    with pytest.raises(ValueError, match="td3_noise_std"):
        SB3ChunkPolicy(td3, td3_noise_std=-1.0)


@pytest.fixture(scope="module")
def zips(tmp_path_factory, ppo, sac, td3):
    d = tmp_path_factory.mktemp("sb3")
    paths = {"ppo": d / "ppo.zip", "sac": d / "sac.zip", "td3": d / "td3.zip", "a2c": d / "a2c.zip"}
    ppo.save(paths["ppo"])
    sac.save(paths["sac"])
    td3.save(paths["td3"])
    A2C("MlpPolicy", ENV, seed=0, device="cpu").save(paths["a2c"])
    return paths


def test_noise_comes_from_the_adapters_own_generator_or_the_rows_seeds(ppo):
    x = pendulum_obs(4)
    a, b = SB3ChunkPolicy(ppo, seed=0), SB3ChunkPolicy(ppo, seed=1)
    torch.manual_seed(0)
    first = a.sample(as_td(x), 8)
    torch.manual_seed(0)  # the global generator has no say
    assert not torch.equal(first, b.sample(as_td(x), 8)), "two workers seeded differently drew the same noise"
    a.seed(0)
    torch.manual_seed(123)
    assert torch.equal(first, a.sample(as_td(x), 8))
    # per-row seeds: row i's draws do not depend on the rows beside it
    td = as_td(x)
    td[keys.NOISE_SEED] = torch.tensor([11, 12, 13, 14])
    whole = a.sample(td, 8)
    for i in range(4):
        torch.testing.assert_close(a.sample(td[i : i + 1], 8)[0], whole[i], rtol=0, atol=1e-6)


def test_detect_and_load_from_zip(zips, ppo):
    for algo, path in zips.items():
        assert detect_algo(path) == algo
        policy = load(str(path))
        assert isinstance(policy, SB3ChunkPolicy) and policy.algo == algo
    x = as_td(pendulum_obs(2))
    loaded = load({"name": "sb3", "path": str(zips["ppo"]), "algo": "ppo"})
    fresh = SB3ChunkPolicy(ppo)
    fresh.seed(5)
    a = fresh.sample(x, 16)
    loaded.seed(5)
    assert torch.allclose(loaded.sample(x, 16), a)
    with pytest.raises(ValueError, match="unknown SB3 algo"):
        SB3ChunkPolicy.load(zips["ppo"], algo="dqn")


def test_loader_errors(tmp_path):
    with pytest.raises(ValueError) as e:
        load({"name": "vla"})
    assert all(name in str(e.value) for name in ("flow", "sb3", "scripted"))  # the registered ones, listed
    with pytest.raises(ValueError, match="suffix"):
        load(str(tmp_path / "policy.bin"))
    with pytest.raises(FileNotFoundError):
        load(str(tmp_path / "missing.zip"))
    bad = tmp_path / "bad.zip"
    bad.write_text("not a zip")
    with pytest.raises(ValueError, match="not an SB3 model zip"):
        load(str(bad))
    with pytest.raises(ValueError, match="needs 'path'"):
        load({"name": "sb3"})
    with pytest.raises(ValueError, match="needs 'checkpoint'"):
        load({"name": "flow"})


#: run in a fresh interpreter: which of the heavy or optional policy modules are imported, after
#: importing the loader and after loading a scripted policy through it
LAZY_PROBE = """
import json, sys
HEAVY = ("stable_baselines3", "rl.policies.sb3", "rl.policies.scripted", "rl.policies.flow")
loaded = lambda: sorted(m for m in HEAVY if m in sys.modules)
import rl.policies
from rl.policies.loading import load
after_import = loaded()
policy = load({"name": "scripted", "task": "reach"}, seed=1)
print(json.dumps({"after_import": after_import, "after_scripted": loaded(), "chunk_len": policy.chunk_len}))
"""


def test_scripted_is_lazy():
    """Importing rl.policies and its loader imports no policy implementation (no SB3, no flow
    network, no scripted machines); loading a scripted policy imports rl.policies.scripted alone,
    never stable_baselines3. Checked in a fresh process: this one has imported SB3 already."""
    r = subprocess.run([sys.executable, "-c", LAZY_PROBE], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout.splitlines()[-1])
    assert got["after_import"] == [], f"importing rl.policies.loading imported {got['after_import']}"
    assert got["after_scripted"] == ["rl.policies.scripted"], f"loading a scripted policy imported {got['after_scripted']}"
    assert got["chunk_len"] > 0
    with pytest.raises(ValueError, match="needs 'task'"):
        load({"name": "scripted"})
    # configs/policy/scripted.yaml's shape: Hydra's _target_ is dropped, task_name accepted
    policy = load({"name": "scripted", "_target_": "rl.policies.scripted.make_scripted", "task_name": "reach"}, seed=1)
    assert isinstance(policy, ChunkPolicy)
