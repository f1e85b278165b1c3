"""rl/robot/dik.py: batched differential IK against real FK, reachable and unreachable targets."""

import math

import mujoco
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rl.robot.dik import DIKConfig, DifferentialIK
from rl.robot.kinematics import DualArmKinematics
from rl.robot.pose import camera_frame, quat_angle

from ._util import perturbed_model, random_joints

ARM_COLS = [*range(5), *range(6, 11)]


def perturbed_pairs(kin, n, seed, max_delta=0.1):
    """Current joints ``q`` within limits and commands ``a = clip(q + d)``, ``|d| <= max_delta``."""
    q = random_joints(kin, n, seed)
    d = (torch.rand(n, 12, generator=torch.Generator().manual_seed(seed + 1), dtype=torch.float64) * 2 - 1) * max_delta
    return q, torch.clamp(q + d, kin.lower, kin.upper)


def assert_valid(kin, result, shape):
    assert result.joints.shape == (*shape, 12)
    assert result.position_error.shape == result.orientation_error.shape == (*shape, 2)
    assert torch.isfinite(result.joints).all()
    assert (result.joints >= kin.lower).all() and (result.joints <= kin.upper).all()


def actual_errors(kin, target, joints):
    """Per-arm position (m) and orientation (rad) error of FK(joints) against the target."""
    pose = kin.fk(joints).reshape(*joints.shape[:-1], 2, 8)
    tgt = target.reshape(*target.shape[:-1], 2, 8)
    quat = tgt[..., 3:7] / tgt[..., 3:7].norm(dim=-1, keepdim=True)
    return (pose[..., :3] - tgt[..., :3]).norm(dim=-1), quat_angle(quat, pose[..., 3:7])


# ---------------------------------------------------------------- reachable targets


def test_round_trip_of_nearby_commands_is_tight(kin, ik):
    q, a = perturbed_pairs(kin, 400, seed=0)
    target = kin.fk(a)
    result = ik.solve(target, q)
    assert_valid(kin, result, (400,))
    pos_err, rot_err = actual_errors(kin, target, result.joints)
    assert pos_err.median() < 1e-6 and torch.quantile(pos_err, 0.99) < 1e-4
    assert torch.rad2deg(rot_err).median() < 1e-4 and torch.quantile(torch.rad2deg(rot_err), 0.99) < 0.05
    # it finds the nearby solution (warm start), not another branch, and the gripper exactly
    assert (result.joints - a)[:, ARM_COLS].abs().max(-1).values.median() < 1e-6
    torch.testing.assert_close(result.joints[:, [5, 11]], a[:, [5, 11]], rtol=0, atol=1e-12)
    # the reported residual is the real one
    torch.testing.assert_close(result.position_error, pos_err, rtol=0, atol=1e-12)
    torch.testing.assert_close(result.orientation_error, rot_err, rtol=0, atol=1e-9)


def test_round_trip_on_arms_that_are_not_mirror_images():
    kin = DualArmKinematics(perturbed_model())
    assert not kin.arms_share_chain  # each arm solved on its own chain
    q, a = perturbed_pairs(kin, 200, seed=16)
    target = kin.fk(a)
    result = DifferentialIK(kin).solve(target, q)
    assert_valid(kin, result, (200,))
    pos_err, rot_err = actual_errors(kin, target, result.joints)
    assert pos_err.median() < 1e-6 and torch.rad2deg(rot_err).median() < 1e-4
    torch.testing.assert_close(result.position_error, pos_err, rtol=0, atol=1e-12)


def test_target_at_the_current_pose_returns_the_current_joints(kin, ik):
    q = random_joints(kin, 200, seed=1)
    result = ik.solve(kin.fk(q), q)
    torch.testing.assert_close(result.joints, q, rtol=0, atol=1e-12)
    assert result.position_error.max() < 1e-12 and result.orientation_error.max() < 1e-7


def test_float32_target_gives_float32_commands(kin, ik):
    q, a = perturbed_pairs(kin, 20, seed=2)
    result = ik.solve(kin.fk(a).float(), q.float())
    assert result.joints.dtype == result.position_error.dtype == torch.float32
    assert result.position_error.max() < 1e-4  # float32 targets carry ~1e-7 m of rounding


def test_non_unit_quaternion_is_normalised(kin, ik):
    q, a = perturbed_pairs(kin, 30, seed=3)
    target = kin.fk(a)
    scaled = target.clone()
    scaled[:, 3:7] *= 3.7
    scaled[:, 11:15] *= 0.2
    unit, other = ik.solve(target, q), ik.solve(scaled, q)
    torch.testing.assert_close(other.joints, unit.joints, rtol=0, atol=1e-10)
    torch.testing.assert_close(other.orientation_error, unit.orientation_error, rtol=0, atol=1e-9)


def test_huge_quaternion_is_normalised_without_overflow(kin, ik):
    # |q|^2 overflows float64 for entries above ~1e154; the quaternion is still a valid rotation
    q, a = perturbed_pairs(kin, 5, seed=15)
    target = kin.fk(a)
    huge = target.clone()
    huge[:, 3:7] *= 1e200
    unit, other = ik.solve(target, q), ik.solve(huge, q)
    torch.testing.assert_close(other.joints, unit.joints, rtol=0, atol=1e-10)
    torch.testing.assert_close(other.orientation_error, unit.orientation_error, rtol=0, atol=1e-9)


def test_leading_shapes_broadcast(kin, ik):
    q = random_joints(kin, 4, seed=4)  # [4, 12]
    target = kin.fk(perturbed_pairs(kin, 3, seed=5)[1])[:, None]  # [3, 1, 16]
    result = ik.solve(target, q)
    assert_valid(kin, result, (3, 4))
    assert result.nonfinite.shape == (3, 4) and not result.nonfinite.any()
    flat = ik.solve(target.expand(3, 4, 16).reshape(12, 16), q.expand(3, 4, 12).reshape(12, 12))
    torch.testing.assert_close(result.joints, flat.joints.reshape(3, 4, 12), rtol=0, atol=1e-12)
    assert ik.solve(target[0, 0], q).joints.shape == (4, 12)  # one target, many current states
    assert ik.solve(target[0, 0], q[0]).joints.shape == (12,)  # no batch at all


def test_gripper_opening_is_clipped_to_the_joint_range(kin, ik):
    q = random_joints(kin, 3, seed=6)
    target = kin.fk(q)
    target[:, 7] = torch.tensor([-1.0, 0.5, 7.0], dtype=torch.float64)
    joints = ik.solve(target, q).joints[:, 5]
    lo, hi = float(kin.gripper_lower[0]), float(kin.gripper_upper[0])
    torch.testing.assert_close(joints, torch.tensor([lo, (lo + hi) / 2, hi], dtype=torch.float64))


# ---------------------------------------------------------------- any finite target


# Positions in [-0.6,0.6]x[-0.6,0.6]x[0.2,1.3] (camera frame), any non-zero quaternion, any g.
finite = dict(allow_nan=False, allow_infinity=False)
position = st.tuples(st.floats(-0.6, 0.6, **finite), st.floats(-0.6, 0.6, **finite), st.floats(0.2, 1.3, **finite))
quaternion = st.tuples(*[st.floats(-3.0, 3.0, **finite)] * 4).filter(lambda v: math.sqrt(sum(x * x for x in v)) > 1e-3)
opening = st.floats(-5.0, 5.0, **finite)
arm_target = st.tuples(position, quaternion, opening).map(lambda t: [*t[0], *t[1], t[2]])
targets = st.lists(st.tuples(arm_target, arm_target).map(lambda lr: lr[0] + lr[1]), min_size=1, max_size=4)
currents = st.lists(st.floats(0.0, 1.0, **finite), min_size=12, max_size=12)


@settings(max_examples=20, deadline=None)
@given(targets, currents)
def test_any_finite_target_gives_limit_respecting_finite_commands(kin, ik, rows, current):
    target = torch.tensor(rows, dtype=torch.float64)
    q = kin.lower + (kin.upper - kin.lower) * torch.tensor(current, dtype=torch.float64)
    result = ik.solve(target, q)
    assert_valid(kin, result, (len(rows),))
    assert torch.isfinite(result.position_error).all() and torch.isfinite(result.orientation_error).all()
    assert not result.nonfinite.any()
    pos_err, rot_err = actual_errors(kin, target, result.joints)
    torch.testing.assert_close(result.position_error, pos_err, rtol=0, atol=1e-12)
    torch.testing.assert_close(result.orientation_error, rot_err, rtol=0, atol=1e-9)


@settings(max_examples=10, deadline=None)
@given(st.lists(st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False), min_size=12, max_size=12))
def test_current_joints_outside_the_limits_are_clipped_first(kin, ik, current):
    q = torch.tensor(current, dtype=torch.float64)
    result = ik.solve(kin.fk(torch.zeros(12, dtype=torch.float64)), q)
    assert_valid(kin, result, ())


def test_many_random_box_targets_at_once(kin, ik):
    g = torch.Generator().manual_seed(7)
    n = 300
    lo, hi = torch.tensor([-0.6, -0.6, 0.2]), torch.tensor([0.6, 0.6, 1.3])
    pos = lo + (hi - lo) * torch.rand(n, 2, 3, generator=g, dtype=torch.float64)
    quat = torch.randn(n, 2, 4, generator=g, dtype=torch.float64) * torch.rand(n, 2, 1, generator=g) * 5
    grip = torch.rand(n, 2, 1, generator=g, dtype=torch.float64) * 6 - 3
    target = torch.cat([pos, quat, grip], -1).reshape(n, 16)
    result = ik.solve(target, random_joints(kin, n, seed=8))
    assert_valid(kin, result, (n,))
    assert torch.isfinite(result.position_error).all() and torch.isfinite(result.orientation_error).all()
    assert result.position_error.max() < 2.0 and result.orientation_error.max() <= math.pi + 1e-9


# ---------------------------------------------------------------- unreachable targets


def shoulder_reach(model, kin, arm):
    """Shoulder-lift anchor (camera frame), the arm's reach, and the straight arm's joints.

    The pan axis passes through the shoulder-lift anchor, so (triangle inequality) every tool
    position lies within ``reach`` = the summed lengths of the links from that anchor to the
    tool: a target ``reach + gap`` away from it is ``gap`` from the workspace.
    """
    name = ("left", "right")[arm]
    r_wp, o_wp = camera_frame(model)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    chain = [data.joint(f"{name}_{j}").xanchor.copy() for j in ("shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll")]
    chain.append(data.site(f"{name}_tool").xpos.copy())
    reach = sum(np.linalg.norm(b - a) for a, b in zip(chain[:-1], chain[1:]))
    pan = data.joint(f"{name}_shoulder_pan")
    assert np.linalg.norm(np.cross(pan.xaxis, chain[0] - pan.xanchor)) < 1e-12  # the premise above
    straight = torch.zeros(12, dtype=torch.float64)
    straight[6 * arm + 2] = math.pi / 2  # elbow: the forearm in line with the upper arm
    tool = kin.fk(straight)[8 * arm : 8 * arm + 3]
    anchor = torch.as_tensor(r_wp.T @ (chain[0] - o_wp))
    assert float((tool - anchor).norm()) == pytest.approx(reach, abs=1e-9)  # the straight arm reaches it
    return anchor, reach, straight


@pytest.mark.parametrize("gap", [0.3, 1.0])
def test_unreachable_target_gives_best_reachable_command(mj_model, kin, ik, gap):
    target = torch.zeros(16, dtype=torch.float64)
    for arm in range(2):
        anchor, reach, straight = shoulder_reach(mj_model, kin, arm)
        pose = kin.fk(straight)[8 * arm : 8 * arm + 8]
        direction = (pose[:3] - anchor) / (pose[:3] - anchor).norm()
        target[8 * arm : 8 * arm + 8] = torch.cat([anchor + direction * (reach + gap), pose[3:]])
    q = random_joints(kin, 40, seed=9)
    result = ik.solve(target, q)
    assert_valid(kin, result, (40,))
    err = result.position_error
    assert (err >= gap - 1e-9).all()  # nothing reachable is closer than the gap
    assert (err.median(0).values - gap).abs().max() < 1e-3  # and DIK usually gets right to it
    home = ik.solve(target, torch.zeros(12, dtype=torch.float64))
    assert (home.position_error - gap).abs().max() < 1e-3
    # a reachable target near the current state has a far smaller residual
    q_near, a_near = perturbed_pairs(kin, 40, seed=10)
    reachable = ik.solve(kin.fk(a_near), q_near)
    assert reachable.position_error.median() < 1e-6 < gap - 1e-9 <= err.min()


# ---------------------------------------------------------------- bad input


def test_nonfinite_input_raises_by_default(kin, ik):
    q = random_joints(kin, 3, seed=11)
    for bad in (float("nan"), float("inf"), -float("inf")):
        target = kin.fk(q)
        target[1, 9] = bad
        with pytest.raises(ValueError, match="non-finite"):
            ik.solve(target, q)
        joints = q.clone()
        joints[2, 4] = bad
        with pytest.raises(ValueError, match="non-finite"):
            ik.solve(kin.fk(q), joints)


def test_nonfinite_input_holds_the_current_joints_with_hold(kin):
    hold = DifferentialIK(kin, DIKConfig(on_nonfinite="hold"))
    q, a = perturbed_pairs(kin, 4, seed=12)
    q[3, 0] = kin.upper[0] + 0.5  # held joints come back clipped
    target = kin.fk(a)
    target[1, 2] = float("nan")  # left position
    target[3, 12] = float("inf")  # right quaternion
    result = hold.solve(target, q)
    assert result.nonfinite.tolist() == [False, True, False, True]
    assert_valid(kin, result, (4,))
    held = torch.clamp(q, kin.lower, kin.upper)
    torch.testing.assert_close(result.joints[[1, 3]], held[[1, 3]], rtol=0, atol=0)
    assert torch.isinf(result.position_error[[1, 3]]).all() and torch.isinf(result.orientation_error[[1, 3]]).all()
    # the finite rows are solved as usual
    torch.testing.assert_close(result.joints[[0, 2]], DifferentialIK(kin).solve(target[[0, 2]], q[[0, 2]]).joints)
    assert result.position_error[[0, 2]].max() < 1e-5


def test_nonfinite_current_joints_are_held_with_hold(kin):
    hold = DifferentialIK(kin, DIKConfig(on_nonfinite="hold"))
    q = random_joints(kin, 2, seed=13)
    target = kin.fk(q)
    q[0, 7] = float("nan")
    result = hold.solve(target, q)
    assert result.nonfinite.tolist() == [True, False]
    assert torch.isfinite(result.joints).all()
    finite_cols = [c for c in range(12) if c != 7]
    torch.testing.assert_close(result.joints[0, finite_cols], q[0, finite_cols], rtol=0, atol=0)
    assert math.isinf(result.position_error[0, 0]) and result.position_error[1].max() < 1e-12


@pytest.mark.parametrize(
    ("target_shape", "joints_shape", "message"),
    [
        ((5, 15), (5, 12), r"\[\.\.\., 16\]"),
        ((5, 16), (5, 13), r"\[\.\.\., 12\]"),
        ((16, 5), (12, 5), r"\[\.\.\., 16\]"),
        ((3, 16), (4, 12), "do not broadcast"),
    ],
)
def test_wrong_shapes_raise_naming_the_expected_shape(ik, target_shape, joints_shape, message):
    target = torch.zeros(target_shape, dtype=torch.float64)
    with pytest.raises(ValueError, match=message):
        ik.solve(target, torch.zeros(joints_shape, dtype=torch.float64))


@pytest.mark.parametrize("column", [3, 11])
def test_zero_quaternion_raises(kin, ik, column):
    q = random_joints(kin, 2, seed=14)
    target = kin.fk(q)
    target[1, column : column + 4] = 0.0
    with pytest.raises(ValueError, match="zero norm"):
        ik.solve(target, q)


def test_invalid_config_raises():
    for bad in (
        dict(orientation_weight=-1.0),
        dict(iterations=0),
        dict(alphas=()),
        dict(damping=-1e-3),
        dict(on_nonfinite="ignore"),
    ):
        with pytest.raises(ValueError):
            DIKConfig(**bad)


def test_rows_are_solved_independently_of_the_batch(kin):
    """A row's command does not depend on which other rows share the call, bit for bit: the env
    solves only the slots it steps, and the stepped slots must not notice."""
    hold = DifferentialIK(kin, DIKConfig(on_nonfinite="hold"))
    q, a = perturbed_pairs(kin, 60, seed=17, max_delta=0.4)
    target = kin.fk(a)
    target[::7, 3:7] = torch.tensor([0.3, -0.5, 0.8, 0.1], dtype=torch.float64)  # some unreachable orientations
    full = hold.solve(target, q)
    for rows in ([0], [3, 4, 5], list(range(1, 60, 2))):
        part = hold.solve(target[rows], q[rows])
        assert torch.equal(part.joints, full.joints[rows])
        assert torch.equal(part.position_error, full.position_error[rows])
        assert torch.equal(part.orientation_error, full.orientation_error[rows])
