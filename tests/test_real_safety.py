"""SafetyLayer against a recording fake RobotIO (the interface boundary).

The fake tracks every command perfectly (q <- position target; q <- q + v dt), so any
command the layer lets through that broke a limit would show up in the recorded
commands and in the fake's state. The same layer runs against franka-sim in
test_real_franka_sim.py.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import pytest

from actionbench.plugins.backends.real.driver import CollisionThresholds
from actionbench.plugins.backends.real.safety import OperatorAbort, SafetyError, SafetyLayer, SafetyParams
from actionbench.plugins.backends.robot_io import Measurement, RobotIO

HOME = np.array([-0.01267, 0.23113, 0.01397, -2.11848, -0.00838, 2.33091, 0.80890])

try:
    from actionbench.tasks.panda.kinematics import forward_kinematics as FK
except ImportError:  # the project FK not there yet: a local modified-DH FK of the Panda TCP
    def FK(q):
        q = np.asarray(q, dtype=float)
        rows = [(0, 0.333, 0), (0, 0, -np.pi / 2), (0, 0.316, np.pi / 2), (0.0825, 0, np.pi / 2),
                (-0.0825, 0.384, -np.pi / 2), (0, 0, np.pi / 2), (0.088, 0, np.pi / 2)]
        batch = q.reshape(-1, 7)
        out_p, out_r = [], []
        for qq in batch:
            T = np.eye(4)
            for (a, d, al), th in zip(rows, qq):
                ca, sa, ct, st = np.cos(al), np.sin(al), np.cos(th), np.sin(th)
                T = T @ np.array([[ct, -st, 0, a], [st * ca, ct * ca, -sa, -d * sa], [st * sa, ct * sa, ca, d * ca], [0, 0, 0, 1]])
            c, s = np.cos(-np.pi / 4), np.sin(-np.pi / 4)
            T = T @ np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0.2104], [0, 0, 0, 1]])
            out_p.append(T[:3, 3])
            out_r.append(T[:3, :3])
        return np.array(out_p).reshape(q.shape[:-1] + (3,)), np.array(out_r).reshape(q.shape[:-1] + (3, 3))


class FakeRobot(RobotIO):
    """Perfect-tracking robot that records every call."""

    def __init__(self, q0=HOME):
        self.q = np.array(q0, dtype=float)
        self.qd = np.zeros(7)
        self.calls: list[tuple[str, object]] = []
        self.lock = threading.Lock()

    def _log(self, name, value=None):
        with self.lock:
            self.calls.append((name, None if value is None else np.array(value, dtype=float)))

    def names(self):
        with self.lock:
            return [c[0] for c in self.calls]

    def read(self):
        self._log("read")
        pos, rot = FK(self.q)
        return Measurement(self.q.copy(), self.qd.copy(), pos, rot, 0.08, False, None, time.monotonic(), time.monotonic())

    def read_joint_state(self):
        return self.q.copy(), self.qd.copy()

    def send_joint_position(self, q_target):
        self._log("send_joint_position", q_target)
        self.qd = (np.asarray(q_target) - self.q) / self.ctrl_dt
        self.q = np.array(q_target, dtype=float)

    def send_joint_velocity(self, qd_target):
        self._log("send_joint_velocity", qd_target)
        self.qd = np.array(qd_target, dtype=float)
        self.q = self.q + self.qd * self.ctrl_dt

    def gripper_grasp(self):
        self._log("gripper_grasp")
        return True

    def gripper_open(self):
        self._log("gripper_open")

    def stop(self):
        self._log("stop")
        self.qd = np.zeros(7)

    def wait_for_next_cycle(self):
        self._log("wait_for_next_cycle")

    def move_to_joints(self, q, duration=3.0):
        self._log("move_to_joints", q)
        self.q = np.array(q, dtype=float)

    def recover(self):
        self._log("recover")

    def set_collision_thresholds(self, thresholds):
        self._log("set_collision_thresholds")
        self.thresholds = thresholds

    def set_speed_factor(self, factor):
        self._log("set_speed_factor", [factor])


class StepClock:
    """A clock that advances one control period per command (the fuzz runs faster than real time)."""

    def __init__(self, dt=0.04):
        self.t, self.dt = 1000.0, dt

    def __call__(self):
        return self.t

    def tick(self):
        self.t += self.dt


def _layer(robot=None, clock=None, **kw):
    robot = robot or FakeRobot()
    extra = {} if clock is None else {"clock": clock}
    return robot, SafetyLayer(robot, SafetyParams(**kw), fk=FK, **extra)


def _fuzz_action(rng, kind, scale):  # noqa: ARG001 - kind kept for readability at call sites
    """Policy outputs as a trained or broken policy might give them."""
    r = rng.random()
    if r < 0.05:
        a = np.full(7, np.nan)
        a[rng.integers(0, 7)] = rng.normal()
    elif r < 0.10:
        a = rng.choice([np.inf, -np.inf, 1e6, -1e6], size=7)
    elif r < 0.40:
        a = rng.choice([-1.0, 1.0], size=7) * rng.uniform(1, 50)  # saturated / unclipped
    else:
        a = rng.normal(0, 1, size=7) * rng.uniform(0.1, 3)
    return a * scale


def test_10000_fuzzed_actions_never_leave_the_limits():
    rng = np.random.default_rng(7)
    p = SafetyParams()
    lo = np.asarray(p.q_min) + p.joint_margin
    hi = np.asarray(p.q_max) - p.joint_margin
    vcap = np.asarray(p.qd_max)
    acap = np.asarray(p.qdd_max)
    box_lo, box_hi = np.asarray(p.workspace_min), np.asarray(p.workspace_max)
    dt, L = 0.04, p.watchdog_timeout_s
    tol = 1e-9
    n_checked = {"position": 0, "velocity": 0}
    hard_brakes = 0
    total = 0
    episode = 0
    while total < 10_000:
        kind = "position" if episode % 2 == 0 else "velocity"
        q0 = HOME + rng.normal(0, 0.15, size=7) * (episode > 0)
        q0 = np.clip(q0, lo, hi)
        if not np.all((FK(q0)[0] >= box_lo) & (FK(q0)[0] <= box_hi)):
            q0 = HOME.copy()
        clock = StepClock(dt)
        robot, layer = _layer(FakeRobot(q0), clock=clock)  # default limits, watchdog 0.1 s on the step clock
        episode += 1
        try:
            for _ in range(250):
                clock.tick()
                q_before = robot.q.copy()
                v_before = layer._last_vel_cmd.copy() if layer._last_cmd_kind == "velocity" else np.clip(robot.qd, -vcap, vcap)
                n_iv = len(layer.interventions)
                a = _fuzz_action(rng, kind, 0.06 if kind == "position" else 0.2)
                if kind == "position":
                    layer.send_joint_position(q_before + a)
                    sent = robot.calls[-1][1]
                    assert np.all(np.isfinite(sent))
                    assert np.all(sent >= lo - tol) and np.all(sent <= hi + tol)
                    assert np.all(np.abs(sent - q_before) <= vcap * dt + tol)
                    pos = FK(sent)[0]
                else:
                    layer.send_joint_velocity(a)
                    sent = robot.calls[-1][1]
                    assert np.all(np.isfinite(sent))
                    assert np.all(np.abs(sent) <= vcap + tol)
                    assert np.all(q_before + sent * dt >= lo - tol) and np.all(q_before + sent * dt <= hi + tol)
                    assert np.all(q_before + sent * L >= lo - tol) and np.all(q_before + sent * L <= hi + tol)
                    new_kinds = {iv.kind for iv in layer.interventions[n_iv:]}
                    if np.any(np.abs(sent - v_before) > acap * dt + 1e-9):
                        # only a hard limit may brake harder than the acceleration cap, and only towards rest
                        assert new_kinds & {"joint_limit", "workspace"}, new_kinds
                        assert np.all(np.abs(sent) <= np.abs(v_before) + acap * dt + 1e-9)
                        hard_brakes += 1
                    pos = FK(q_before + sent * L)[0]
                    assert np.all((FK(robot.q)[0] >= box_lo - 1e-9) & (FK(robot.q)[0] <= box_hi + 1e-9))
                assert np.all(pos >= box_lo - 1e-9) and np.all(pos <= box_hi + 1e-9), pos
                assert np.all(robot.q >= lo - tol) and np.all(robot.q <= hi + tol)
                n_checked[kind] += 1
                total += 1
                if total >= 10_000:
                    break
        finally:
            layer.close()
    assert total == 10_000 and min(n_checked.values()) > 4000
    # braking beyond the acceleration cap is the rare exception, not the rule
    assert hard_brakes < 0.05 * n_checked["velocity"], hard_brakes


def test_interventions_are_recorded_and_logged(caplog):
    robot, layer = _layer()
    with caplog.at_level(logging.INFO, logger="actionbench.plugins.backends.real.safety"):
        layer.send_joint_position(HOME + 1.0)  # too far in one step
        layer.send_joint_velocity(np.full(7, np.nan))
        layer.send_joint_velocity(np.full(7, 10.0))
    kinds = [iv.kind for iv in layer.interventions]
    assert "velocity_cap" in kinds and "non_finite" in kinds and "acceleration_cap" in kinds
    iv = next(i for i in layer.interventions if i.kind == "velocity_cap")
    assert iv.reason and len(iv.before) == 7 and len(iv.after) == 7 and iv.time > 0
    assert "safety velocity_cap" in caplog.text
    d = iv.as_dict()
    assert set(d) == {"time", "kind", "reason", "before", "after"}
    drained = layer.pop_interventions()
    assert drained and layer.interventions == []
    layer.close()


def test_joint_limits_hold_at_the_margin():
    p = SafetyParams()
    hi = np.asarray(p.q_max) - p.joint_margin
    start = HOME.copy()
    start[0] = hi[0] - 0.01
    robot, layer = _layer(FakeRobot(start), watchdog_timeout_s=5.0, lookahead_s=0.1)
    for _ in range(50):
        layer.send_joint_velocity(np.array([2.0, 0, 0, 0, 0, 0, 0]))
        assert robot.q[0] <= hi[0] + 1e-12
    for _ in range(20):
        layer.send_joint_position(robot.q + np.array([1.0, 0, 0, 0, 0, 0, 0]))
        assert robot.q[0] <= hi[0] + 1e-12
    assert any(iv.kind == "joint_limit" for iv in layer.interventions)
    layer.close()


def test_workspace_box_stops_a_descent():
    robot, layer = _layer(watchdog_timeout_s=5.0, lookahead_s=0.1)
    # joint 4 straightens the arm: the TCP moves down/forward towards the table
    for _ in range(200):
        layer.send_joint_velocity(np.array([0, 0.6, 0, 0.3, 0, 0, 0]))
        pos = FK(robot.q)[0]
        assert pos[2] >= layer.params.workspace_min[2] - 1e-9
        assert np.all(pos >= layer.box_lo - 1e-9) and np.all(pos <= layer.box_hi + 1e-9)
    assert any(iv.kind == "workspace" for iv in layer.interventions)
    layer.close()


def test_outside_the_box_only_moves_back_in():
    p = SafetyParams()
    robot, layer = _layer(watchdog_timeout_s=5.0, lookahead_s=0.1)
    # put the fake arm outside the box (e.g. after drifting), then command further out and back in
    q_out = HOME.copy()
    q_out[1] += 0.55
    assert not np.all(FK(q_out)[0] >= np.asarray(p.workspace_min))
    robot.q = q_out.copy()
    viol0 = layer._box_violation(FK(robot.q)[0])
    layer.send_joint_position(robot.q + np.array([0, 0.05, 0, 0, 0, 0, 0]))  # further down: refused
    np.testing.assert_allclose(robot.q, q_out)
    layer.send_joint_position(robot.q - np.array([0, 0.05, 0, 0, 0, 0, 0]))  # back up: allowed
    assert layer._box_violation(FK(robot.q)[0]) < viol0
    layer.close()


def test_reduced_speed_mode_scales_caps_and_robot_dynamics():
    robot, layer = _layer(speed_factor=0.25, watchdog_timeout_s=5.0, lookahead_s=0.1)
    assert "set_speed_factor" in robot.names()
    for _ in range(30):
        layer.send_joint_velocity(np.full(7, 5.0))
    sent = robot.calls[-1][1]
    np.testing.assert_allclose(np.abs(sent), np.minimum(0.25 * np.asarray(layer.params.qd_max), np.abs(sent)))
    assert np.all(np.abs(sent) <= 0.25 * np.asarray(layer.params.qd_max) + 1e-12)
    q_before = robot.q.copy()
    layer.send_joint_position(robot.q + 1.0)
    assert np.all(np.abs(robot.q - q_before) <= 0.25 * np.asarray(layer.params.qd_max) * 0.04 + 1e-9)
    layer.close()


def test_collision_thresholds_are_set_at_start():
    robot, layer = _layer(collision=CollisionThresholds(upper_torque=(30.0,) * 7))
    assert robot.names()[0] == "set_collision_thresholds"
    assert robot.thresholds.upper_torque == (30.0,) * 7
    layer.close()


def test_watchdog_stops_within_the_timeout():
    robot, layer = _layer(watchdog_timeout_s=0.1)
    layer.send_joint_velocity(np.full(7, 0.1))
    t_cmd = layer._last_cmd_t
    time.sleep(0.3)
    stops = [c for c in robot.names() if c == "stop"]
    assert len(stops) == 1  # once, not every watchdog tick
    (last, t_issued, t_returned), = layer.watchdog_stops
    assert last == t_cmd
    assert 0.1 <= t_issued - last <= 0.1 + 0.03
    assert t_issued <= t_returned
    assert [iv.kind for iv in layer.interventions].count("watchdog") == 1
    # a fresh command re-arms it; an explicit stop disarms it
    layer.send_joint_velocity(np.zeros(7))
    layer.stop()
    time.sleep(0.2)
    assert len(layer.watchdog_stops) == 1
    layer.close()


def test_streaming_at_25hz_never_trips_the_watchdog():
    robot, layer = _layer(watchdog_timeout_s=0.1)
    for _ in range(12):
        layer.send_joint_velocity(np.zeros(7))
        time.sleep(0.04)
    layer.stop()
    assert layer.watchdog_stops == []
    layer.close()


def test_dry_run_sends_nothing():
    robot, layer = _layer(dry_run=True, watchdog_timeout_s=0.05)
    q0 = robot.q.copy()
    layer.read()
    for _ in range(20):
        layer.send_joint_velocity(np.full(7, 1.0))
        layer.send_joint_position(q0 + 0.5)
        layer.wait_for_next_cycle()
    time.sleep(0.15)  # let the watchdog fire: in dry-run its stop is not sent either
    layer.gripper_grasp()
    layer.gripper_open()
    layer.move_to_joints(HOME)
    layer.stop()
    layer.recover()
    sent = [n for n in robot.names() if n not in ("read", "wait_for_next_cycle")]
    assert sent == [], sent
    np.testing.assert_array_equal(robot.q, q0)
    logged = [what for _, what, _ in layer.dry_run_log]
    assert logged.count("send_joint_velocity") == 20 and logged.count("send_joint_position") == 20
    assert {"gripper_grasp", "gripper_open", "move_to_joints", "stop", "set_collision_thresholds"} <= set(logged)
    assert any(iv.kind == "dry_run" for iv in layer.interventions)
    assert layer.watchdog_stops  # the watchdog still ran
    layer.close()
    assert robot.names()[-1] != "stop"


def test_abort_key_stops_at_once_and_raises():
    key = threading.Event()
    robot = FakeRobot()
    layer = SafetyLayer(robot, SafetyParams(watchdog_timeout_s=5.0), fk=FK, abort=key)
    layer.send_joint_velocity(np.full(7, 0.1))
    key.set()
    t0 = time.monotonic()
    while "stop" not in robot.names() and time.monotonic() - t0 < 1.0:
        time.sleep(0.001)
    assert "stop" in robot.names() and time.monotonic() - t0 < 0.05  # from the watchdog thread
    with pytest.raises(OperatorAbort):
        layer.send_joint_velocity(np.zeros(7))
    with pytest.raises(OperatorAbort):
        layer.read()
    assert any(iv.kind == "abort" for iv in layer.interventions)
    key.clear()
    layer.reset_abort()
    layer.send_joint_velocity(np.zeros(7))
    layer.close()


def test_abort_callable_and_programmatic_abort():
    flag = {"on": False}
    robot = FakeRobot()
    layer = SafetyLayer(robot, SafetyParams(), fk=FK, abort=lambda: flag["on"])
    flag["on"] = True
    with pytest.raises(OperatorAbort):
        layer.send_joint_position(HOME)
    flag["on"] = False
    layer.reset_abort()
    layer.abort("test")
    with pytest.raises(OperatorAbort, match="test"):
        layer.gripper_grasp()
    layer.close()


def test_recovery_only_between_episodes():
    robot, layer = _layer()
    with layer.episode():
        with pytest.raises(SafetyError):
            layer.recover()
    layer.recover()
    assert "recover" in robot.names()
    assert any(iv.kind == "recover_refused" for iv in layer.interventions)
    layer.close()


def test_homing_target_is_checked():
    robot, layer = _layer()
    layer.move_to_joints(HOME)
    np.testing.assert_allclose(robot.q, HOME)
    with pytest.raises(SafetyError):
        layer.move_to_joints(np.zeros(7))  # straight up: TCP above the box
    with pytest.raises(SafetyError):
        layer.move_to_joints(np.full(7, np.nan))
    layer.close()


def test_bad_shapes_and_params():
    robot, layer = _layer()
    with pytest.raises(SafetyError):
        layer.send_joint_position(np.zeros(6))
    layer.close()
    with pytest.raises(ValueError):
        SafetyParams(joint_margin=0.4, q_min=(0.0,) * 7, q_max=(0.5,) * 7)
    with pytest.raises(ValueError):
        SafetyParams(workspace_min=(1, 0, 0), workspace_max=(0, 1, 1))
    with pytest.raises(ValueError):
        SafetyParams(speed_factor=0.0)


# --------------------------------------------------------------------------- operator protocol

from actionbench.core import EpisodeSpec  # noqa: E402
from actionbench.plugins.backends.real.operator import AbortKey, OperatorConsole, TrialPose, run_trials  # noqa: E402


class Script:
    """An input function that answers prompts from a list and records them."""

    def __init__(self, answers):
        self.answers = list(answers)
        self.prompts = []

    def __call__(self, prompt):
        self.prompts.append(prompt)
        if not self.answers:
            raise EOFError
        return self.answers.pop(0)


def test_operator_walks_through_trials_and_stores_each_at_once():
    trials = [EpisodeSpec(i, 100 + i, (0.55 + 0.01 * i, -0.05 + 0.02 * i), 0.1 * i) for i in range(5)]
    script = Script([
        "", "y",            # trial 0: place, run, success
        "what?", "s",       # trial 2: a typo is asked again, then skip
        "", "",             # trial 3: run; Enter accepts the measured outcome (failure)
        "", "",             # trial 4: run -> the abort key fires; Enter = recover and continue
    ])
    out = []
    stored = []
    recovered = []

    def run_episode(pose):
        if pose.index == 4:
            raise OperatorAbort("aborted: operator abort key")
        return {"success": pose.index == 0, "steps": 10 + pose.index}

    records = run_trials(trials, run_episode, stored.append, OperatorConsole(script, out.append), done={1}, recover=lambda: recovered.append(1))
    assert records == stored
    assert [(r["trial"], r["status"], r["success"]) for r in stored] == [
        (0, "done", True), (2, "skipped", False), (3, "done", False), (4, "aborted", False)]
    assert stored[0]["success_auto"] is True and stored[0]["steps"] == 10 and stored[0]["seed"] == 100
    assert stored[2]["operator_answer"] == "failure" and stored[2]["success_auto"] is False
    assert stored[3]["error"].startswith("aborted") and recovered == [1]
    assert "place the cube at start pose 0 (x=0.550 m, y=-0.050 m, yaw=+0.0 deg)" in script.prompts[0]
    assert not any("start pose 1" in p for p in script.prompts)  # already stored: resumed session
    assert any("not understood" in line for line in out)


def test_operator_abort_ends_the_session_and_keeps_what_finished():
    poses = [TrialPose(i, 0.6, 0.0, 0.0) for i in range(3)]
    stored = []
    script = Script(["", "n", "a"])
    run_trials(poses, lambda p: {}, stored.append, OperatorConsole(script, lambda s: None))
    assert [(r["trial"], r["status"], r["success"]) for r in stored] == [(0, "done", False)]
    stored.clear()
    run_trials(poses, lambda p: {}, stored.append, OperatorConsole(Script([]), lambda s: None))  # end of input = abort
    assert stored == []


def test_a_failing_episode_is_stored_as_an_error_and_the_operator_decides():
    stored = []

    def boom(pose):
        raise RuntimeError("reflex: cartesian_reflex")

    script = Script(["", "a"])  # run, then end the session instead of recovering
    run_trials([TrialPose(0, 0.6, 0.0, 0.0), TrialPose(1, 0.6, 0.0, 0.0)], boom, stored.append, OperatorConsole(script, lambda s: None))
    assert len(stored) == 1 and stored[0]["status"] == "error" and "cartesian_reflex" in stored[0]["error"]


def test_abort_key_from_the_terminal_stops_the_safety_layer():
    lines = iter(["", "nothing", "a"])
    gate = threading.Event()

    def typed(prompt):
        gate.wait(1.0)
        try:
            return next(lines)
        except StopIteration:
            raise EOFError from None

    key = AbortKey()
    robot = FakeRobot()
    layer = SafetyLayer(robot, SafetyParams(watchdog_timeout_s=5.0), fk=FK, abort=key)
    layer.send_joint_velocity(np.zeros(7))
    key.watch_input(typed)
    gate.set()
    t0 = time.monotonic()
    while "stop" not in robot.names() and time.monotonic() - t0 < 2.0:
        time.sleep(0.002)
    assert key.is_set() and "'a'" in key.reason
    assert "stop" in robot.names()
    with pytest.raises(OperatorAbort):
        layer.send_joint_velocity(np.zeros(7))
    layer.close()


def test_operator_object_for_the_episode_loop():
    from actionbench.plugins.backends.real.operator import Operator

    out = []
    script = Script(["", "a"])
    op = Operator(OperatorConsole(script, out.append), install_sigint=False)
    ep = EpisodeSpec(3, 7, (0.6, 0.05), 0.3)
    op.abort_key.set("stale")
    op.place_cube(ep)  # Enter: placed; a stale abort from the placement is cleared
    assert "start pose 3 (x=0.600 m, y=+0.050 m, yaw=+17.2 deg)" in script.prompts[0]
    assert not op.abort_requested()
    op.abort_key.set("typed a")
    assert op.abort_requested()
    op.episode_done({"episode": 3, "termination": "success", "success": True, "steps": 40})
    assert "termination=success" in out[-1] and op.records
    with pytest.raises(OperatorAbort):
        op.place_cube(ep)  # "a": the session ends
    # the loop's SafetyLayer takes the same key
    layer = SafetyLayer(FakeRobot(), SafetyParams(), fk=FK, abort=op.abort_key, dry_run=True, speed_factor=0.5, watchdog_s=0.2)
    assert layer.dry_run and layer.speed_factor == 0.5 and layer.params.watchdog_timeout_s == 0.2
    with pytest.raises(OperatorAbort):
        layer.send_joint_velocity(np.zeros(7))
    layer.close()
