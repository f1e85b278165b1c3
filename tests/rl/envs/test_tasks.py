"""The simulated tasks: variants, state restore, success, bad input. Real MuJoCo."""

import numpy as np
import pytest

from rl.envs.lift_cube import LIFT_HEIGHT_M, LiftCubeSim
from rl.envs.reach import ReachSim
from rl.envs.registry import TASKS, task_class
from rl.robot.model import HOME_JOINTS


@pytest.mark.parametrize("name", sorted(TASKS))
def test_seen_and_unseen_variants_never_overlap(name):
    cls = task_class(name)
    seen, unseen = cls.variants("seen"), cls.variants("unseen")
    assert seen and unseen
    assert not {v.id for v in seen} & {v.id for v in unseen}
    assert not {tuple(sorted(v.params.items())) for v in seen} & {tuple(sorted(v.params.items())) for v in unseen}
    assert all(v.split == "seen" for v in seen) and all(v.split == "unseen" for v in unseen)
    with pytest.raises(ValueError, match="seen"):
        cls.variants("test")


def test_unknown_task_lists_the_valid_ones():
    with pytest.raises(ValueError) as err:
        task_class("stack_blocks")
    for name in TASKS:
        assert name in str(err.value)


@pytest.mark.parametrize("cls", [ReachSim, LiftCubeSim])
def test_state_restore_continues_bit_for_bit(cls):
    sim = cls()
    sim.reset(cls.variants("seen")[1], seed=3)
    rng = np.random.default_rng(0)
    commands = [HOME_JOINTS + rng.normal(0, 0.05, 12) for _ in range(40)]
    for c in commands[:10]:
        sim.step(c)
    saved = sim.get_state()
    reference = []
    for c in commands[10:]:
        sim.step(c)
        reference.append(sim.state())
    # a different episode in between, so nothing is left over by accident
    sim.reset(cls.variants("unseen")[0], seed=99)
    sim.step(HOME_JOINTS)
    sim.set_state(saved)
    for c, ref in zip(commands[10:], reference):
        sim.step(c)
        np.testing.assert_allclose(sim.state(), ref, atol=1e-9, rtol=0)


def test_same_seed_same_initial_state_and_different_seed_differs():
    a, b = LiftCubeSim(), LiftCubeSim()
    v = LiftCubeSim.variants("seen")[0]
    a.reset(v, seed=7)
    b.reset(v, seed=7)
    np.testing.assert_array_equal(a.state(), b.state())
    b.reset(v, seed=8)
    assert not np.allclose(a.cube_pos(), b.cube_pos())


def test_state_layout_matches_state_vector():
    for cls in (ReachSim, LiftCubeSim):
        sim = cls()
        sim.reset(cls.variants("seen")[0], seed=0)
        assert sim.state().shape == (cls.state_dim(),)


def test_lift_success_geometry_and_sparse_reward():
    sim = LiftCubeSim()
    sim.reset(LiftCubeSim.variants("seen")[0], seed=0)
    reward, terminated, truncated, success = sim.step(HOME_JOINTS)
    assert (reward, success, terminated) == (0.0, False, False)
    assert not sim.is_success()
    q = sim._qadr
    sim.data.qpos[q + 2] = sim.half_size + LIFT_HEIGHT_M + 0.03  # hold it up in the air
    sim.data.qvel[:] = 0
    assert sim.is_success()


def test_a_solver_blow_up_without_nan_ends_the_episode_as_a_failure_not_a_success():
    # the failure mode that implicitfast produced: a squeezed cube launched at ~1e3 m/s, metres
    # up (which the height test alone would call a success), with no NaN for MuJoCo to flag
    sim = LiftCubeSim()
    sim.reset(LiftCubeSim.variants("seen")[0], seed=0)
    sim.data.qvel[sim.model.jnt_dofadr[sim.model.joint("cube").id] + 2] = 1e3
    reward, terminated, truncated, success = sim.step(HOME_JOINTS)
    assert sim.cube_pos()[2] > 1.0 and np.isfinite(sim.data.qpos).all()
    assert sim.unstable and terminated and not success and reward == 0.0


def test_a_knocked_cube_spinning_fast_is_not_a_blow_up():
    sim = LiftCubeSim()
    sim.reset(LiftCubeSim.variants("seen")[0], seed=0)
    sim.data.qvel[sim.model.jnt_dofadr[sim.model.joint("cube").id] + 3 : sim.model.jnt_dofadr[sim.model.joint("cube").id] + 6] = (
        0.0,
        0.0,
        60.0,
    )  # rad/s, above the 39 seen in scripted lifts
    sim.step(HOME_JOINTS)
    assert not sim.unstable


def test_cube_off_the_table_is_a_failure():
    sim = LiftCubeSim()
    sim.reset(LiftCubeSim.variants("seen")[0], seed=0)
    sim.data.qpos[sim._qadr : sim._qadr + 3] = (0.0, 0.6, 0.02)
    assert sim.is_failure()


def test_variant_parameters_reach_the_model():
    sim = LiftCubeSim()
    for v in LiftCubeSim.variants("unseen"):
        sim.reset(v, seed=1)
        assert sim.model.geom_size[sim._geom][0] == pytest.approx(v.params["half_size"])
        assert sim.model.body_mass[sim._body] == pytest.approx(v.params["mass"])
        assert sim.cube_pos()[2] == pytest.approx(v.params["half_size"])


def test_non_finite_or_misshapen_commands_are_refused():
    sim = ReachSim()
    sim.reset(ReachSim.variants("seen")[0], seed=0)
    bad = HOME_JOINTS.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        sim.step(bad)
    with pytest.raises(ValueError, match="12"):
        sim.step(HOME_JOINTS[:6])


def test_time_limit_truncates():
    sim = ReachSim()
    sim.reset(ReachSim.variants("seen")[0], seed=0)
    sim.target = np.array([0.4, 0.3, 0.5])  # unreachable: the episode can only time out
    out = None
    for _ in range(ReachSim.max_steps):
        out = sim.step(HOME_JOINTS)
    assert out[2] is True and out[1] is False
