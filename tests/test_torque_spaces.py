"""The torque action spaces beyond the paper (ee_pose_osc, joint_torque; every registered
torque space) on the backends: the arm's dynamics MJX extracts against MuJoCo C's, a zero
action holding the arm under gravity (the twin's 1 kHz loop for 2 s; MJX for 10 control
steps on the env the contract test compiled), the real backend's refusal, and the reports'
"beyond the paper" rows. The action-space math alone (zero action, NumPy vs JAX, 10,000
fuzzed actions) is in tests/test_plugin_contract.py."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from actionbench.core import ArmState, EpisodeSpec
from actionbench.core.experiments import load_experiment

from test_plugin_contract import TORQUE_SPACES, experiment_listing

#: the stated tolerance of "a zero action holds the arm": every joint within 2 mrad of where
#: it started and the TCP within 1 mm, after 2 s (the twin) under gravity
HOLD_Q_RAD = 2e-3
HOLD_EE_M = 1e-3
MINI = Path(__file__).resolve().parent / "data" / "results-mini"


def _spec(name):
    from actionbench.plugins.backends.env_spec import make_env_spec

    exp = experiment_listing(name)
    if exp is None:
        pytest.skip(f"no registered training experiment lists {name}")
    cfg, _ = load_experiment(exp)
    return exp, make_env_spec(cfg, name)


def _twin(spec):
    from actionbench.plugins.backends.twin_io import TwinRobotIO
    from actionbench.plugins.backends.twin_params import TwinParams

    io = TwinRobotIO(spec, TwinParams(), render=False)
    io.reset_scene(EpisodeSpec(0, 0, (0.57, 0.0), 0.0))
    return io


def _run(io, space, action, steps, state=None):
    """``steps`` control steps of ``action`` through the twin's torque path, as the episode
    loop sends them; returns the last targets (prev_joint_target, prev_ee_pos, prev_ee_rot)."""
    m = io.read()
    prev = state or (m.q.copy(), m.ee_pos.copy(), m.ee_rot.copy())
    for _ in range(steps):
        m = io.read()
        cmd = space.command(np.asarray(action, float), ArmState(m.q, m.qd, m.ee_pos, m.ee_rot, *prev))
        io.send_torque_goal(space, cmd)
        prev = (np.asarray(cmd.joint_target), np.asarray(cmd.ee_pos), np.asarray(cmd.ee_rot))
        io.wait_for_next_cycle()
    return prev


@pytest.mark.parametrize("name", TORQUE_SPACES)
def test_zero_action_holds_the_arm_for_2_s_on_the_twin(name):
    """2 s (2,000 steps of the 1 kHz loop, the space's torque recomputed at each) of zero
    actions: the arm stays within HOLD_Q_RAD / HOLD_EE_M under gravity; then half an action
    on the first component for 0.2 s moves it (the torque path acts, it is not a hold)."""
    _, spec = _spec(name)
    io = _twin(spec)
    m0 = io.read()
    t0 = io.time
    prev = _run(io, spec.action_space, np.zeros(7), 50)
    m = io.read()
    assert io.time - t0 == pytest.approx(2.0) and io._mode == "torque"  # still torque control, never expired to a hold
    assert np.abs(m.q - m0.q).max() < HOLD_Q_RAD, np.abs(m.q - m0.q).max()
    assert np.linalg.norm(m.ee_pos - m0.ee_pos) < HOLD_EE_M
    a = np.zeros(7)
    a[0] = 0.5
    _run(io, spec.action_space, a, 5, prev)
    assert np.abs(io.read().q - m.q).max() > 1e-2


def test_twin_torque_goal_expires_to_a_hold():
    """A torque goal not renewed within velocity_hold_s (a blocking gripper call) ends in a
    joint impedance hold where the arm is, as the robot stops a torque motion whose
    commands stop."""
    name = next((n for n in TORQUE_SPACES if n == "joint_torque"), None)
    if name is None:
        pytest.skip("joint_torque is not registered")
    _, spec = _spec(name)
    io = _twin(spec)
    a = np.zeros(7)
    a[0] = 1.0
    _run(io, spec.action_space, a, 1)
    io.advance(0.5)  # no new command for 0.5 s
    assert io._mode == "position"
    q = io.read().q
    io.advance(0.5)
    assert np.abs(io.read().q - q).max() < 0.05  # held, not coasting under the old torque


@pytest.mark.slow
@pytest.mark.parametrize("name", TORQUE_SPACES)
def test_zero_action_holds_the_arm_in_mjx(name, env_factory):
    """MJX: 10 control steps (0.4 s, 100 physics steps with the torque recomputed at each) of
    zero actions keep every free-start world's arm within HOLD_Q_RAD and its TCP within
    HOLD_EE_M (a guided pick start holds the cuboid in its fingers, whose weight no
    compensation covers). The compiled env is the contract test's (same experiment, 2 worlds)."""
    import jax
    import jax.numpy as jnp

    exp, _ = _spec(name)
    env = env_factory(exp, name, 2, False)
    st = env._reset_jit(jax.random.split(jax.random.PRNGKey(3), 2))
    free = ~np.asarray(st.info["reset"].guided)
    assert free.any()
    q0 = np.asarray(st.pipeline_state.qpos[:, env.ids["qpos_arm"]])
    ee0 = np.asarray(st.pipeline_state.site_xpos[:, env.ids["tcp_site"]])
    zero = jnp.zeros((2, env.action_size))
    for _ in range(10):
        st = env._step_jit(st, zero)
    assert np.all(np.asarray(st.info["steps"]) == 10)  # no world ended and restarted
    q = np.asarray(st.pipeline_state.qpos[:, env.ids["qpos_arm"]])
    ee = np.asarray(st.pipeline_state.site_xpos[:, env.ids["tcp_site"]])
    assert np.abs(q - q0)[free].max() < HOLD_Q_RAD
    assert np.linalg.norm(ee - ee0, axis=-1)[free].max() < HOLD_EE_M


@pytest.mark.slow
def test_mjx_arm_dynamics_match_mujoco_c(env_factory):
    """MJXEnv._arm_dynamics (MJX-Warp) against the twin's (MuJoCo C: mj_fullM, mj_jacSite,
    qfrc_bias - qfrc_gravcomp) at the same drawn states with arm velocities."""
    import jax
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    if not TORQUE_SPACES:
        pytest.skip("no torque action space registered")
    exp, spec = _spec(TORQUE_SPACES[0])
    env = env_factory(exp, TORQUE_SPACES[0], 2, False)
    st = env._reset_jit(jax.random.split(jax.random.PRNGKey(1), 2))
    va = env.ids["qvel_arm"]
    qvel = np.zeros(st.pipeline_state.qvel.shape, np.float32)
    qvel[:, va] = np.random.default_rng(0).uniform(-1.5, 1.5, (2, 7))
    d = st.pipeline_state.replace(qvel=jnp.asarray(qvel))
    fwd = jax.vmap(mjx.forward, in_axes=(env.mx_axes, 0))
    dyn = jax.jit(lambda d: jax.vmap(env._arm_dynamics, in_axes=(env.mx_axes, 0))(env.mx, fwd(env.mx, d)))(d)
    io = _twin(spec)
    for w in range(2):
        io.data.qpos[:] = np.asarray(d.qpos[w], float)
        io.data.qvel[:] = qvel[w]
        mujoco.mj_forward(io.model, io.data)
        ref = io.arm_dynamics()
        np.testing.assert_allclose(np.asarray(dyn.mass[w]), ref.mass, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(np.asarray(dyn.jac[w]), ref.jac, atol=1e-5)
        np.testing.assert_allclose(np.asarray(dyn.bias[w]), ref.bias, atol=2e-3)
        np.testing.assert_allclose(np.asarray(dyn.ee_pos[w]), ref.ee_pos, atol=1e-6)
        np.testing.assert_allclose(np.asarray(dyn.ee_rot[w]), ref.ee_rot, atol=1e-5)
        assert np.abs(ref.bias).max() > 1e-2  # Coriolis forces at these velocities: a comparison of something


@pytest.mark.parametrize("name", TORQUE_SPACES)
def test_real_backend_refuses_torque_spaces(name):
    from actionbench.core.errors import ActionbenchError
    from actionbench.plugins.backends.real.backend import RealBackend, RealParams

    _, spec = _spec(name)
    with pytest.raises(ActionbenchError, match="bypasses libfranka's motion generator") as exc:
        RealBackend(RealParams(dry_run=True)).run_episodes(spec, None, [], lambda record: None)
    assert name in str(exc.value) and "twin" in str(exc.value)


# -- reports: rows beyond the paper where their results exist -----------------------------


def test_action_scaling_reports_the_torque_spaces_apart(tmp_path):
    from actionbench.plugins.report.report import build_report

    cfg, path = load_experiment("tab-action-scaling")
    written = build_report(cfg, tmp_path / "no-results", tmp_path / "out", cfg_path=path)
    import csv

    rows = list(csv.DictReader(open(written["tab-action-scaling-beyond.csv"], newline="")))
    got = {(r["key"], r["setting_key"]): r for r in rows}
    assert set(got) == {(s, k) for s in ("ee_pose_osc", "joint_torque") for k in ("pick_sim", "pick_real", "push_sim", "push_real")}
    assert all("beyond the paper" in r["row"] and r["actuator"] == "torque" for r in rows)
    assert "0.1 × torque limit = (8.7, 8.7, 8.7, 8.7, 1.2, 1.2, 1.2) N m" in got[("joint_torque", "pick_sim")]["meaning"]
    assert "operational-space control" in got[("ee_pose_osc", "pick_sim")]["meaning"]
    assert "kp 400 1/s²" in got[("ee_pose_osc", "pick_sim")]["meaning"]
    assert float(got[("ee_pose_osc", "pick_real")]["ee_step"]) == pytest.approx(0.02)  # table-real-pick-beyond's real scale
    assert 0 < float(got[("joint_torque", "pick_sim")]["ee_step"]) < 0.05
    paper = list(csv.DictReader(open(written["tab-action-scaling-units.csv"], newline="")))
    assert not any(r["key"] in ("ee_pose_osc", "joint_torque") for r in paper)  # the paper's table is the paper's


def test_training_report_shows_beyond_rows_only_where_runs_exist(tmp_path):
    """fig-pick-sim's report: with no fig-pick-sim-beyond runs a note says so and no row
    appears; with one (a run folder of the mini results copied in as a joint_torque run) its
    row appears, marked beyond the paper."""
    import csv

    from actionbench.plugins.report.report import build_report

    cfg, path = load_experiment("fig-pick-sim")
    root = tmp_path / "results"
    shutil.copytree(MINI / "fig-pick-sim", root / "fig-pick-sim")
    written = build_report(cfg, root, tmp_path / "a", cfg_path=path)
    rows = list(csv.DictReader(open(written["fig-pick-sim-final.csv"], newline="")))
    assert {r["key"] for r in rows} == {a.kind for a in cfg.action_spaces}
    index = written["index.md"].read_text()
    assert "fig-pick-sim-beyond" in index and "not trained yet" in index
    shutil.copytree(MINI / "fig-pick-sim" / "train" / "joint_velocity" / "seed0", root / "fig-pick-sim-beyond" / "train" / "joint_torque" / "seed0")
    written = build_report(cfg, root, tmp_path / "b", cfg_path=path)
    rows = {r["key"]: r for r in csv.DictReader(open(written["fig-pick-sim-final.csv"], newline=""))}
    assert set(rows) == {a.kind for a in cfg.action_spaces} | {"joint_torque"}
    assert "beyond the paper" in rows["joint_torque"]["row"] and "beyond the paper" not in rows["joint_velocity"]["row"]
    assert rows["joint_torque"]["seeds"] == "1"


def test_real_table_report_shows_beyond_rows_only_where_trials_exist(tmp_path):
    """table-real-pick's report: without table-real-pick-beyond trials a note and no extra
    row; with a joint_torque trial folder (the mini results' joint_velocity one copied in)
    its row appears, marked beyond the paper, and the paper's rows are unchanged."""
    import csv

    from actionbench.plugins.report.report import build_report

    cfg, path = load_experiment("table-real-pick")
    root = tmp_path / "results"
    shutil.copytree(MINI / "table-real-pick", root / "table-real-pick")
    written = build_report(cfg, root, tmp_path / "a", cfg_path=path)
    before = {r["key"]: r for r in csv.DictReader(open(written["table-real-pick.csv"], newline=""))}
    assert not any(k in before for k in ("ee_pose_osc", "joint_torque"))
    assert "table-real-pick-beyond" in written["index.md"].read_text() and "not evaluated yet" in written["index.md"].read_text()
    src = MINI / "table-real-pick" / "eval" / "twin" / "joint_velocity-seed0"
    shutil.copytree(src, root / "table-real-pick-beyond" / "eval" / "twin" / "joint_torque-seed0")
    written = build_report(cfg, root, tmp_path / "b", cfg_path=path)
    after = {r["key"]: r for r in csv.DictReader(open(written["table-real-pick.csv"], newline=""))}
    assert set(after) == set(before) | {"joint_torque", "ee_pose_osc"}
    assert "beyond the paper" in after["joint_torque"]["row"] and after["joint_torque"]["success_value"] == before["joint_velocity"]["success_value"]
    assert after["ee_pose_osc"]["n"] == "0"  # listed by table-real-pick-beyond, not evaluated: a row that says so
    for k, row in before.items():
        assert after[k] == row
