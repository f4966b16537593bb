"""Semantics of the four paper action spaces, the two torque spaces beyond it, and the gripper hysteresis."""

from __future__ import annotations

import numpy as np
import pytest

from actionbench.core import GripperState
from actionbench.plugins.action_spaces.gripper import gripper_step
from actionbench.tasks.panda.kinematics import forward_kinematics
from actionbench.tasks.scene import LOW_HOME

from test_plugin_contract import ROBOT, consistent_state, make_space


@pytest.mark.parametrize("name,scale", [("joint_velocity", 1.0), ("joint_velocity", 0.2)])
def test_joint_velocity_unit_action(name, scale):
    space = make_space(name)
    space.params = type(space.params)(scale=scale)
    st = consistent_state(np)
    a = np.zeros((3, 7), np.float32)
    a[:, 2] = 1.0
    cmd = space.command(a, st)
    np.testing.assert_allclose(cmd.target[:, 2], scale, atol=1e-6)
    np.testing.assert_allclose(np.delete(cmd.target, 2, axis=1), 0.0, atol=1e-7)


@pytest.mark.parametrize("base", ["previous_target", "measured"])
def test_joint_position_increment_base(base):
    space = make_space("joint_position_increment")
    space.params = type(space.params)(scale=0.05, base=base)
    st = consistent_state(np)
    st = st._replace(prev_joint_target=st.q + 0.01)
    a = np.ones((3, 7), np.float32)
    cmd = space.command(a, st)
    expect = (st.prev_joint_target if base == "previous_target" else st.q) + 0.05
    np.testing.assert_allclose(cmd.target, np.clip(expect, np.asarray(ROBOT.q_min) + 0.01, np.asarray(ROBOT.q_max) - 0.01), atol=1e-6)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_ee_pose_increment_unit_translation(axis):
    space = make_space("ee_pose_increment")
    st = consistent_state(np)
    a = np.zeros((3, 7), np.float32)
    a[:, axis] = 1.0
    cmd = space.command(a, st)
    assert not cmd.ik_failed.any()
    pos, rot = forward_kinematics(cmd.joint_target.astype(np.float64))
    step = pos - st.ee_pos
    np.testing.assert_allclose(step[:, axis], 0.05, atol=2e-4)
    np.testing.assert_allclose(np.delete(step, axis, axis=1), 0.0, atol=2e-4)


def test_ee_pose_velocity_is_the_same_target_as_velocity():
    dx, xdot = make_space("ee_pose_increment"), make_space("ee_pose_velocity")
    st = consistent_state(np)
    a = np.random.default_rng(0).uniform(-1, 1, (3, 7)).astype(np.float32)
    c_dx, c_v = dx.command(a, st), xdot.command(a, st)
    np.testing.assert_allclose(c_v.joint_target, c_dx.joint_target, atol=1e-6)
    expect = np.clip((c_dx.joint_target - st.q) / 0.04, -np.asarray(ROBOT.qd_max), np.asarray(ROBOT.qd_max))
    np.testing.assert_allclose(c_v.target, expect, atol=1e-4)


def test_rotation_step_is_capped():
    space = make_space("ee_pose_increment")
    space.params = type(space.params)(scale=0.05, rot_scale=1.0, max_rot_step=0.1)
    st = consistent_state(np, batch=1)
    a = np.zeros((1, 7), np.float32)
    a[0, 5] = 1.0  # 1 rad asked about z, capped at 0.1
    cmd = space.command(a, st)
    r = cmd.ee_rot[0] @ st.ee_rot[0].T
    angle = np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))
    assert abs(angle - 0.1) < 1e-4


def test_workspace_clip_and_x_min():
    space = make_space("ee_pose_increment")
    space.params = type(space.params)(scale=0.5, workspace_x=(0.45, 0.77))
    st = consistent_state(np, batch=1)
    a = np.zeros((1, 7), np.float32)
    a[0, 0] = -1.0  # would go 0.5 m toward the base
    cmd = space.command(a, st)
    assert cmd.ee_pos[0, 0] >= 0.45 - 1e-7


def test_unreachable_keeps_last_valid_target():
    space = make_space("ee_pose_increment")
    space.params = type(space.params)(scale=0.05, workspace_z=(-5.0, 5.0), workspace_x=(-5.0, 5.0))
    st = consistent_state(np, batch=1)
    st = st._replace(prev_ee_pos=st.ee_pos + np.asarray([[3.0, 0, 0]], np.float32))  # far out of reach
    cmd = space.command(np.zeros((1, 7), np.float32), st)
    assert cmd.ik_failed.all()
    np.testing.assert_allclose(cmd.joint_target, np.clip(st.prev_joint_target, np.asarray(ROBOT.q_min) + 0.01, np.asarray(ROBOT.q_max) - 0.01))


def test_gripper_hysteresis_truth_table():
    close, open_ = -0.2, 0.9
    seq = [0.5, -0.1, -0.3, 0.0, 0.8, 0.9, 0.5, -0.25, 1.0]
    expect_closed = [False, False, True, True, True, False, False, True, False]
    st = GripperState(np.array(False), np.array(0.04))
    got = []
    for a in seq:
        st = gripper_step(np.array(a), st, close, open_, 0.0, 0.04)
        got.append(bool(st.closed))
        assert float(st.width_target) == (0.0 if st.closed else 0.04)
    assert got == expect_closed


def test_gripper_rate_limit_and_jax():
    import jax.numpy as jnp

    st = GripperState(jnp.zeros((2,), bool), jnp.full((2,), 0.04))
    st = gripper_step(jnp.array([-1.0, 1.0]), st, 0.0, 0.0, 0.02, 0.04)
    np.testing.assert_allclose(np.asarray(st.width_target), [0.02, 0.04])
    st = gripper_step(jnp.array([-1.0, 1.0]), st, 0.0, 0.0, 0.02, 0.04)
    np.testing.assert_allclose(np.asarray(st.width_target), [0.0, 0.04])


def test_gripper_close_gate():
    st = GripperState(np.array(False), np.array(0.04))
    st = gripper_step(np.array(-1.0), st, -0.2, 0.9, 0.0, 0.04, allow_close=np.array(False))
    assert not bool(st.closed)


def test_scales_from_config_reach_the_math():
    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.backends.env_spec import make_env_spec

    cfg, _ = load_experiment("table-real-pick")
    spec = make_env_spec(cfg, "joint_velocity", scale=cfg.evaluation.action_scales["joint_velocity"])
    assert spec.action_space.params.scale == 0.20
    st = consistent_state(np, batch=1)
    cmd = spec.action_space.command(np.ones((1, 7), np.float32), st)
    np.testing.assert_allclose(cmd.target, 0.20, atol=1e-6)
    spec = make_env_spec(cfg, "ee_pose_increment", scale=0.02, ee_x_min=0.45)
    assert spec.action_space.params.workspace_x == (0.45, 0.77)


# -- the torque spaces beyond the paper -------------------------------------------------


def test_ee_pose_osc_goal_is_the_dx_goal():
    """ee_pose_osc tracks exactly the pose goal dx sends to its IK; its posture is the last
    posture with joint 7 from dx's q7 goal."""
    from test_plugin_contract import states_at

    osc, dx = make_space("ee_pose_osc"), make_space("ee_pose_increment")
    rng = np.random.default_rng(7)
    st, _ = states_at(np.asarray(LOW_HOME)[None] + rng.uniform(-0.1, 0.1, (5, 7)), np.zeros((5, 7)))
    st = st._replace(prev_joint_target=st.q + 0.01)
    a = rng.uniform(-1, 1, (5, 7))
    cmd = osc.command(a, st)
    pos, rot, q7 = dx.pose_goal(a, st)
    np.testing.assert_array_equal(cmd.ee_pos, pos)
    np.testing.assert_array_equal(cmd.ee_rot, rot)
    np.testing.assert_allclose(cmd.joint_target[:, :6], st.prev_joint_target[:, :6])
    np.testing.assert_allclose(cmd.joint_target[:, 6], q7)
    assert not cmd.ik_failed.any()


@pytest.mark.parametrize("axis", [0, 2, 3])
def test_ee_pose_osc_asks_for_kp_times_the_error(axis):
    """At rest, the torque of a small goal step commands a TCP acceleration of exactly kp times
    the error, J M^-1 (tau - bias) = kp e (the null-space term adds none: it is dynamically
    consistent), in the step's direction only."""
    from test_plugin_contract import states_at

    space = make_space("ee_pose_osc")
    st, dyn = states_at(np.asarray(LOW_HOME)[None], np.zeros((1, 7)))
    st = st._replace(prev_joint_target=st.q + np.asarray([[0.05, -0.05, 0.05, 0.05, 0.0, 0.05, 0.0]]))  # a posture to pull toward
    a = np.zeros((1, 7))
    a[0, axis] = 0.1
    goal = space.command(a, st)
    tau = space.torque(goal, dyn)
    assert np.all(np.abs(tau) < np.asarray(ROBOT.tau_max))  # not clipped
    acc = (dyn.jac @ np.linalg.solve(dyn.mass, (tau - dyn.bias)[..., None]))[0, :, 0]
    from actionbench.plugins.action_spaces.torque import orientation_error

    err = np.concatenate([goal.ee_pos - dyn.ee_pos, orientation_error(goal.ee_rot, dyn.ee_rot, np)], axis=-1)[0]
    expect = np.asarray([space.params.kp_translation] * 3 + [space.params.kp_rotation] * 3) * err
    assert abs(err[axis]) > 1e-3
    np.testing.assert_allclose(acc, expect, atol=1e-3 * np.abs(expect).max())


def test_joint_torque_unit_action():
    from test_plugin_contract import states_at

    space = make_space("joint_torque")
    st, dyn = states_at(np.asarray(LOW_HOME)[None].repeat(3, 0), np.random.default_rng(8).uniform(-1, 1, (3, 7)))
    a = np.zeros((3, 7))
    a[:, 1], a[:, 5] = 1.0, -1.0
    cmd = space.command(a, st)
    expect = np.zeros((3, 7))
    expect[:, 1], expect[:, 5] = 0.1 * 87.0, -0.1 * 12.0
    np.testing.assert_allclose(cmd.target, expect)
    np.testing.assert_allclose(space.torque(cmd, dyn), np.clip(expect + dyn.bias, -np.asarray(ROBOT.tau_max), ROBOT.tau_max))
    assert "8.7, 8.7, 8.7, 8.7, 1.2, 1.2, 1.2) N m" in space.unit_action_meaning()["joint"]
