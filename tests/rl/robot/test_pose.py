"""rl/robot/pose.py: quaternion maths, the camera frame and sign continuity."""

import math

import mujoco
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rl.robot import model as robot_model
from rl.robot.pose import (
    camera_frame,
    camera_to_world_position,
    make_continuous,
    make_pose_continuous,
    matrix_log,
    matrix_to_quat,
    quat_angle,
    quat_log,
    quat_mul,
    quat_to_matrix,
    tool_down_rotation,
    world_pose_to_camera,
)

SETTINGS = settings(max_examples=150, deadline=None)


def unit(v) -> torch.Tensor:
    v = torch.as_tensor(v, dtype=torch.float64)
    return v / v.norm(dim=-1, keepdim=True)


def axis_angle_quat(axis, angle) -> torch.Tensor:
    axis = unit(axis)
    return torch.cat([torch.tensor([math.cos(angle / 2)], dtype=torch.float64), math.sin(angle / 2) * axis])


def random_quats(*shape, seed=0) -> torch.Tensor:
    return unit(torch.randn(*shape, 4, generator=torch.Generator().manual_seed(seed), dtype=torch.float64))


coord = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.tuples(coord, coord, coord).filter(lambda v: sum(x * x for x in v) > 1e-4)
generic = st.tuples(coord, coord, coord, coord).filter(lambda v: sum(x * x for x in v) > 1e-4).map(unit)
# half turns and rotations within 1e-6 rad of one (w ~ 0), the identity and near-identities (w ~ 1)
near_half_turn = st.builds(lambda ax, eps: axis_angle_quat(ax, math.pi - eps), vec3, st.floats(-1e-6, 1e-6))
near_identity = st.builds(lambda ax, eps: axis_angle_quat(ax, eps), vec3, st.floats(-1e-6, 1e-6))
axis_half_turns = st.sampled_from([unit(v) for v in ([0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 1, 1, 0], [1, 0, 0, 0])])
rotations = st.one_of(generic, near_half_turn, near_identity, axis_half_turns)


def same_rotation(a: torch.Tensor, b: torch.Tensor, atol=1e-12) -> bool:
    return bool(torch.minimum((a - b).abs().max(), (a + b).abs().max()) <= atol)


@SETTINGS
@given(rotations)
def test_matrix_quat_round_trip(q):
    r = quat_to_matrix(q)
    torch.testing.assert_close(r @ r.T, torch.eye(3, dtype=torch.float64), rtol=0, atol=1e-12)
    assert torch.det(r) == pytest.approx(1.0, abs=1e-12)
    back = matrix_to_quat(r)
    assert back[0] >= 0
    assert back.norm() == pytest.approx(1.0, abs=1e-12)
    assert same_rotation(back, q)
    torch.testing.assert_close(quat_to_matrix(back), r, rtol=0, atol=1e-12)


@SETTINGS
@given(rotations)
def test_quat_conversions_agree_with_mujoco(q):
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, q.numpy())
    np.testing.assert_allclose(quat_to_matrix(q).numpy().ravel(), r, atol=1e-12)
    mq = np.zeros(4)
    mujoco.mju_mat2Quat(mq, r)
    assert same_rotation(matrix_to_quat(torch.as_tensor(r.reshape(3, 3))), torch.as_tensor(mq))


def test_matrix_to_quat_is_batched_and_w_nonnegative():
    q = random_quats(5, 7, seed=1)
    back = matrix_to_quat(quat_to_matrix(q))
    assert back.shape == (5, 7, 4) and (back[..., 0] >= 0).all()
    torch.testing.assert_close(back, torch.where(q[..., :1] < 0, -q, q), rtol=0, atol=1e-12)


def test_quat_mul_is_mujocos_hamilton_product():
    a, b = random_quats(2, seed=2)
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, a.numpy(), b.numpy())
    np.testing.assert_allclose(quat_mul(a, b).numpy(), out, atol=1e-15)
    torch.testing.assert_close(quat_to_matrix(quat_mul(a, b)), quat_to_matrix(a) @ quat_to_matrix(b))


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.7, 2.0, math.pi])
def test_quat_angle_of_a_known_rotation(angle):
    axis = [0.3, -0.5, 0.8]
    base = random_quats(seed=3)
    rotated = quat_mul(base, axis_angle_quat(axis, angle))
    assert float(quat_angle(base, rotated)) == pytest.approx(angle, rel=1e-9, abs=1e-15)
    assert float(quat_angle(base, -rotated)) == pytest.approx(angle, rel=1e-9, abs=1e-15)  # sign-blind
    assert float(quat_angle(rotated, base)) == pytest.approx(angle, rel=1e-9, abs=1e-15)


def test_quat_angle_wraps_to_at_most_pi():
    a = axis_angle_quat([0, 0, 1], 0.0)
    b = axis_angle_quat([0, 0, 1], 1.5 * math.pi)  # 270 deg one way is 90 deg the other
    assert float(quat_angle(a, b)) == pytest.approx(0.5 * math.pi, abs=1e-12)


@SETTINGS
@given(vec3, st.floats(0.0, math.pi), st.booleans())
def test_quat_log_is_axis_times_angle(axis, angle, flip):
    q = axis_angle_quat(axis, angle)
    rotvec = quat_log(-q if flip else q)
    assert float(rotvec.norm()) == pytest.approx(angle, abs=1e-12)
    if 1e-6 < angle < math.pi - 1e-6:  # at pi the axis sign is a matter of convention
        torch.testing.assert_close(rotvec, angle * unit(axis), rtol=0, atol=1e-12)


def test_quat_log_norm_equals_quat_angle_to_identity():
    q = random_quats(100, seed=4)
    identity = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    torch.testing.assert_close(quat_log(q).norm(dim=-1), quat_angle(identity, q), rtol=0, atol=1e-12)
    assert (quat_log(identity) == 0).all()


def rotvec_to_matrix(v: torch.Tensor) -> torch.Tensor:
    """Rotation vector to matrix via the matrix exponential of its skew matrix (independent of pose.py)."""
    k = torch.zeros(3, 3, dtype=torch.float64)
    k[0, 1], k[0, 2], k[1, 2] = -v[2], v[1], -v[0]
    return torch.linalg.matrix_exp(k - k.T)


@SETTINGS
@given(st.one_of(rotations, st.builds(lambda ax, t: axis_angle_quat(ax, t), vec3, st.floats(2.4, 2.8))))
def test_matrix_log_is_the_rotation_vector(q):
    r = quat_to_matrix(q)
    rotvec = matrix_log(r)
    identity = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    assert float(rotvec.norm()) == pytest.approx(float(quat_angle(identity, q)), abs=1e-9)
    torch.testing.assert_close(rotvec_to_matrix(rotvec), r, rtol=0, atol=1e-9)


def test_matrix_log_matches_quat_log_in_a_batch():
    q = random_quats(50, 3, seed=17)
    torch.testing.assert_close(matrix_log(quat_to_matrix(q)), quat_log(q), rtol=0, atol=1e-9)


# ---------------------------------------------------------------- sign continuity


def random_flips(q: torch.Tensor, seed: int) -> torch.Tensor:
    signs = torch.randint(0, 2, q.shape[:-1], generator=torch.Generator().manual_seed(seed)) * 2 - 1
    return q * signs[..., None]


def smooth_sequence(batch=4, steps=20, seed=5) -> torch.Tensor:
    """``[batch, steps, 4]`` small rotations applied one after another: sign-continuous."""
    start, steps_q = (
        random_quats(batch, 1, seed=seed),
        unit(random_quats(batch, steps - 1, seed=seed + 1) * 0.05 + torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)),
    )
    seq = [start[:, 0]]
    for t in range(steps - 1):
        seq.append(quat_mul(seq[-1], steps_q[:, t]))
    return torch.stack(seq, 1)


def consecutive_dots(q: torch.Tensor, dim=-2) -> torch.Tensor:
    q = q.movedim(dim, 0)
    return (q[1:] * q[:-1]).sum(-1)


def test_make_continuous_flips_signs_to_nonnegative_dots():
    smooth = smooth_sequence()
    scrambled = random_flips(smooth, seed=6)
    assert (consecutive_dots(scrambled) < 0).any()  # the test has something to fix
    before = scrambled.clone()
    fixed = make_continuous(scrambled)
    torch.testing.assert_close(scrambled, before, rtol=0, atol=0)  # input untouched
    assert (consecutive_dots(fixed) >= 0).all()
    torch.testing.assert_close(fixed.abs(), scrambled.abs(), rtol=0, atol=0)  # only signs change
    torch.testing.assert_close(fixed[:, 0], scrambled[:, 0], rtol=0, atol=0)  # first kept without reference
    torch.testing.assert_close(fixed, smooth * torch.sign((smooth[:, :1] * scrambled[:, :1]).sum(-1, keepdim=True)))


def test_make_continuous_on_unrelated_rotations():
    quats = random_quats(6, 40, seed=16)  # consecutive dot products spread over [-1, 1]
    fixed = make_continuous(quats)
    assert (consecutive_dots(fixed) >= 0).all()
    signs = (fixed * quats).sum(-1)
    torch.testing.assert_close(signs.abs(), torch.ones(6, 40, dtype=torch.float64))
    torch.testing.assert_close(fixed, quats * signs[..., None], rtol=0, atol=1e-15)


def test_make_continuous_leaves_a_continuous_sequence_unchanged():
    smooth = smooth_sequence(seed=7)
    assert (consecutive_dots(smooth) >= 0).all()
    torch.testing.assert_close(make_continuous(smooth), smooth, rtol=0, atol=0)


def test_make_continuous_with_reference_aligns_the_first_element():
    smooth = smooth_sequence(seed=8)
    reference = -smooth[:, 0] * torch.tensor([1.0, -1.0, 1.0, -1.0])[:, None]  # opposite for rows 0, 2
    fixed = make_continuous(smooth, reference=reference)
    assert ((fixed[:, 0] * reference).sum(-1) >= 0).all()
    assert (consecutive_dots(fixed) >= 0).all()
    torch.testing.assert_close(fixed[[0, 2]], -smooth[[0, 2]], rtol=0, atol=0)
    torch.testing.assert_close(fixed[[1, 3]], smooth[[1, 3]], rtol=0, atol=0)


def test_make_continuous_on_another_time_axis():
    scrambled = random_flips(smooth_sequence(seed=9), seed=10)  # [B, T, 4]
    by_time_first = make_continuous(scrambled.transpose(0, 1), dim=0)
    torch.testing.assert_close(by_time_first.transpose(0, 1), make_continuous(scrambled), rtol=0, atol=0)


def test_make_pose_continuous_on_b_t_16():
    b, t = 3, 12
    left, right = smooth_sequence(b, t, seed=11), smooth_sequence(b, t, seed=12)
    g = torch.Generator().manual_seed(13)
    poses = torch.cat(
        [
            torch.rand(b, t, 3, generator=g, dtype=torch.float64),
            random_flips(left, 14),
            torch.rand(b, t, 4, generator=g, dtype=torch.float64),
            random_flips(right, 15),
            torch.rand(b, t, 1, generator=g, dtype=torch.float64),
        ],
        -1,
    )
    assert poses.shape == (b, t, 16)
    reference = -poses[:, 0]
    for ref in (None, reference):
        fixed = make_pose_continuous(poses, reference=ref)
        assert fixed.shape == poses.shape
        keep = [0, 1, 2, 7, 8, 9, 10, 15]
        torch.testing.assert_close(fixed[..., keep], poses[..., keep], rtol=0, atol=0)
        for quat in (slice(3, 7), slice(11, 15)):
            assert (consecutive_dots(fixed[..., quat]) >= 0).all()
            torch.testing.assert_close(fixed[..., quat].abs(), poses[..., quat].abs(), rtol=0, atol=0)
            if ref is not None:
                assert ((fixed[:, 0, quat] * ref[:, quat]).sum(-1) >= 0).all()
    torch.testing.assert_close(make_pose_continuous(poses, dim=1), make_pose_continuous(poses), rtol=0, atol=0)


# ---------------------------------------------------------------- camera frame


def test_camera_frame_is_mujocos_camera_turned_half_a_turn_about_x(mj_model):
    r_wp, origin = camera_frame(mj_model, "top")
    data = mujoco.MjData(mj_model)
    mujoco.mj_forward(mj_model, data)
    np.testing.assert_allclose(origin, data.cam_xpos[0], atol=1e-15)
    mj = data.cam_xmat[0].reshape(3, 3)
    np.testing.assert_allclose(r_wp, np.stack([mj[:, 0], -mj[:, 1], -mj[:, 2]], 1), atol=1e-15)
    np.testing.assert_allclose(r_wp.T @ r_wp, np.eye(3), atol=1e-15)
    assert np.linalg.det(r_wp) == pytest.approx(1.0)
    assert camera_frame(mj_model, 0)[0] == pytest.approx(r_wp)


def test_camera_frame_rejects_a_missing_or_moving_camera():
    model = robot_model.load_model(
        '<worldbody><body name="cart"><freejoint/><geom size=".02"/><camera name="onboard"/></body></worldbody>'
    )
    with pytest.raises(ValueError, match="not in model"):
        camera_frame(model, "nope")
    with pytest.raises(ValueError, match="world body"):
        camera_frame(model, "onboard")


def test_tool_down_rotation_points_the_approach_axis_down():
    yaw = torch.tensor([0.0, 0.4, -2.5, math.pi], dtype=torch.float64)
    r = tool_down_rotation(yaw)
    assert r.shape == (4, 3, 3)
    torch.testing.assert_close(r @ r.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(4, 3, 3))
    torch.testing.assert_close(torch.det(r), torch.ones(4, dtype=torch.float64))
    torch.testing.assert_close(r[..., 1], torch.tensor([0, 0, -1.0], dtype=torch.float64).expand(4, 3))
    torch.testing.assert_close(r[..., 0], torch.stack([yaw.cos(), yaw.sin(), torch.zeros(4, dtype=torch.float64)], -1))
    assert tool_down_rotation(0.3).shape == (3, 3)


def test_world_pose_to_camera_agrees_with_fk_and_inverts(mj_model, index, kin):
    r_wc, o_wc = camera_frame(mj_model)
    data = mujoco.MjData(mj_model)
    data.qpos[index.qpos] = robot_model.HOME_JOINTS
    mujoco.mj_kinematics(mj_model, data)
    sites = index.tool_sites
    pos_w = torch.as_tensor(data.site_xpos[sites])
    rot_w = torch.as_tensor(data.site_xmat[sites].reshape(2, 3, 3))
    pos_c, quat_c = world_pose_to_camera(r_wc, o_wc, pos_w, rot_w)
    fk = kin.fk(torch.as_tensor(robot_model.HOME_JOINTS)).reshape(2, 8)
    torch.testing.assert_close(pos_c, fk[:, :3], rtol=0, atol=1e-12)
    torch.testing.assert_close(quat_c, fk[:, 3:7], rtol=0, atol=1e-12)
    torch.testing.assert_close(camera_to_world_position(r_wc, o_wc, pos_c), pos_w, rtol=0, atol=1e-12)
