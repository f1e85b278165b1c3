"""fold_towel: variants, attach-on-grasp, exact save/restore, success geometry, scripted policy."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from rl import keys
from rl.envs.fold_towel import CAPTURE_RADIUS_XY, FoldTowelSim
from rl.policies.scripted import SCRIPTED
from rl.policies.scripted_fold import ScriptedFoldTowel
from rl.robot.dik import DifferentialIK
from rl.robot.kinematics import DualArmKinematics
from rl.robot.model import HOME_JOINTS
from rl.robot.pose import camera_frame, tool_down_rotation, world_pose_to_camera

NL, NR, FL, FR = range(4)


@pytest.fixture(scope="module")
def ik():
    return DifferentialIK(DualArmKinematics())


@pytest.fixture(scope="module")
def cam():
    return camera_frame(FoldTowelSim().model, "top")


def joints_for(ik, cam, left_xyz, right_xyz, grip=(1.0, 1.0), start=HOME_JOINTS) -> np.ndarray:
    """Joint vector putting both tools (pointing down) at world positions, via the project's DIK."""
    pos = torch.tensor(np.array([left_xyz, right_xyz], dtype=np.float64))
    pc, qc = world_pose_to_camera(*cam, pos, tool_down_rotation(torch.zeros(2)))
    tgt = torch.cat([pc[0], qc[0], torch.tensor([grip[0]]), pc[1], qc[1], torch.tensor([grip[1]])]).double()
    q = torch.as_tensor(start, dtype=torch.float64)
    for _ in range(6):
        q = ik.solve(tgt, q).joints
    return q.numpy()


def place_arms(sim, q):
    sim.data.qpos[sim.index.qpos] = q
    sim.data.qvel[sim.index.qvel] = 0
    sim.data.ctrl[sim.index.ctrl] = q
    mujoco.mj_forward(sim.model, sim.data)


def held_block(sim):
    start = 0
    for name, size in FoldTowelSim.state_layout:
        if name == "held":
            return sim.state()[start : start + size]
        start += size
    raise KeyError("held")


def above(p, dz):
    return [float(p[0]), float(p[1]), float(p[2] + dz)]


# ---------------------------------------------------------------------- variants and model
def test_variants_disjoint_and_compile():
    seen, unseen = FoldTowelSim.variants("seen"), FoldTowelSim.variants("unseen")
    assert len(seen) >= 4 and len(unseen) >= 3
    assert not {v.id for v in seen} & {v.id for v in unseen}
    assert len({(v.params["width"], v.params["length"]) for v in seen + unseen}) > 3  # sizes really vary
    sim = FoldTowelSim()
    nq = sim.model.nq
    for v in seen + unseen:
        sim.reset(v, seed=v.id)
        assert sim.model.nq == nq  # fixed layout across variants, so states stay comparable
        s = sim.state()
        assert s.shape == (FoldTowelSim.state_dim(),) and np.isfinite(s).all()
        w, length = sim.cloth_size
        c = sim.corner_positions()
        assert abs(np.linalg.norm(c[NL] - c[NR]) - w) < 1e-6 and abs(np.linalg.norm(c[NL] - c[FL]) - length) < 1e-6
        assert sim.model.flex_edgedamping[0] == pytest.approx(v.params["edge_damping"])
    # compiled models are cached per compile key and copied, never shared between instances
    other = FoldTowelSim()
    assert other.model is not sim.model
    keys_ = {FoldTowelSim._compile_key(v) for v in seen + unseen}
    assert keys_ <= set(FoldTowelSim._MODEL_CACHE)
    with pytest.raises(ValueError):
        FoldTowelSim.variants("train")


def test_reset_pose_is_seeded():
    sim = FoldTowelSim()
    v = FoldTowelSim.variants("seen")[0]
    sim.reset(v, seed=5)
    a = sim.vertex_positions()
    sim.reset(v, seed=6)
    b = sim.vertex_positions()
    sim.reset(v, seed=5)
    assert np.array_equal(a, sim.vertex_positions())
    assert 1e-4 < np.abs(a - b).max() < 0.05
    assert (a[:, 2] > 0).all() and not sim.is_failure() and not sim.is_success()


# ---------------------------------------------------------------------- grasp
def test_attach_only_when_closed_near_corner_and_release_on_open(ik, cam):
    sim = FoldTowelSim()
    sim.reset(FoldTowelSim.variants("seen")[0], seed=1)
    c = sim.corner_positions()
    # open near the corners: nothing happens
    q = joints_for(ik, cam, above(c[NL], 0.01), above(c[NR], 0.01))
    place_arms(sim, q)
    for _ in range(3):
        sim.step(q)
    assert (sim.held == -1).all() and not sim.data.eq_active[sim._eq.ravel()].any()

    # the right gripper closes 3 cm away from its corner: no grasp, and moving onto the corner
    # while still closed grasps nothing either (it must open again first)
    far_r = c[NR] + np.array([0.0, 0.03, 0.01])
    q_miss = joints_for(ik, cam, above(c[NL], 0.01), far_r, grip=(1.0, 0.0), start=q)
    for _ in range(4):
        sim.step(q_miss)
    assert sim.held[1] == -1
    q_slide = joints_for(ik, cam, above(c[NL], 0.01), above(c[NR], 0.01), grip=(1.0, 0.0), start=q_miss)
    for _ in range(6):
        sim.step(q_slide)
    assert sim.held[1] == -1

    # the left gripper closes on its corner: attached, and the corner follows the tool up
    q_close = joints_for(ik, cam, above(c[NL], 0.01), above(c[NR], 0.01), grip=(0.0, 0.0), start=q_slide)
    for _ in range(4):
        sim.step(q_close)
    assert sim.held[0] == NL and sim.held[1] == -1
    assert sim.data.eq_active[sim._eq[0, NL]] and held_block(sim).tolist() == [1.0 + NL, 0.0]
    q_up = joints_for(ik, cam, above(c[NL], 0.06), above(c[NR], 0.01), grip=(0.0, 0.0), start=q_close)
    for _ in range(20):
        sim.step(q_up)
    lifted = sim.corner_positions()[NL]
    assert lifted[2] > 0.035
    tool = sim.data.site_xpos[sim._tool[0]]
    assert np.linalg.norm(lifted[:2] - tool[:2]) < CAPTURE_RADIUS_XY + 0.005

    # opening releases it and it falls back to the table
    q_open = q_up.copy()
    q_open[5] = HOME_JOINTS[5]
    for _ in range(20):
        sim.step(q_open)
    assert sim.held[0] == -1 and not sim.data.eq_active[sim._eq[0, NL]]
    assert sim.corner_positions()[NL, 2] < 0.01
    assert not sim.unstable


# ---------------------------------------------------------------------- exact save / restore
def _scripted_commands(ik, cam, sim):
    """50 commands: both arms go to their corners, close (attach in the first 20 steps), lift;
    the left arm opens in the recorded window (a release), the right arm stays attached."""
    c = sim.corner_positions()
    q0 = joints_for(ik, cam, above(c[NL], 0.01), above(c[NR], 0.01))
    q_closed = q0.copy()
    q_closed[[5, 11]] = 0.0
    q_up = joints_for(ik, cam, above(c[NL], 0.05), above(c[NR], 0.05), grip=(0.0, 0.0), start=q0)
    q_open = q_up.copy()
    q_open[5] = HOME_JOINTS[5]
    cmds = [q_closed] * 8 + [q_closed + (q_up - q_closed) * k / 20 for k in range(1, 21)] + [q_up] * 6 + [q_open] * 16
    return q0, cmds


def test_get_set_state_continues_bit_for_bit_with_attached_corner(ik, cam):
    sim = FoldTowelSim()
    sim.reset(FoldTowelSim.variants("seen")[3], seed=2)
    q0, cmds = _scripted_commands(ik, cam, sim)
    place_arms(sim, q0)
    for cmd in cmds[:20]:
        sim.step(cmd)
    assert (sim.held == [NL, NR]).all()  # both corners attached before the save
    saved = sim.get_state()
    rec_states, rec_obs, rec_held = [], [], []
    for cmd in cmds[20:]:
        sim.step(cmd)
        rec_states.append(sim.get_state())
        rec_obs.append(sim.state())
        rec_held.append(sim.held.copy())
    assert rec_held[-1].tolist() == [-1, NR]  # the left arm released inside the window

    # restore into the same sim (after it moved on) and into a fresh sim on another variant
    fresh = FoldTowelSim()
    fresh.reset(FoldTowelSim.variants("seen")[0], seed=9)  # different size: set_state recompiles
    for target in (sim, fresh):
        target.set_state(saved)
        assert np.array_equal(target.get_state(), saved)
        for k, cmd in enumerate(cmds[20:]):
            target.step(cmd)
            np.testing.assert_allclose(target.get_state(), rec_states[k], rtol=0, atol=1e-9)
            np.testing.assert_allclose(target.state(), rec_obs[k], rtol=0, atol=1e-9)
            assert np.array_equal(target.held, rec_held[k])


# ---------------------------------------------------------------------- success geometry
def _set_vertex(sim, v, pos):
    adr = sim._vert_qadr[v]
    sim.data.qpos[adr : adr + 3] = np.asarray(pos) - sim._rest[v]


def test_success_geometry_hand_placed():
    sim = FoldTowelSim()
    sim.reset(FoldTowelSim.variants("seen")[1], seed=3)
    assert not sim.is_success() and not sim.is_failure()  # flat, unfolded
    c = sim.corner_positions()
    corners = sim._corners
    # near corners laid onto the far corners (within 1 cm), grippers open: success
    _set_vertex(sim, corners[NL], c[FL] + [0.01, 0.0, 0.0])
    _set_vertex(sim, corners[NR], c[FR] + [0.0, -0.01, 0.0])
    mujoco.mj_forward(sim.model, sim.data)
    assert sim.is_success()
    # ... but not while a corner is still held
    sim.held[0] = NL
    assert not sim.is_success()
    sim.held[0] = -1
    # one corner 5 cm short of its target: not folded
    _set_vertex(sim, corners[NR], c[FR] + [0.0, -0.05, 0.0])
    assert not sim.is_success()
    # back on target but hanging 4 cm above it: not resting
    _set_vertex(sim, corners[NR], c[FR] + [0.0, 0.0, 0.04])
    assert not sim.is_success()
    _set_vertex(sim, corners[NR], c[FR])
    assert sim.is_success()
    # a vertex off the table edge: failure, and no success
    _set_vertex(sim, 27, [0.6, -0.18, 0.002])
    assert sim.is_failure() and not sim.is_success()
    _set_vertex(sim, 27, [0.0, -0.18, -0.05])  # through the table
    assert sim.is_failure()


# ---------------------------------------------------------------------- scripted policy
def _obs(sims, kin):
    j = torch.tensor(np.stack([s.joints() for s in sims]))
    st = torch.tensor(np.stack([s.state() for s in sims]), dtype=torch.float32)
    return TensorDict({keys.OBS: {"state": st, "pose": kin.fk(j).float(), "joints": j.float()}}, batch_size=[len(sims)]), j


def test_scripted_chunks_shape_and_both_arms(ik):
    assert SCRIPTED["fold_towel"] is ScriptedFoldTowel
    sims = [FoldTowelSim() for _ in range(2)]
    for i, s in enumerate(sims):
        s.reset(FoldTowelSim.variants("seen")[i], seed=i)
    obs, _ = _obs(sims, ik.kin)
    chunks = ScriptedFoldTowel(noise=1.0, seed=0).sample(obs, 5)
    assert chunks.shape == (2, 5, 16, 16) and chunks.dtype == torch.float32 and torch.isfinite(chunks).all()
    for arm in range(2):
        q = chunks[..., 8 * arm + 3 : 8 * arm + 7]
        assert torch.allclose(q.norm(dim=-1), torch.ones(()), atol=1e-5)
        moved = (chunks[..., -1, 8 * arm : 8 * arm + 3] - obs[keys.POSE][:, None, 8 * arm : 8 * arm + 3]).norm(dim=-1)
        assert (moved > 0.02).all()  # both arms head for their corners
    assert chunks[:, 1:].std(1).max() > 1e-3  # samples differ
    zero = ScriptedFoldTowel(noise=0.0, seed=0).sample(obs, 3)
    assert torch.allclose(zero[:, 0], zero[:, 2])


def test_scripted_noise0_folds(ik):
    sims = [FoldTowelSim() for _ in range(2)]
    seen = FoldTowelSim.variants("seen")
    for i, s in enumerate(sims):
        s.reset(seen[2 * i], seed=10 + i)
    pol = ScriptedFoldTowel(noise=0.0, seed=0)
    done = [False, False]
    success = [False, False]
    for t in range(110):
        obs, j = _obs(sims, ik.kin)
        if t % 8 == 0:
            chunk = pol.sample(obs, 1)[:, 0]
        cmd = ik.solve(chunk[:, t % 8], j).joints.numpy()
        for i, s in enumerate(sims):
            if not done[i]:
                _, term, trunc, succ = s.step(cmd[i])
                success[i] |= succ
                done[i] = term or trunc
        if all(done):
            break
    assert all(success), [(s.t, s.held, s.corner_positions().round(3)) for s in sims]
    assert not any(s.unstable for s in sims)
