"""rl/robot/kinematics.py: batched FK and Jacobians against MuJoCo's own kinematics."""

import math
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest
import torch

from rl.robot import model as robot_model
from rl.robot.kinematics import DualArmKinematics
from rl.robot.pose import camera_frame

from ._util import mujoco_tool_poses, perturbed_model, random_joints


def assert_fk_matches_mujoco(model: mujoco.MjModel, n: int, seed: int):
    kin = DualArmKinematics(model)
    index = robot_model.RobotIndex.from_model(model)
    r_wp, o_wp = camera_frame(model)
    joints = random_joints(kin, n, seed)
    poses = kin.fk(joints).numpy()
    for q, pose in zip(joints.numpy(), poses):
        for arm, (pos_w, rot_w) in enumerate(mujoco_tool_poses(model, index, q)):
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, (r_wp.T @ rot_w).ravel())
            got = pose[8 * arm : 8 * arm + 8]
            np.testing.assert_allclose(got[:3], r_wp.T @ (pos_w - o_wp), atol=1e-6)
            sign = 1.0 if quat @ got[3:7] >= 0 else -1.0
            np.testing.assert_allclose(got[3:7], sign * quat, atol=1e-6)


def test_fk_equals_mujoco_site_poses(mj_model):
    assert_fk_matches_mujoco(mj_model, 300, seed=1)


def test_fk_equals_mujoco_on_a_chain_with_general_axes_offsets_and_tilted_camera():
    assert_fk_matches_mujoco(perturbed_model(), 100, seed=2)


def test_fk_on_a_task_model_equals_the_robot_alone(kin):
    task = robot_model.load_model('<worldbody><body name="cube"><freejoint/><geom size=".02"/></body></worldbody>')
    q = random_joints(kin, 20, seed=3)
    torch.testing.assert_close(DualArmKinematics(task).fk(q), kin.fk(q), rtol=0, atol=1e-12)


def test_fk_quaternions_are_unit_with_nonnegative_w(kin):
    quats = kin.fk(random_joints(kin, 2000, seed=4)).reshape(-1, 2, 8)[..., 3:7]
    torch.testing.assert_close(quats.norm(dim=-1), torch.ones(2000, 2, dtype=torch.float64))
    assert (quats[..., 0] >= 0).all()


@pytest.mark.parametrize("shape", [(), (7,), (3, 4)])
def test_fk_batches_over_any_leading_shape(kin, shape):
    q = random_joints(kin, math.prod(shape), seed=5).reshape(*shape, 12)
    pose = kin.fk(q)
    assert pose.shape == (*shape, 16)
    rows = torch.stack([kin.fk(row) for row in q.reshape(-1, 12)])
    torch.testing.assert_close(pose.reshape(-1, 16), rows, rtol=0, atol=1e-12)


def test_fk_float32_in_float32_out(kin):
    q = random_joints(kin, 50, seed=6)
    pose32 = kin.fk(q.float())
    assert pose32.dtype == torch.float32
    torch.testing.assert_close(pose32.double(), kin.fk(q.float().double()), rtol=0, atol=1e-6)


def test_fk_rejects_a_wrong_joint_shape(kin):
    with pytest.raises(ValueError, match=r"\[\.\.\., 12\]"):
        kin.fk(torch.zeros(3, 11))


def test_gripper_maps_its_range_onto_0_to_1_and_moves_no_tool(kin):
    q = random_joints(kin, 5, seed=7).repeat_interleave(3, 0)
    openings = torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64).repeat(5)
    for arm, col in enumerate((5, 11)):
        q[:, col] = kin.gripper_lower[arm] + openings * (kin.gripper_upper[arm] - kin.gripper_lower[arm])
    pose = kin.fk(q)
    torch.testing.assert_close(pose[:, 7], openings, rtol=0, atol=1e-12)
    torch.testing.assert_close(pose[:, 15], openings, rtol=0, atol=1e-12)
    tool = pose.reshape(5, 3, 16)[..., [*range(7), *range(8, 15)]]
    torch.testing.assert_close(tool, tool[:, :1].expand_as(tool), rtol=0, atol=0)  # same in all 3 openings
    # and back: g -> joint, clipped outside [0, 1]
    g = torch.tensor([[-0.5, 0.25], [0.75, 2.0]], dtype=torch.float64)
    joint = kin.gripper_to_joint(g)
    expect = kin.gripper_lower + g.clamp(0, 1) * (kin.gripper_upper - kin.gripper_lower)
    torch.testing.assert_close(joint, expect)
    assert joint[0, 0] == kin.gripper_lower[0] and joint[1, 1] == kin.gripper_upper[1]


# ---------------------------------------------------------------- camera frame, from MuJoCo's camera


def mujoco_projection(model, data, cam, points_w, width=640, height=480):
    """Pixel (column right, row down) and depth of world points, from MuJoCo's camera alone.

    MuJoCo cameras look along their own -z with y up; ``fovy`` is the vertical field of view.
    """
    c = (points_w - data.cam_xpos[cam]) @ data.cam_xmat[cam].reshape(3, 3)  # camera coordinates
    f = 0.5 * height / math.tan(math.radians(model.cam_fovy[cam]) / 2)
    depth = -c[:, 2]
    return np.stack([width / 2 + f * c[:, 0] / depth, height / 2 - f * c[:, 1] / depth], -1), depth, f


@pytest.mark.parametrize("tilted", [False, True])
def test_policy_frame_is_x_right_y_down_z_into_the_scene(mj_model, tilted):
    model = perturbed_model() if tilted else mj_model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    r_wp, o_wp = camera_frame(model)
    rng = np.random.default_rng(8)
    points = rng.uniform([-0.5, -0.4, -0.1], [0.5, 0.5, 0.9], size=(500, 3))  # table and above, below the camera
    pixel, depth, f = mujoco_projection(model, data, cam, points)
    policy = (points - o_wp) @ r_wp
    assert (depth > 0).all() and (policy[:, 2] > 0).all()
    np.testing.assert_allclose(policy[:, 2], depth, atol=1e-12)
    np.testing.assert_array_equal(np.sign(policy[:, 0]), np.sign(pixel[:, 0] - 320))  # right of centre: x > 0
    np.testing.assert_array_equal(np.sign(policy[:, 1]), np.sign(pixel[:, 1] - 240))  # below centre: y > 0
    # and exactly the pinhole camera of the policy frame (OpenCV convention)
    np.testing.assert_allclose(320 + f * policy[:, 0] / policy[:, 2], pixel[:, 0], atol=1e-9)
    np.testing.assert_allclose(240 + f * policy[:, 1] / policy[:, 2], pixel[:, 1], atol=1e-9)
    # a point behind the camera has negative depth
    behind = data.cam_xpos[cam] + data.cam_xmat[cam].reshape(3, 3)[:, 2] * 0.3  # along MuJoCo's +z
    assert ((behind - o_wp) @ r_wp)[2] < 0


def test_probe_sites_right_and_below_image_centre(mj_model, kin):
    # 0.8 m under the camera, offset along world +x and world -y (image right and image down for
    # this top camera, as the MJCF says); MuJoCo's projection confirms it, then the policy frame
    cx, cy, cz = mj_model.cam_pos[0]
    model = robot_model.load_model(
        f'<worldbody><site name="right" pos="{cx + 0.2} {cy} {cz - 0.8}"/>'
        f'<site name="below" pos="{cx} {cy - 0.2} {cz - 0.8}"/></worldbody>'
    )
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    sites = np.stack([data.site("right").xpos, data.site("below").xpos])
    pixel, depth, _ = mujoco_projection(model, data, cam, sites)
    assert pixel[0, 0] > 320 and abs(pixel[0, 1] - 240) < 1e-6  # right of centre, on the horizon line
    assert pixel[1, 1] > 240 and abs(pixel[1, 0] - 320) < 1e-6  # below centre
    r_wp, o_wp = camera_frame(model)
    right, below = (sites - o_wp) @ r_wp
    assert right[0] > 0 and abs(right[1]) < 1e-12 and right[2] > 0
    assert below[1] > 0 and abs(below[0]) < 1e-12 and below[2] > 0
    # FK puts the left arm's base in the left half of the image and both arms at its bottom
    home = kin.fk(torch.zeros(12, dtype=torch.float64))
    assert home[0] < 0 < home[8] and home[1] > 0 and home[9] > 0


RENDER = """
import sys, mujoco, numpy as np
from rl.robot import model as rm
m = rm.load_model('<worldbody><geom type="sphere" size="0.015" pos="%s" rgba="0 1 0 1"/></worldbody>')
d = mujoco.MjData(m); mujoco.mj_forward(m, d)
try:
    r = mujoco.Renderer(m, 240, 320)
except Exception as err:
    print(err); sys.exit(3)
r.update_scene(d, "top"); img = r.render().astype(int)
rows, cols = np.nonzero((img[..., 1] > img[..., 0] + 60) & (img[..., 1] > img[..., 2] + 60))  # green
print(cols.mean() + 0.5, rows.mean() + 0.5, len(rows))
"""


def test_rendered_image_agrees_with_the_policy_frame(mj_model):
    """Where MuJoCo actually draws a point equals the policy frame's pinhole projection."""
    point = np.array([0.25, -0.12, 0.2])
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    run = subprocess.run(
        [sys.executable, "-c", RENDER % " ".join(map(str, point))], capture_output=True, text=True, env=env, timeout=60
    )
    if run.returncode == 3:
        pytest.skip(f"no offscreen OpenGL here: {run.stdout.strip()[:200]}")
    assert run.returncode == 0, run.stderr
    col, row, count = map(float, run.stdout.split())
    assert count > 10
    r_wp, o_wp = camera_frame(mj_model)
    x, y, z = r_wp.T @ (point - o_wp)
    f = 0.5 * 240 / math.tan(math.radians(mj_model.cam_fovy[0]) / 2)
    assert col == pytest.approx(160 + f * x / z, abs=1.0) and col > 160
    assert row == pytest.approx(120 + f * y / z, abs=1.0) and row > 120


# ---------------------------------------------------------------- Jacobian


def fd_jacobian(kin, arm, q, h=1e-6):
    """Central finite differences of the tool pose: [6, 5], rows linear then angular velocity."""
    cols = []
    for i in range(5):
        dq = torch.zeros(5, dtype=torch.float64)
        dq[i] = h
        (p1, r1), (p0, r0) = kin.arm_fk(arm, q + dq), kin.arm_fk(arm, q - dq)
        w = (r1 - r0) @ ((r1 + r0) / 2).T / (2 * h)  # skew matrix of the angular velocity
        cols.append(torch.cat([(p1 - p0) / (2 * h), torch.stack([w[2, 1], w[0, 2], w[1, 0]])]))
    return torch.stack(cols, -1)


@pytest.mark.parametrize("perturbed", [False, True])
def test_jacobian_matches_finite_differences_and_mj_jacsite(mj_model, perturbed):
    model = perturbed_model() if perturbed else mj_model
    kin = DualArmKinematics(model)
    index = robot_model.RobotIndex.from_model(model)
    r_wp, _ = camera_frame(model)
    data = mujoco.MjData(model)
    joints = random_joints(kin, 20, seed=9)
    for q in joints:
        data.qpos[index.qpos] = q.numpy()
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        for arm in range(2):
            qa = q[6 * arm : 6 * arm + 5]
            _, _, jac = kin.arm_fk(arm, qa, with_jacobian=True)
            torch.testing.assert_close(jac, fd_jacobian(kin, arm, qa), rtol=0, atol=1e-7)
            jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, data, jacp, jacr, int(index.tool_sites[arm]))
            dofs = index.qvel[6 * arm : 6 * arm + 5]
            mj = np.concatenate([r_wp.T @ jacp[:, dofs], r_wp.T @ jacr[:, dofs]])
            np.testing.assert_allclose(jac.numpy(), mj, atol=1e-10)


@pytest.mark.parametrize("perturbed", [False, True])
def test_both_arms_fk_equals_each_arm_alone(mj_model, perturbed):
    kin = DualArmKinematics(perturbed_model() if perturbed else mj_model)
    assert kin.arms_share_chain is not perturbed  # the mirrored robot takes the stacked path
    q = random_joints(kin, 6, seed=11).reshape(2, 3, 2, 6)[..., :5]  # [2, 3, arm, 5]
    pos, rot, jac = kin.both_arms_fk(q, with_jacobian=True)
    assert pos.shape == (2, 3, 2, 3) and rot.shape == (2, 3, 2, 3, 3) and jac.shape == (2, 3, 2, 6, 5)
    for arm in range(2):
        p, r, j = kin.arm_fk(arm, q[..., arm, :], with_jacobian=True)
        torch.testing.assert_close(pos[..., arm, :], p, rtol=0, atol=1e-15)
        torch.testing.assert_close(rot[..., arm, :, :], r, rtol=0, atol=1e-15)
        torch.testing.assert_close(jac[..., arm, :, :], j, rtol=0, atol=1e-15)


def test_jacobian_batches_and_agrees_with_plain_fk(kin):
    q = random_joints(kin, 12, seed=10)[:, :5].reshape(3, 4, 5)
    pos, rot, jac = kin.arm_fk(0, q, with_jacobian=True)
    assert pos.shape == (3, 4, 3) and rot.shape == (3, 4, 3, 3) and jac.shape == (3, 4, 6, 5)
    pos0, rot0 = kin.arm_fk(0, q)
    torch.testing.assert_close(pos, pos0, rtol=0, atol=0)
    torch.testing.assert_close(rot, rot0, rtol=0, atol=0)
    torch.testing.assert_close(jac[1, 2], kin.arm_fk(0, q[1, 2], with_jacobian=True)[2], rtol=0, atol=1e-15)


@pytest.mark.parametrize("perturbed", [False, True])
def test_numpy_fk_and_jacobian_equal_the_torch_ones(mj_model, perturbed):
    """arm_fk_np (DIK's inner loop) is the same chain as arm_fk, for any leading shape."""
    kin = DualArmKinematics(perturbed_model() if perturbed else mj_model)
    q = random_joints(kin, 24, seed=12).reshape(2, 12, 12)
    for arm in range(2):
        qa = q[..., 6 * arm : 6 * arm + 5]
        pos, rot, jac = kin.arm_fk(arm, qa, with_jacobian=True)
        pos_np, cols, jac_np = kin.arm_fk_np(arm, qa.numpy(), with_jacobian=True)
        rot_np = np.stack([np.broadcast_to(c, pos_np.shape) for c in cols], -1)
        np.testing.assert_allclose(pos_np, pos.numpy(), rtol=0, atol=1e-15)
        np.testing.assert_allclose(rot_np, rot.numpy(), rtol=0, atol=1e-15)
        np.testing.assert_allclose(jac_np, jac.numpy(), rtol=0, atol=1e-15)
        pos_only, _, none = kin.arm_fk_np(arm, qa.numpy())
        assert none is None and np.array_equal(pos_only, pos_np)


@pytest.mark.parametrize("task", ["reach", "lift_cube", "fold_towel"])
def test_pose_from_mujoco_site_poses_equals_fk(task):
    """The env reads its pose observation off MuJoCo's site poses instead of running FK."""
    from rl.envs.registry import task_class

    sim = task_class(task)()
    kin = DualArmKinematics(sim.model)
    q = random_joints(kin, 30, seed=13).numpy()
    sites = sim.index.tool_sites
    xpos, xmat = np.empty((30, 2, 3)), np.empty((30, 2, 9))
    for i in range(30):
        sim.data.qpos[sim.index.qpos] = q[i]
        mujoco.mj_kinematics(sim.model, sim.data)
        xpos[i], xmat[i] = sim.data.site_xpos[sites], sim.data.site_xmat[sites]
    pose = kin.pose_from_sites(xpos, xmat, q[:, [5, 11]])
    np.testing.assert_allclose(pose, kin.fk(torch.as_tensor(q)).numpy(), rtol=0, atol=1e-12)
