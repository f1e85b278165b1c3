"""rl/robot/model.py: the MJCF, the 12D joint order and the addresses of the joint vector."""

import mujoco
import numpy as np
import pytest

from rl.robot import model as robot_model
from rl.robot.model import ARM_JOINTS, JOINT_NAMES, RobotIndex

CUBE = '<worldbody><body name="cube" pos="0 0.1 0.05"><freejoint/><geom type="box" size=".02 .02 .02"/></body></worldbody>'


def _name(model, kind, i):
    return mujoco.mj_id2name(model, kind, int(i))


def test_mjcf_compiles_alone_and_through_scene_xml():
    direct = mujoco.MjModel.from_xml_path(str(robot_model.ROBOT_XML))
    scene = robot_model.load_model()
    assert (direct.nbody, direct.njnt, direct.nu) == (scene.nbody, scene.njnt, scene.nu)
    data = mujoco.MjData(scene)
    mujoco.mj_step(scene, data)  # it also simulates
    assert np.isfinite(data.qpos).all()


def test_joint_names_are_left_then_right_arm_then_gripper():
    assert len(JOINT_NAMES) == 12
    assert JOINT_NAMES[:6] == tuple(f"left_{j}" for j in (*ARM_JOINTS, "gripper"))
    assert JOINT_NAMES[6:] == tuple(f"right_{j}" for j in (*ARM_JOINTS, "gripper"))


def test_twelve_actuators_in_joint_names_order(mj_model):
    assert mj_model.nu == 12
    actuators = [_name(mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(mj_model.nu)]
    assert tuple(actuators) == JOINT_NAMES
    driven = [_name(mj_model, mujoco.mjtObj.mjOBJ_JOINT, mj_model.actuator_trnid[i, 0]) for i in range(12)]
    assert tuple(driven) == JOINT_NAMES
    # position actuators whose control range is the joint range
    jids = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINT_NAMES]
    np.testing.assert_allclose(mj_model.actuator_ctrlrange, mj_model.jnt_range[jids])
    assert (mj_model.actuator_gainprm[:, 0] > 0).all()


def test_joint_limits_are_realistic(index):
    lower, upper = index.lower, index.upper
    assert (lower < upper).all()
    arm = np.r_[0:5, 6:11]
    assert (lower[arm] >= -np.pi).all() and (upper[arm] <= np.pi).all()
    assert (upper[arm] - lower[arm] >= 2.0).all()  # every revolute joint swings over 115 deg or more
    assert (lower[arm] < 0).all() and (upper[arm] > 0).all()  # zero (the home pose) inside the range
    for g in (5, 11):  # parallel-jaw slide: opens from closed to a few centimetres
        assert lower[g] == 0.0 and 0.01 <= upper[g] <= 0.08
    np.testing.assert_array_equal(lower[:6], lower[6:])  # the two arms are identical
    np.testing.assert_array_equal(upper[:6], upper[6:])


def test_link_lengths_near_the_real_arm(mj_model):
    data = mujoco.MjData(mj_model)
    mujoco.mj_kinematics(mj_model, data)
    for arm in robot_model.ARMS:
        anchor = {j: data.xanchor[mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, f"{arm}_{j}")] for j in ARM_JOINTS}
        tool = data.site_xpos[mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, f"{arm}_tool")]
        upper_arm = np.linalg.norm(anchor["elbow_flex"] - anchor["shoulder_lift"])
        forearm = np.linalg.norm(anchor["wrist_flex"] - anchor["elbow_flex"])
        wrist_to_tool = np.linalg.norm(tool - anchor["wrist_flex"])
        assert upper_arm == pytest.approx(0.11, abs=0.02)
        assert forearm == pytest.approx(0.13, abs=0.02)
        assert wrist_to_tool == pytest.approx(0.10, abs=0.02)


def test_only_pads_table_and_task_objects_collide(mj_model):
    colliding = {
        _name(mj_model, mujoco.mjtObj.mjOBJ_BODY, mj_model.geom_bodyid[g])
        for g in range(mj_model.ngeom)
        if mj_model.geom_contype[g] or mj_model.geom_conaffinity[g]
    }
    assert colliding == {"world"} | {f"{a}_finger_{s}" for a in robot_model.ARMS for s in "ab"}


def test_robot_index_addresses(mj_model, index):
    data = mujoco.MjData(mj_model)
    values = np.linspace(-0.5, 0.5, 12)
    data.qpos[index.qpos] = values
    data.qvel[index.qvel] = 2 * values
    data.ctrl[index.ctrl] = 3 * values
    for i, name in enumerate(JOINT_NAMES):
        assert data.joint(name).qpos[0] == values[i]
        assert data.joint(name).qvel[0] == 2 * values[i]
        assert data.actuator(name).ctrl[0] == 3 * values[i]
        assert (index.lower[i], index.upper[i]) == tuple(mj_model.joint(name).range)
    assert [_name(mj_model, mujoco.mjtObj.mjOBJ_SITE, s) for s in index.tool_sites] == list(robot_model.TOOL_SITES)
    assert _name(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, index.camera) == robot_model.CAMERA_NAME
    # the mirrored finger joints are not part of the 12D vector
    mirrors = {mj_model.joint(f"{a}_gripper_mirror").qposadr[0] for a in robot_model.ARMS}
    assert mirrors.isdisjoint(index.qpos.tolist())


def test_scene_xml_extension_adds_a_body_and_keeps_the_index(mj_model):
    task = robot_model.load_model(CUBE, model_name="cube_task")
    assert task.nbody == mj_model.nbody + 1 and task.nq == mj_model.nq + 7
    assert mujoco.mj_name2id(task, mujoco.mjtObj.mjOBJ_BODY, "cube") >= 0
    assert "cube_task" in robot_model.scene_xml(CUBE, model_name="cube_task")
    index = RobotIndex.from_model(task)
    data = mujoco.MjData(task)
    data.qpos[index.qpos] = np.arange(12) * 0.01
    assert [data.joint(n).qpos[0] for n in JOINT_NAMES] == pytest.approx(np.arange(12) * 0.01)
    assert (index.upper > index.lower).all()


def test_robot_index_rejects_a_model_without_the_robot():
    bare = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1 1 0.1' type='plane'/></worldbody></mujoco>")
    with pytest.raises(ValueError, match="lacks"):
        RobotIndex.from_model(bare)


def test_home_joints_match_their_description(mj_model, index):
    """Both tools 12 cm above the table, 14 cm in front of their bases, pointing down, grippers open."""
    home = robot_model.HOME_JOINTS
    assert home.shape == (12,) and (home >= index.lower).all() and (home <= index.upper).all()
    assert home[5] == index.upper[5] and home[11] == index.upper[11]  # open
    data = mujoco.MjData(mj_model)
    data.qpos[index.qpos] = home
    mujoco.mj_kinematics(mj_model, data)
    for arm in robot_model.ARMS:
        tool, base = data.site(f"{arm}_tool"), data.body(f"{arm}_base")
        assert tool.xpos[2] == pytest.approx(0.12, abs=0.005)
        assert tool.xpos[1] - base.xpos[1] == pytest.approx(0.14, abs=0.005)
        assert tool.xpos[0] == pytest.approx(base.xpos[0], abs=0.005)
        assert tool.xmat.reshape(3, 3)[:, 1] @ np.array([0, 0, -1.0]) > 0.999  # approach axis (local y) down
