"""The batched torchrl env and the pose-to-joint transform."""

import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from rl import keys
from rl.envs.env import TaskEnv, make_env


def test_specs_hold_for_the_transformed_env():
    check_env_specs(make_env("reach", num_envs=3))


def test_partial_reset_with_given_seed_and_variant_reproduces_the_initial_state():
    env = TaskEnv("lift_cube", num_envs=2)
    vid = env.variants[1].id
    first = env.reset(TensorDict({"reset_seed": torch.tensor([5, 6]), "reset_variant": torch.tensor([vid, vid])}, [2]))
    state_before = first[keys.STATE].clone()
    again = env.reset(
        TensorDict(
            {
                "_reset": torch.tensor([[True], [False]]),
                "reset_seed": torch.tensor([5, 0]),
                "reset_variant": torch.tensor([vid, vid]),
            },
            [2],
        )
    )
    torch.testing.assert_close(again[keys.STATE][0], state_before[0])
    assert env.sims[0].variant.id == vid


def test_pose_action_of_the_current_pose_holds_the_joints():
    env = make_env("reach", num_envs=2)
    td = env.reset()
    td["pose_action"] = td[keys.POSE].clone()
    out = env.step(td)
    cmd = out["next", keys.JOINT_COMMAND]
    torch.testing.assert_close(cmd, td[keys.JOINTS], atol=1e-4, rtol=0)
    assert (out["next", keys.DIK_POSITION_ERROR] < 1e-5).all()


def test_non_finite_pose_targets_never_reach_the_actuators():
    env = make_env("reach", num_envs=2)
    td = env.reset()
    pose = td[keys.POSE].clone()
    pose[1, 0] = float("nan")
    td["pose_action"] = pose
    out = env.step(td)
    cmd = out["next", keys.JOINT_COMMAND]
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


def test_step_mask_holds_the_unmarked_slots_and_leaves_the_others_bit_identical():
    import numpy as np

    masked, plain = make_env("lift_cube", num_envs=3), make_env("lift_cube", num_envs=3)
    reset = TensorDict({"reset_seed": torch.tensor([1, 2, 3]), "reset_variant": torch.tensor([0, 1, 2])}, [3])
    td_m, td_p = masked.reset(reset.clone()), plain.reset(reset.clone())
    held_state = masked.base_env.get_state(1)
    for step in range(4):
        pose = td_m[keys.POSE].clone()
        pose[:, 2] -= 0.01 * (step + 1)  # move both tools down a little
        td_m["pose_action"], td_p["pose_action"] = pose.clone(), pose.clone()
        td_m[keys.STEP_MASK] = torch.tensor([[True], [False], [True]])
        out_m, out_p = masked.step(td_m), plain.step(td_p)
        for i in (0, 2):  # stepped slots: exactly as without the mask
            assert np.array_equal(masked.base_env.get_state(i), plain.base_env.get_state(i))
            assert torch.equal(out_m["next", keys.OBS][i].to_tensordict().get("state"), out_p["next", keys.OBS][i].get("state"))
            assert torch.equal(out_m["next", keys.JOINT_COMMAND][i], out_p["next", keys.JOINT_COMMAND][i])
        assert np.array_equal(masked.base_env.get_state(1), held_state)  # held slot: untouched
        assert float(out_m["next", "reward"][1]) == 0 and not bool(out_m["next", "done"][1])
        td_m = out_m["next"].select(keys.OBS).clone()
        td_p = out_p["next"].select(keys.OBS).clone()


def test_observation_equals_fk_of_the_joints_and_the_per_sim_state():
    import numpy as np

    env = TaskEnv("lift_cube", num_envs=4)
    env.reset()
    for _ in range(3):  # a few steps so that the cube and arms have moved
        joints = env.observation()[keys.JOINTS]
        td = env.observation()
        td["action"] = joints + 0.05
        env.step(td)
    obs = env.observation()
    torch.testing.assert_close(obs[keys.POSE], env.kin.fk(obs[keys.JOINTS].double()).float(), rtol=0, atol=1e-6)
    per_sim = torch.as_tensor(np.stack([s.state() for s in env.sims]), dtype=torch.float32)
    assert torch.equal(obs[keys.STATE], per_sim)  # the batched lift_cube state is bit-identical


def _spy_resets(env):
    """Record the keys every call of the base env's ``_reset`` receives."""
    base, seen = env.base_env, []
    original = base._reset

    def spy(tensordict=None, **kwargs):
        seen.append(sorted(tensordict.keys()) if tensordict is not None else None)
        return original(tensordict, **kwargs)

    base._reset = spy
    return seen


def test_start_requests_reach_the_simulator_of_the_env_make_env_returns():
    import numpy as np

    env = make_env("lift_cube", num_envs=3)
    seen = _spy_resets(env)
    vid = env.base_env.variants[2].id
    request = TensorDict({"reset_seed": torch.tensor([5, 5, 6]), "reset_variant": torch.tensor([vid, vid, vid])}, [3])
    out = env.reset(request)
    assert "reset_seed" in seen[-1] and "reset_variant" in seen[-1], seen
    sims = env.base_env.sims
    assert np.array_equal(sims[0].get_state(), sims[1].get_state()), "same seed and variant, different start states"
    assert torch.equal(out[keys.STATE][0], out[keys.STATE][1])
    assert not np.array_equal(sims[0].get_state(), sims[2].get_state())
    assert all(s.variant.id == vid for s in sims)
    # the reset reports the start of every slot
    assert out["reset_seed"].tolist() == [5, 5, 6] and out["reset_variant"].tolist() == [vid] * 3
    # a partial reset starts only the marked slot and reports its start (torchrl keeps the other
    # rows of the request as given)
    kept = sims[0].get_state()
    again = env.reset(
        TensorDict(
            {
                "_reset": torch.tensor([[False], [False], [True]]),
                "reset_seed": torch.tensor([0, 0, 5]),
                "reset_variant": torch.tensor([vid, vid, vid]),
            },
            [3],
        )
    )
    assert np.array_equal(sims[2].get_state(), kept) and np.array_equal(sims[0].get_state(), kept)
    assert int(again["reset_seed"][2]) == 5


def test_start_requests_survive_further_torchrl_transforms():
    from torchrl.envs import StepCounter

    env = make_env("reach", num_envs=2)
    env.append_transform(StepCounter())
    out = env.reset(TensorDict({"reset_seed": torch.tensor([9, 9]), "reset_variant": torch.tensor([1, 1])}, [2]))
    assert torch.equal(out[keys.STATE][0], out[keys.STATE][1]) and out["reset_variant"].tolist() == [1, 1]
    assert all(s.variant.id == 1 for s in env.base_env.sims)


def test_an_unknown_variant_is_refused_not_ignored():
    import pytest

    env = make_env("lift_cube", num_envs=1)
    with pytest.raises(ValueError, match="no variant 77"):
        env.reset(TensorDict({"reset_seed": torch.tensor([1]), "reset_variant": torch.tensor([77])}, [1]))


def test_batched_step_is_bit_identical_to_the_per_sim_step():
    import numpy as np

    batched, per_sim = TaskEnv("lift_cube", num_envs=4), TaskEnv("lift_cube", num_envs=4)
    assert batched._batch_step
    per_sim._batch_step = False  # TaskSim.step_clipped slot by slot
    reset = TensorDict({"reset_seed": torch.tensor([1, 2, 3, 4]), "reset_variant": torch.tensor([0, 1, 2, 3])}, [4])
    td_b, td_p = batched.reset(reset.clone()), per_sim.reset(reset.clone())
    for env in (batched, per_sim):  # slot 2 blows up (a cube launched at 1e3 m/s), slot 3 is lifted
        sim = env.sims[2]
        sim.data.qvel[sim.model.jnt_dofadr[sim.model.joint("cube").id] + 2] = 1e3
        sim = env.sims[3]
        sim.data.qpos[sim._qadr + 2] += 0.06
    rewards, dones = [], []
    for step in range(3):
        action = td_b[keys.JOINTS] + 0.02 * (step + 1)
        td_b["action"], td_p["action"] = action.clone(), action.clone()
        if step == 2:
            td_b[keys.STEP_MASK] = td_p[keys.STEP_MASK] = torch.tensor([[True], [False], [True], [True]])
        out_b, out_p = batched.step(td_b)["next"], per_sim.step(td_p)["next"]
        for key in ("reward", "done", "terminated", "truncated", "success", keys.STATE, keys.POSE, keys.JOINTS):
            assert torch.equal(out_b[key], out_p[key]), (step, key)
        for sb, sp in zip(batched.sims, per_sim.sims):
            assert np.array_equal(sb.get_state(), sp.get_state())
        rewards.append(out_b["reward"][:, 0].tolist())
        dones.append(out_b["done"][:, 0].tolist())
        td_b, td_p = out_b.clone(), out_p.clone()
    assert batched.sims[2].unstable and not batched.sims[0].unstable
    assert rewards[0] == [0.0, 0.0, 0.0, 1.0] and dones[0] == [False, False, True, True]  # blown up; lifted
