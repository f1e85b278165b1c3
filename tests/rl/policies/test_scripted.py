"""Scripted chunk policies: shapes, unit quaternions, noise that matters."""

import pytest
import torch

from rl import keys
from rl.envs.env import TaskEnv
from rl.policies.scripted import make_scripted
from rl.robot.pose import pose_quats


@pytest.mark.parametrize("task", ["reach", "lift_cube"])
def test_chunks_are_well_formed(task):
    env = TaskEnv(task, num_envs=3)
    obs = env.reset()
    pol = make_scripted(task, noise=1.0, seed=0)
    chunks = pol.sample(obs, 5)
    assert chunks.shape == (3, 5, 16, 16) and chunks.dtype == torch.float32
    assert torch.isfinite(chunks).all()
    q = pose_quats(chunks)
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(q.shape[:-1]), atol=1e-5, rtol=0)
    dots = (q[:, :, 1:] * q[:, :, :-1]).sum(-1)
    assert (dots >= 0).all(), "quaternions must be sign-continuous along the chunk"
    g = chunks[..., [7, 15]]
    assert ((g >= 0) & (g <= 1)).all()


def test_noise_makes_samples_differ_and_zero_noise_does_not():
    env = TaskEnv("lift_cube", num_envs=1)
    obs = env.reset()
    noisy = make_scripted("lift_cube", noise=1.0, seed=0).sample(obs, 8)
    calm = make_scripted("lift_cube", noise=0.0, seed=0).sample(obs, 8)
    assert (noisy[0, 1:] - noisy[0, :1]).abs().max() > 1e-3
    assert (calm[0, 1:] - calm[0, :1]).abs().max() < 1e-6


def test_unknown_task_and_bad_noise():
    with pytest.raises(ValueError, match="lift_cube"):
        make_scripted("juggle")
    with pytest.raises(ValueError, match="noise"):
        make_scripted("reach", noise=-1)


def test_wrong_state_layout_is_refused():
    env = TaskEnv("reach", num_envs=1)
    obs = env.reset()
    with pytest.raises(ValueError, match="layout"):
        make_scripted("lift_cube").sample(obs, 2)
    obs[keys.STATE][0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        make_scripted("reach").sample(obs, 2)


def test_the_lift_grasp_commits_once_the_tool_reaches_the_pregrasp_height():
    """After one executed approach (k=8 steps from the start) the tools are at or near the
    pre-grasp height; exactly those within the commit band draw nothing new, so the approaching
    chunk alone decided where their grasp goes."""
    from rl.envs.env import make_env
    from rl.policies.scripted import ScriptedLiftCube

    env = make_env("lift_cube", num_envs=6, seed=3)
    obs = env.reset()
    policy = make_scripted("lift_cube", noise=1.0, seed=1)
    start = policy.sample(obs, 6)
    assert ((start[:, 1:] - start[:, :1]).abs().amax(dim=(1, 2, 3)) > 1e-3).all(), "the start plans a grasp"
    first = start[:, 0]
    for t in range(8):
        td = obs.copy()
        td.set(keys.POSE_ACTION, first[:, t])
        obs = env.step(td)["next"].select(keys.OBS)
    later = make_scripted("lift_cube", noise=1.0, seed=2).sample(obs, 6)
    spread = (later[:, 1:] - later[:, :1]).abs().amax(dim=(1, 2, 3))
    state, tool = obs[keys.STATE].double(), policy._tool_world(obs)
    cube = state[:, 24:27]
    committed = ((tool[:, :2] - cube[:, :2]).norm(dim=-1) < ScriptedLiftCube.commit_radius) & (
        tool[:, 2] < cube[:, 2] + ScriptedLiftCube.pregrasp_height + ScriptedLiftCube.commit_height_margin
    )
    assert committed.sum() >= 3, "most approaches should reach the commit band within one decision"
    assert (spread[committed] < 1e-6).all(), "a committed grasp must not be redrawn"
    assert (spread[~committed] > 1e-3).all()
