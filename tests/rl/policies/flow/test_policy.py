"""FlowChunkPolicy: learns a multimodal chunk distribution, reproduces what the data repeats,
samples in its frame and returns absolute chunks, round-trips its checkpoint, refuses bad inputs."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from rl import keys
from rl.cli import compose
from rl.config import plain
from rl.policies.base import ChunkPolicy
from rl.policies.flow import FlowChunkPolicy, FlowConfig, mean_pairwise_distance, train_flow
from rl.policies.loading import load
from rl.policies.noise import RowNoise

from .conftest import OFFSET, S, T, make_data


def test_protocol_and_shapes(trained):
    policy, _, obs, _ = trained
    assert isinstance(policy, ChunkPolicy)
    assert (policy.chunk_len, policy.action_dim, policy.layout.state_dim, policy.layout.has_pose) == (T, 16, S, True)
    out = policy.sample(obs.expand(3).clone(), 5)
    assert out.shape == (3, 5, T, 16) and out.dtype == torch.float32
    # plain tensors (not inference tensors): a critic may update them in place or train on them
    w = torch.ones((), requires_grad=True)
    (out.mul_(1.0) * w).sum().backward()
    assert w.grad is not None


def test_both_modes_and_the_datas_spread(trained):
    policy, _, obs, g = trained
    samples = policy.sample(obs, 256)[0]
    state, pose = obs["observation", "state"][0], obs["observation", "pose"][0]
    data, _ = make_data(256, g, state=state, pose=pose)
    ratio = mean_pairwise_distance(samples) / mean_pairwise_distance(data["chunk"])
    assert 0.7 < ratio < 1.3, ratio
    dx = samples[:, -1, 0] - pose[0] - 0.05 * state[0]  # the left arm's mode, beyond its state-driven part
    assert 0.25 < (dx > 0).float().mean().item() < 0.75
    assert (dx.abs() > OFFSET / 2).float().mean() > 0.85  # on the modes, not between them
    assert ((samples[:, -1, 7] > 0.5) == (dx > 0)).float().mean() > 0.85  # the gripper agrees with the mode


def test_what_the_data_repeats_comes_out_exactly_with_sample_prediction(trained, trained_velocity):
    """The right arm's motion is a function of the state: sample prediction reproduces it without
    spurious spread, velocity prediction smears it (what made the first flow policy miss grasps)."""
    spreads, errors = {}, {}
    for name, (policy, _, obs, g) in (("sample", trained), ("velocity", trained_velocity)):
        samples = policy.sample(obs, 128)[0]
        state, pose = obs["observation", "state"][0], obs["observation", "pose"][0]
        truth = pose[8:11] + torch.arange(1, T + 1)[:, None] / T * 0.03 * state
        spreads[name] = float(samples[..., 8:11].std(0).norm(dim=-1).mean())
        errors[name] = float((samples[..., 8:11].mean(0) - truth).norm(dim=-1).max())
    assert errors["sample"] < 2e-3, errors
    assert spreads["sample"] < 1e-3 and spreads["sample"] < spreads["velocity"] / 3, spreads


def test_relative_frame_returns_absolute_chunks_and_the_mode_is_deterministic(trained):
    policy, _, obs, _ = trained
    assert policy.cfg.chunk_frame == "relative"
    moved = obs.clone()
    moved["observation", "pose"][0, 8:11] += 0.2  # the right tool elsewhere: its chunk moves with it
    a, b = policy.sample(obs, 64)[0], policy.sample(moved, 64)[0]
    shift = (b[..., 8:11].mean(0) - a[..., 8:11].mean(0)) - 0.2
    assert shift.abs().max() < 0.02, shift
    m1, m2 = policy.mode(obs), policy.mode(obs)
    assert m1.shape == (1, 1, T, 16) and torch.equal(m1, m2)


#: how far a flow row's draws may move with its batch-mates, its place in the batch or torch's thread
#: count (metres, quaternion components): the matrix kernels sum in another order for another batch
#: size, row position or thread split (measured: at most 2.7e-7 over batches of 1-5 observations and
#: 1-2 threads; the README's Limits). The draws themselves (the noise) are exactly per row.
FLOW_ROW_ATOL = 1e-5


def test_per_row_noise_seeds_and_temperature(trained):
    """Row ``i``'s draws depend on its noise seed and observation alone: the same with any
    batch-mates (other seeds among them) and with 1 or 2 torch threads, within
    :data:`FLOW_ROW_ATOL`, and far from another seed's draws (so the tolerance has teeth)."""
    policy, _, obs, _ = trained
    one = obs.clone()
    one[keys.NOISE_SEED] = torch.tensor([5])
    alone = policy.sample(one, 8)[0]
    before = torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            for seeds in ([5, 5], [6, 5, 5], [5, 7, 8, 5, 9]):
                batch = obs.expand(len(seeds)).clone()
                batch[keys.NOISE_SEED] = torch.tensor(seeds)
                out = policy.sample(batch, 8)
                for i in (i for i, s in enumerate(seeds) if s == 5):
                    torch.testing.assert_close(
                        out[i],
                        alone,
                        rtol=0.0,
                        atol=FLOW_ROW_ATOL,
                        msg=lambda m: f"row {i} of seeds {seeds}, {threads} threads: {m}",
                    )
                assert (out[0] - out[1]).abs().max() > 1e-2 or seeds[0] == seeds[1]
    finally:
        torch.set_num_threads(before)
    noise = torch.stack([RowNoise(1, [5]).randn(8, 4)[0], RowNoise(3, [6, 5, 5]).randn(8, 4)[2]])
    assert torch.equal(noise[0], noise[1]), "the noise itself is exactly per row"
    wide = mean_pairwise_distance(policy.sample(obs, 64)[0])
    narrow = mean_pairwise_distance(policy.sample(obs, 64, temperature=0.2)[0])
    assert 0 < narrow < wide
    with pytest.raises(ValueError, match="temperature"):
        policy.sample(obs, 2, temperature=-1.0)


def test_quaternions_unit_and_sign_aligned(trained):
    policy, _, obs, _ = trained
    flipped = obs.clone()
    flipped["observation", "pose"][:, 3:7] *= -1  # same rotation, other sign: outputs must follow
    for o in (obs, flipped):
        out = policy.sample(o, 32)[0]
        pose = o["observation", "pose"][0]
        for sl in (slice(3, 7), slice(11, 15)):
            q = out[..., sl]
            assert torch.allclose(q.norm(dim=-1), torch.ones(()), atol=1e-5)
            assert ((q[:, 0] * pose[sl]).sum(-1) >= 0).all()
            assert ((q[:, 1:] * q[:, :-1]).sum(-1) >= 0).all()


def test_one_encoder_call_and_one_film_product_per_decision(trained):
    """The observation is encoded once and every block's FiLM parameters for all K steps come from
    one product, whatever n: drawing more candidates adds only the per-sample products."""
    policy, _, obs, _ = trained
    calls = {"encoder": [], "film": []}
    hooks = [
        policy.net.obs_encoder.register_forward_hook(lambda m, a, o: calls["encoder"].append(a[0].shape[0])),
        policy.net.blocks[0].film.register_forward_hook(lambda m, a, o: calls["film"].append(a[0].shape[0])),
    ]
    try:
        policy.sample(obs, 16)
        policy.sample(obs.expand(3).clone(), 16, num_steps=4)
    finally:
        for h in hooks:
            h.remove()
    assert calls["encoder"] == [1, 3] and calls["film"] == [policy.cfg.num_steps, 4 * 3]


def test_save_load_round_trip_and_the_generic_loader(trained, tmp_path):
    policy, _, obs, _ = trained
    path = policy.save(tmp_path / "flow.pt")
    loaded = FlowChunkPolicy.load(path, expect_layout={"state_dim": S, "chunk_len": T, "action_dim": 16, "task": "synthetic"})
    seeded = obs.clone()
    seeded[keys.NOISE_SEED] = torch.tensor([3])
    a = policy.sample(seeded, 8)
    assert torch.equal(loaded.sample(seeded, 8), a)
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["format"] == "chunk-rerank/flow_policy" and ckpt["config"]["chunk_frame"] == "relative"
    hydra_cfg = plain(compose("train_policy", ["policy=flow", "dataset=unused", f"policy.checkpoint={path}"]).policy)
    hydra_cfg["expect_layout"] = {"task": "synthetic", "state_dim": S}
    for generic in (load(str(path)), load({"name": "flow", "checkpoint": str(path), "hidden": 999}), load(hydra_cfg)):
        assert torch.equal(generic.sample(seeded, 8), a)
    cold = load({"name": "flow", "checkpoint": str(path), "temperature": 0.0})
    assert cold.temperature == 0.0 and torch.equal(cold.sample(obs, 1), policy.mode(obs))


def test_layout_mismatch_names_fields(trained, tmp_path):
    policy, _, _, _ = trained
    path = policy.save(tmp_path / "flow.pt")
    with pytest.raises(ValueError) as e:
        FlowChunkPolicy.load(path, expect_layout={"state_dim": 30, "chunk_len": T, "action_dim": 16, "task": "lift_cube"})
    msg = str(e.value)
    assert "state_dim: saved 3, expected 30" in msg and "task: saved 'synthetic', expected 'lift_cube'" in msg
    assert "chunk_len" not in msg and "action_dim" not in msg
    with pytest.raises(ValueError, match="unknown field"):
        FlowChunkPolicy.load(path, expect_layout={"statedim": 3})


def test_bad_observations_raise(trained):
    policy, _, obs, _ = trained
    wrong = TensorDict(
        {"observation": TensorDict({"state": torch.zeros(1, S + 2), "pose": obs["observation", "pose"]}, [1])}, [1]
    )
    with pytest.raises(ValueError, match=r"\[1, 5\].*state_dim=3"):
        policy.sample(wrong, 4)
    nan = obs.clone()
    nan["observation", "state"][0, 1] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        policy.sample(nan, 4)
    no_pose = TensorDict({"observation": TensorDict({"state": obs["observation", "state"]}, [1])}, [1])
    with pytest.raises(ValueError, match="lacks"):
        policy.sample(no_pose, 4)
    with pytest.raises(ValueError, match="positive"):
        policy.sample(obs, 0)
    with pytest.raises(TypeError, match="TensorDict observation"):
        policy.sample(obs["observation", "state"].numpy(), 2)


def test_generic_actions_without_pose_in_the_absolute_frame():
    """A gym-like layout: no pose, D = 2; no quaternion handling applies."""
    g = torch.Generator().manual_seed(0)
    s = torch.rand(512, 2, generator=g)
    chunk = torch.stack([s, -s], dim=1) + 0.01 * torch.randn(512, 2, 2, generator=g)  # [N, T=2, D=2]
    td = TensorDict({"observation": TensorDict({"state": s}, [512]), "chunk": chunk}, [512])
    policy, _ = train_flow(
        FlowConfig(hidden=64, blocks=1, epochs=30, lr=3e-3, ema=0.9, device="cpu"),
        td,
        td[:128],
        progress=False,
        task="gym:Line-v0",
    )
    assert not policy.layout.has_pose and policy.cfg.chunk_frame == "absolute"
    obs = TensorDict({"observation": TensorDict({"state": torch.tensor([[0.2, 0.7]])}, [1])}, [1])
    out = policy.sample(obs, 64)
    assert out.shape == (1, 64, 2, 2)
    assert (out[0].mean(0) - torch.tensor([[0.2, 0.7], [-0.2, -0.7]])).abs().max() < 0.1


@pytest.mark.parametrize("prediction", ["sample", "velocity"])
@pytest.mark.parametrize("b,n", [(1, 1), (1, 16), (3, 5)])
def test_the_fast_sampling_loop_is_the_plain_one(trained, trained_velocity, prediction, b, n):
    policy = (trained if prediction == "sample" else trained_velocity)[0]
    g = torch.Generator().manual_seed(b * 10 + n)
    x = torch.randn(b * n, policy.features.chunk_dim, generator=g)
    encoded = torch.randn(b, policy.cfg.hidden, generator=g)
    with torch.no_grad():
        fast = policy.integrate(x, encoded, n, 7, fast=True)
        plain = policy.integrate(x, encoded, n, 7, fast=False)
    torch.testing.assert_close(fast, plain, rtol=1e-4, atol=1e-5)
