"""FlowChunkPolicy: learns a multimodal chunk distribution, round-trips, refuses bad inputs.

The synthetic task: state ``s in [-1, 1]^3``, a random 16D pose; the left tool moves by
``frac_t * (0.05 s + (+-0.08) e_x)`` with the sign a fair coin (the *mode*, also written into
the left gripper), the right tool by ``frac_t * 0.03 s``; quaternions stay at the pose's.
"""

from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDict

from rl.policies.base import ChunkPolicy
from rl.policies.flow import FlowChunkPolicy, FlowConfig, canonicalize_pose_chunk, mean_pairwise_distance, train_flow
from rl.policies.flow.network import VelocityField
from rl.cli import compose
from rl.policies.loading import load

T, S, OFFSET = 4, 3, 0.08


def _unit_quats(n: int, g: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, generator=g)
    return q / q.norm(dim=-1, keepdim=True)


def make_data(n: int, g: torch.Generator, state=None, pose=None) -> tuple[TensorDict, torch.Tensor]:
    s = torch.rand(n, S, generator=g) * 2 - 1 if state is None else state.expand(n, S).clone()
    if pose is None:
        pose = torch.zeros(n, 16)
        pose[:, 0:3] = 0.1 * torch.randn(n, 3, generator=g) + torch.tensor([-0.15, 0.0, 0.5])
        pose[:, 8:11] = 0.1 * torch.randn(n, 3, generator=g) + torch.tensor([0.15, 0.0, 0.5])
        pose[:, 3:7], pose[:, 11:15] = _unit_quats(n, g), _unit_quats(n, g)
        pose[:, 7], pose[:, 15] = torch.rand(n, generator=g), torch.rand(n, generator=g)
    else:
        pose = pose.expand(n, 16).clone()
    mode = torch.randint(0, 2, (n,), generator=g).float()
    frac = torch.arange(1, T + 1).float() / T
    disp_l = 0.05 * s.clone()
    disp_l[:, 0] += (2 * mode - 1) * OFFSET
    chunk = pose[:, None, :].repeat(1, T, 1)
    chunk[..., 0:3] += frac[None, :, None] * disp_l[:, None, :] + 0.003 * torch.randn(n, T, 3, generator=g)
    chunk[..., 8:11] += frac[None, :, None] * (0.03 * s)[:, None, :] + 0.003 * torch.randn(n, T, 3, generator=g)
    chunk[..., 7] = mode[:, None]
    chunk[..., 15] = 0.5
    td = TensorDict({"observation": TensorDict({"state": s, "pose": pose}, [n]), "chunk": chunk}, [n])
    return td, mode


@pytest.fixture(scope="module")
def trained():
    g = torch.Generator().manual_seed(0)
    train_td, _ = make_data(4000, g)
    val_td, _ = make_data(1000, g)
    cfg = FlowConfig(hidden=128, depth=3, epochs=80, batch_size=256, lr=2e-3, target_frame="delta", device="cpu")
    policy, metrics = train_flow(cfg, train_td, val_td, progress=False, task="synthetic")
    one, _ = make_data(1, g)
    return policy, metrics, one.select("observation"), g


def test_protocol_and_shapes(trained):
    policy, _, obs, _ = trained
    assert isinstance(policy, ChunkPolicy)
    assert (policy.chunk_len, policy.action_dim, policy.state_dim, policy.has_pose) == (T, 16, S, True)
    out = policy.sample(obs.expand(3).clone(), 5)
    assert out.shape == (3, 5, T, 16) and out.dtype == torch.float32
    # plain tensors (not inference tensors): a critic may update them in place or train on them
    w = torch.ones((), requires_grad=True)
    (out.mul_(1.0) * w).sum().backward()
    assert w.grad is not None


def test_val_loss_decreases(trained):
    _, m, _, _ = trained
    assert len(m["train_loss"]) == len(m["val_loss"]) == 80
    assert m["val_loss"][-1] < 0.5 * m["initial_val_loss"]
    assert m["val_loss"][-1] < m["val_loss"][0]
    print(f"val loss: initial {m['initial_val_loss']:.3f}, epoch 1 {m['val_loss'][0]:.3f}, last {m['val_loss'][-1]:.3f}")


def test_not_collapsed_and_both_modes(trained):
    policy, _, obs, g = trained
    torch.manual_seed(1)
    samples = policy.sample(obs, 256)[0]
    state, pose = obs["observation", "state"][0], obs["observation", "pose"][0]
    data, _ = make_data(256, g, state=state, pose=pose)
    d_policy = mean_pairwise_distance(samples)
    d_data = mean_pairwise_distance(data["chunk"])
    print(f"mean pairwise distance: samples {d_policy:.4f}, data {d_data:.4f}")
    assert 0.6 < d_policy / d_data < 1.5
    # mode = sign of the left x displacement beyond the state-driven part, at the last step
    dx = samples[:, -1, 0] - pose[0] - 0.05 * state[0]
    frac_plus = (dx > 0).float().mean().item()
    print(f"fraction of samples in the + mode: {frac_plus:.3f}")
    assert 0.25 < frac_plus < 0.75
    assert (dx.abs() > OFFSET / 2).float().mean() > 0.85  # samples sit on the modes, not between them
    # the gripper (the mode's other witness) agrees with the position mode
    assert ((samples[:, -1, 7] > 0.5) == (dx > 0)).float().mean() > 0.85


def test_delta_frame_returns_absolute_positions(trained):
    policy, _, obs, g = trained
    state, pose = obs["observation", "state"][0], obs["observation", "pose"][0]
    samples = policy.sample(obs, 128)[0]
    data, _ = make_data(2000, g, state=state, pose=pose)
    # the right arm is unimodal: its positions must match the data's mean, in absolute terms
    err = (samples[..., 8:11].mean(0) - data["chunk"][..., 8:11].mean(0)).abs().max().item()
    assert err < 0.01, err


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


def test_canonicalize_matches_pose_contract():
    pose_mod = pytest.importorskip("rl.robot.pose")
    g = torch.Generator().manual_seed(3)
    chunk = torch.randn(5, 7, 16, generator=g)
    pose = torch.randn(5, 16, generator=g)
    pose[:, 3:7] /= pose[:, 3:7].norm(dim=-1, keepdim=True)
    pose[:, 11:15] /= pose[:, 11:15].norm(dim=-1, keepdim=True)
    ours = canonicalize_pose_chunk(chunk, pose)
    unit = chunk.clone()
    for sl in (slice(3, 7), slice(11, 15)):
        unit[..., sl] = unit[..., sl] / unit[..., sl].norm(dim=-1, keepdim=True)
    theirs = pose_mod.make_pose_continuous(unit, reference=pose)
    assert torch.allclose(ours, theirs, atol=1e-6)


def test_one_batched_call_per_step(trained, monkeypatch):
    policy, _, obs, _ = trained
    calls = {"velocity": [], "encoder": []}
    for name in ("_euler_step", "_fused_step"):  # (whichever loop integrate() picks)
        step = getattr(VelocityField, name)

        def counted(x, *args, step=step, **kwargs):
            calls["velocity"].append(x.shape[0])
            return step(x, *args, **kwargs)

        monkeypatch.setattr(VelocityField, name, staticmethod(counted))
    hook = policy.net.encoder.register_forward_hook(lambda m, a, o: calls["encoder"].append(a[0].shape[0]))
    try:
        policy.sample(obs, 16)
        policy.sample(obs, 16, num_steps=4)
    finally:
        hook.remove()
    assert calls["velocity"] == [16] * policy.cfg.num_steps + [16] * 4
    assert calls["encoder"] == [1, 1]


def _reference_sample(policy, obs, n, generator, num_steps=None):
    """``FlowChunkPolicy.sample`` written out plainly: ``nn.Linear`` layers, the conditioning
    repeated per sample and recomputed every step, quaternions arm by arm."""
    steps = num_steps or policy.num_steps
    state, pose = obs["observation", "state"], obs.get(("observation", "pose"), None)
    b = state.shape[0]
    vf = policy.net.velocity
    with torch.no_grad():
        feats = torch.cat([state, pose], -1) if policy.has_pose else state
        cond = vf.in_c(policy.net.encoder(policy.obs_norm(feats))).repeat_interleave(n, 0)
        x = torch.randn(b * n, policy.chunk_len * policy.action_dim, generator=generator)
        x = x * float(getattr(policy, "temperature", 1.0))
        for k in range(steps):
            t = torch.full((b * n,), k / steps)
            h = torch.nn.functional.silu(vf.in_x(x) + vf.in_t(vf.time_emb(t)) + cond)
            for layer in vf.hidden:
                h = torch.nn.functional.silu(layer(h))
            x = x + vf.out(h) / steps
        chunk = policy.chunk_norm.inverse(x).reshape(b * n, policy.chunk_len, policy.action_dim)
        pose_rep = None if pose is None else pose.repeat_interleave(n, 0)
        if policy.cfg.target_frame == "delta":
            chunk[..., [0, 1, 2, 8, 9, 10]] += pose_rep[:, None, [0, 1, 2, 8, 9, 10]]
        if policy.action_dim == 16:
            chunk = _reference_canonicalize(chunk, pose_rep)
    return chunk.reshape(b, n, policy.chunk_len, policy.action_dim)


def _reference_canonicalize(chunk, pose=None):
    out = chunk.clone()
    for sl in (slice(3, 7), slice(11, 15)):
        q = out[..., sl]
        if pose is None:
            ref = torch.zeros_like(q[..., :1, :])
            ref[..., 0] = 1.0
        else:
            ref = pose[..., sl].unsqueeze(-2).to(q)
            ref = ref / ref.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        norm = q.norm(dim=-1, keepdim=True)
        q = torch.where(norm < 1e-6, ref.expand_as(q), q / norm.clamp_min(1e-6))
        prev = torch.cat([ref.expand_as(q[..., :1, :]), q[..., :-1, :]], dim=-2)
        sign = torch.where((prev * q).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(q)
        out[..., sl] = q * sign.cumprod(dim=-2)
    return out


@pytest.mark.parametrize("frame", ["absolute", "delta"])
@pytest.mark.parametrize("b,n", [(1, 1), (1, 16), (3, 5)])
def test_sampling_matches_the_plain_computation(frame, b, n):
    """The fused sampling path (cached weights and time terms, per-observation conditioning,
    in-place steps, both arms' quaternions at once) computes what the plain loop computes."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    td, _ = make_data(64, g)
    cfg = FlowConfig(hidden=64, depth=3, num_steps=6, target_frame=frame, device="cpu")
    policy = FlowChunkPolicy(cfg, state_dim=S, chunk_len=T, action_dim=16, has_pose=True).eval()
    obs = td[:b].select("observation")
    for steps in (None, 3):
        ours = policy.sample(obs, n, num_steps=steps, generator=torch.Generator().manual_seed(5))
        ref = _reference_sample(policy, obs, n, torch.Generator().manual_seed(5), num_steps=steps)
        assert ours.shape == (b, n, T, 16)
        torch.testing.assert_close(ours, ref, atol=1e-5, rtol=1e-5)
    with torch.no_grad():  # the cached terms follow weight updates
        policy.net.velocity.in_t.weight.mul_(0.5)
        policy.net.velocity.in_x.bias.add_(0.1)
        policy.net.velocity.hidden[0].weight.mul_(0.9)
    ours = policy.sample(obs, n, generator=torch.Generator().manual_seed(5))
    ref = _reference_sample(policy, obs, n, torch.Generator().manual_seed(5))
    torch.testing.assert_close(ours, ref, atol=1e-5, rtol=1e-5)
    policy.temperature = 0.5
    with torch.inference_mode():
        ours = policy.sample(obs, n, generator=torch.Generator().manual_seed(5))
    ref = _reference_sample(policy, obs, n, torch.Generator().manual_seed(5))
    torch.testing.assert_close(ours, ref, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("hidden,flat", [(64, 64), (96, 40)])
def test_both_integration_loops_match_the_plain_loop(hidden, flat):
    """The carried-product loop (default where hidden < 2 * flat) and the step-by-step one give
    the plain loop's result up to float rounding, for one and for several observations, and
    follow weight updates. Reference: the plain loop in float64; its float32 run is as far off."""
    torch.manual_seed(0)
    vf = VelocityField(flat_dim=flat, cond_dim=hidden, hidden=hidden, depth=3, time_dim=8)
    for p in vf.parameters():  # larger than the initialisation, like trained weights
        p.data.mul_(2.0)

    def plain(net, x, cond, n, steps):
        for k in range(steps):
            t = torch.full((x.shape[0],), k / steps, dtype=x.dtype)
            x = x + net(x, t, cond.repeat_interleave(n, 0)) / steps
        return x

    for b, n, steps in ((1, 16, 10), (3, 5, 4), (2, 1, 7)):
        x0, cond = torch.randn(b * n, flat), torch.randn(b, hidden)
        for scale in (1.0, 0.5):
            with torch.no_grad():
                vf.out.weight.mul_(scale)  # (0.5: the cached fused product must follow)
                ref = plain(copy.deepcopy(vf).double(), x0.double(), cond.double(), n, steps)
                plain32 = plain(vf, x0, cond, n, steps)
                paths = {f: vf.integrate(x0.clone(), cond, steps, fused=f) for f in (True, False)}
            assert (plain32.double() - ref).abs().max() < 5e-5
            for ours in paths.values():
                torch.testing.assert_close(ours.double(), ref, atol=5e-5, rtol=1e-5)
            torch.testing.assert_close(paths[True], paths[False], atol=5e-5, rtol=1e-5)
    with pytest.raises(RuntimeError, match="no_grad"):
        vf.integrate(x0, cond, 3)


def test_canonicalize_matches_arm_by_arm_reference():
    g = torch.Generator().manual_seed(4)
    chunk = torch.randn(6, 5, 16, generator=g)
    chunk[0, 2, 3:7] = 0.0  # degenerate quaternions take the reference's
    chunk[1, 0, 11:15] = 1e-8
    pose = torch.randn(6, 16, generator=g)
    assert torch.equal(canonicalize_pose_chunk(chunk, pose), _reference_canonicalize(chunk, pose))
    assert torch.equal(canonicalize_pose_chunk(chunk), _reference_canonicalize(chunk))
    # more leading dims and a non-contiguous input
    big = torch.randn(2, 3, 5, 16, generator=g)
    view = big.transpose(0, 1)
    ref_pose = pose[:3, None].expand(3, 2, 16)
    assert torch.equal(canonicalize_pose_chunk(view, ref_pose), _reference_canonicalize(view, ref_pose))
    assert torch.equal(view, big.transpose(0, 1))  # the input is not modified


def test_save_load_round_trip(trained, tmp_path):
    policy, _, obs, _ = trained
    path = tmp_path / "flow.pt"
    policy.save(path)
    loaded = FlowChunkPolicy.load(path, expect_layout={"state_dim": S, "chunk_len": T, "action_dim": 16, "task": "synthetic"})
    torch.manual_seed(7)
    a = policy.sample(obs, 8)
    torch.manual_seed(7)
    b = loaded.sample(obs, 8)
    assert torch.equal(a, b)
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["obs_layout"] == {"state_dim": S, "has_pose": True, "chunk_len": T, "action_dim": 16, "task": "synthetic"}
    assert set(ckpt["normalization"]) == {"obs_mean", "obs_std", "chunk_mean", "chunk_std"}
    assert ckpt["config"]["target_frame"] == "delta"
    # the generic loader, by path and by config (build first: building draws initial weights)
    hydra_cfg = compose("train_policy", ["policy=flow", "dataset=unused", f"policy.checkpoint={path}"])["policy"]
    hydra_cfg["expect_layout"] = {"task": "synthetic", "state_dim": S}
    for generic in (load(str(path)), load({"name": "flow", "checkpoint": str(path), "hidden": 999}), load(hydra_cfg)):
        torch.manual_seed(7)
        assert torch.equal(generic.sample(obs, 8), a)


def test_layout_mismatch_names_fields(trained, tmp_path):
    policy, _, _, _ = trained
    path = tmp_path / "flow.pt"
    policy.save(path, task="synthetic")
    with pytest.raises(ValueError) as e:
        FlowChunkPolicy.load(path, expect_layout={"state_dim": 30, "chunk_len": T, "action_dim": 16, "task": "lift_cube"})
    msg = str(e.value)
    assert "state_dim: saved 3, expected 30" in msg
    assert "task: saved 'synthetic', expected 'lift_cube'" in msg
    assert "chunk_len" not in msg and "action_dim" not in msg
    with pytest.raises(ValueError, match="unknown fields"):
        FlowChunkPolicy.load(path, expect_layout={"statedim": 3})


def test_bad_observations_raise(trained):
    policy, _, obs, _ = trained
    wrong = TensorDict({"observation": TensorDict({"state": torch.zeros(1, S + 2), "pose": obs["observation", "pose"]}, [1])}, [1])
    with pytest.raises(ValueError, match=r"dimension 5.*state_dim=3"):
        policy.sample(wrong, 4)
    nan = obs.clone()
    nan["observation", "state"][0, 1] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        policy.sample(nan, 4)
    no_pose = TensorDict({"observation": TensorDict({"state": obs["observation", "state"]}, [1])}, [1])
    with pytest.raises(ValueError, match="lacks"):
        policy.sample(no_pose, 4)
    with pytest.raises(ValueError, match=r"\[B, S\]"):
        policy.sample(obs[0], 4)
    with pytest.raises(ValueError, match="positive"):
        policy.sample(obs, 0)


def test_absolute_frame_without_pose_and_generic_actions():
    """A gym-like layout: no pose, D = 2, absolute frame; no quaternion handling applies."""
    g = torch.Generator().manual_seed(0)
    s = torch.rand(512, 2, generator=g)
    chunk = torch.stack([s, -s], dim=1) + 0.01 * torch.randn(512, 2, 2, generator=g)  # [N, T=2, D=2]
    td = TensorDict({"observation": TensorDict({"state": s}, [512]), "chunk": chunk}, [512])
    policy, m = train_flow(FlowConfig(hidden=64, depth=2, epochs=30, lr=3e-3, device="cpu"), td, td[:128], progress=False)
    assert not policy.has_pose and policy.pose_chunks is False
    obs = TensorDict({"observation": TensorDict({"state": torch.tensor([[0.2, 0.7]])}, [1])}, [1])
    out = policy.sample(obs, 64)
    assert out.shape == (1, 64, 2, 2)
    assert (out[0].mean(0) - torch.tensor([[0.2, 0.7], [-0.2, -0.7]])).abs().max() < 0.1
    assert mean_pairwise_distance(out[0]) > 0


def test_config_errors():
    with pytest.raises(ValueError, match="target_frame must be one of"):
        FlowConfig(target_frame="relative")
    with pytest.raises(ValueError, match="unknown FlowConfig keys"):
        FlowConfig.from_mapping({"name": "flow", "hiden": 3})
    s = torch.rand(16, 2)
    td = TensorDict({"observation": TensorDict({"state": s}, [16]), "chunk": torch.rand(16, 2, 16)}, [16])
    with pytest.raises(ValueError, match="delta"):
        train_flow(FlowConfig(target_frame="delta", epochs=1, device="cpu"), td, progress=False)


def test_mean_pairwise_distance_exact():
    x = torch.zeros(3, 1, 2)
    x[1, 0, 0] = 3.0
    x[2, 0, 1] = 4.0  # distances 3, 4, 5
    assert mean_pairwise_distance(x) == pytest.approx(4.0)
    with pytest.raises(ValueError):
        mean_pairwise_distance(x[:1])


def test_the_policy_group_composes_the_flow_config_defaults():
    cfg = compose("train_policy", ["policy=flow", "dataset=unused"])["policy"]
    assert cfg["name"] == "flow" and cfg["checkpoint"] is None and cfg["temperature"] == 1.0
    fields = {k: v for k, v in cfg.items() if k not in ("name", "checkpoint", "temperature")}
    assert FlowConfig.from_mapping(cfg) == FlowConfig()
    assert set(fields) == set(FlowConfig.__dataclass_fields__)


def test_inference_path_matches_autograd_path():
    """The no-grad path (cached transposed weights) equals nn.Linear's, and follows weight updates."""
    torch.manual_seed(0)
    vf = VelocityField(flat_dim=64, cond_dim=32, hidden=48, depth=3, time_dim=8)
    x, t, c = torch.randn(7, 64), torch.rand(7), torch.randn(7, 48)
    ref = vf(x, t, c)
    with torch.inference_mode():
        fast = vf(x, pre=vf.conditioning(t, c))
        steps = vf.conditioning(t[:3, None], c[None])  # [K=3, M=7, hidden], one row per step
    assert torch.allclose(ref, fast, atol=1e-5)
    assert torch.allclose(steps[1], vf.conditioning(t[1:2], c), atol=1e-6)
    other = VelocityField(flat_dim=64, cond_dim=32, hidden=48, depth=3, time_dim=8)
    vf.load_state_dict(other.state_dict())
    with torch.no_grad():
        assert torch.allclose(vf(x, t, c), other(x, t, c), atol=1e-6)
        vf.out.bias.add_(1.0)
        assert torch.allclose(vf(x, t, c), other(x, t, c) + 1.0, atol=1e-5)
