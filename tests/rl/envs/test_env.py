"""The batched torchrl env and the pose-to-joint transform."""

import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from rl import keys
from rl.envs.env import DIK_POSITION_ERROR, JOINT_COMMAND, TaskEnv, make_env


def test_specs_hold_for_the_transformed_env():
    check_env_specs(make_env("reach", num_envs=3))


def test_partial_reset_with_given_seed_and_variant_reproduces_the_initial_state():
    env = TaskEnv("lift_cube", num_envs=2)
    vid = env.variants[1].id
    first = env.reset(TensorDict({"reset_seed": torch.tensor([5, 6]), "reset_variant": torch.tensor([vid, vid])}, [2]))
    state_before = first[keys.STATE].clone()
    again = env.reset(TensorDict({"_reset": torch.tensor([[True], [False]]), "reset_seed": torch.tensor([5, 0]),
                                  "reset_variant": torch.tensor([vid, vid])}, [2]))
    torch.testing.assert_close(again[keys.STATE][0], state_before[0])
    assert env.sims[0].variant.id == vid


def test_pose_action_of_the_current_pose_holds_the_joints():
    env = make_env("reach", num_envs=2)
    td = env.reset()
    td["pose_action"] = td[keys.POSE].clone()
    out = env.step(td)
    cmd = out["next", JOINT_COMMAND]
    torch.testing.assert_close(cmd, td[keys.JOINTS], atol=1e-4, rtol=0)
    assert (out["next", DIK_POSITION_ERROR] < 1e-5).all()


def test_non_finite_pose_targets_never_reach_the_actuators():
    env = make_env("reach", num_envs=2)
    td = env.reset()
    pose = td[keys.POSE].clone()
    pose[1, 0] = float("nan")
    td["pose_action"] = pose
    out = env.step(td)
    cmd = out["next", JOINT_COMMAND]
    assert torch.isfinite(cmd).all()
    torch.testing.assert_close(cmd[1], td[keys.JOINTS][1], atol=1e-6, rtol=0)
    assert env.transform.nonfinite_count == 1


def test_joint_action_nan_raises():
    env = TaskEnv("reach", num_envs=1)
    td = env.reset()
    td["action"] = torch.full((1, 12), float("nan"))
    try:
        env.step(td)
    except ValueError as err:
        assert "NaN" in str(err)
    else:
        raise AssertionError("NaN joint action was accepted")
