"""The real backend against franka-sim, a MuJoCo server that speaks the libfranka protocol.

franka-sim (PyPI ``franka-sim``) needs numpy 1.26 and mujoco < 3.3, so it lives in its
own virtualenv (``.ci/franka_sim.sh`` builds it and CI passes its interpreter in
``ACTIONBENCH_FRANKA_SIM_PY``). The fixture unpacks Menagerie's FR3 model (the shared
test asset) into a temporary folder, hands it to the server through ``$FR3_MJCF`` (the
variable franka-sim documents for offline use), and starts the server bound to
127.0.0.1 only (its own CLI binds 0.0.0.0, so a small launcher passes the host; its
UDP state socket is bound to 127.0.0.1 too). The client is the real franky wheel
(libfranka 0.21.2, robot server version 10, which is what franka-sim serves), so the
driver, RobotIO and safety layer run end to end over the real wire protocol, with the
server's motion-limit reflexes enforced.

The tests at the top use a fake ArmDriver (the adapter's interface boundary) and run
everywhere; the ``franka_sim`` ones skip cleanly when the server environment is absent.
"""

from __future__ import annotations

import functools
import os
import re
import signal
import socket
import subprocess
import tarfile
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from actionbench.plugins.backends.real.driver import ArmDriver, ArmDriverState, CollisionThresholds, DriverError, FrankyDriver
from actionbench.plugins.backends.real.franky_io import FrankyRobotIO, GraspParams
from actionbench.plugins.backends.real.safety import SafetyLayer, SafetyParams
from actionbench.tasks.panda.kinematics import forward_kinematics

HOME = np.array([-0.01267, 0.23113, 0.01397, -2.11848, -0.00838, 2.33091, 0.80890])
REPO = Path(__file__).resolve().parents[1]
SIM_PY = os.environ.get("ACTIONBENCH_FRANKA_SIM_PY")
#: The server aborts a motion that breaks the FCI's limits with a reflex, as the robot
#: does (on by default, as in CI; ``ACTIONBENCH_FRANKA_SIM_STRICT=0`` only logs them).
#: test_motion_limit_report prints what the server logged and how close the commands came.
STRICT = os.environ.get("ACTIONBENCH_FRANKA_SIM_STRICT", "1") != "0"
#: Reflexes found (and cleared) between tests: a test that ends in one would otherwise
#: leave the arm in Reflex mode and fail every later test; test_motion_limit_report fails
#: on any.
REFLEXES: list[str] = []
#: Violations the server logged within LATE_WINDOW_S after a late cycle: one the client missed
#: (franky's control thread got no CPU for a few ms: this host has no real-time kernel, as the
#: robot PC must; the server extrapolated the cycle and the next command jumped) or a state the
#: server itself sent late (its Python threads; a real Control box is never late). The test (or
#: the fixture's first homing move) that met one ran again (:func:`retry_host_timing`);
#: test_motion_limit_report lists them and fails on every other violation.
HOST_TIMING: list[str] = []
#: The server-log lines that mark a late cycle, by what was late (the launcher's command_peaks
#: logger writes them).
HOST_LATE_EVENTS = {"missed cycle": "command missed:", "late state": "state late:"}
#: With the server only logging, a stream disturbed by a late cycle went on breaking the limits
#: for up to 50 ms after it (235 violations in one run, all 0-50 ms after a late cycle, 222 within
#: 30 ms; 2026-12-25, docs/real-robot.md); strict, the first of them ends the motion.
LATE_WINDOW_S = 0.050
#: Attempts of a test whose failures all came with host-timing violations only: on a 2-core
#: host 4 of 36 strict runs met such a violation in the same test twice in a row, and with three
#: attempts 1 of 12 and later 2 of 5 three times, each in the fuzzed-policy test (2026-12-25,
#: docs/real-robot.md).
HOST_TIMING_ATTEMPTS = 5
#: Tests skipped because every attempt met host-timing violations only: the host was too late
#: for a 1 kHz loop while they ran, so the server could not judge their commands. A stream that
#: breaks the limits by itself fails instead: each of its attempts would need a late cycle in the
#: LATE_WINDOW_S before its first violation, and those windows covered 1-68 % of a run's log
#: (median 13 %, 43 runs on a 2-core VM, 2026-12-25, docs/real-robot.md).
HOST_TIMING_SKIPS: list[str] = []
SERVER_LOG: list[Path] = []  # the franka_sim fixture's server log
#: (test, attempt, the server-log line it started at) of every attempt, so that the report names
#: the test each violation came in.
ATTEMPTS: list[tuple[str, int, int]] = []


def _log_time(line: str) -> datetime:
    return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")


def _after_late_cycles(log_lines: list[str], marker: str):
    """(line, whether it came within LATE_WINDOW_S after a late cycle: HOST_LATE_EVENTS) for
    each line of ``log_lines`` that contains ``marker``."""
    late = []
    for line in log_lines:
        if any(event in line for event in HOST_LATE_EVENTS.values()):
            late.append(_log_time(line))
        elif marker in line:
            t = _log_time(line)
            yield line, any(0.0 <= (t - m).total_seconds() <= LATE_WINDOW_S for m in late)


def host_timing_split(log_lines: list[str]) -> tuple[list[str], list[str]]:
    """The server's motion-limit violations in ``log_lines``: those that came within
    LATE_WINDOW_S after a late cycle (HOST_LATE_EVENTS), and the rest (the command stream's own)."""
    timing, own = [], []
    for line, after_late in _after_late_cycles(log_lines, "motion limit violated"):
        (timing if after_late else own).append(line)
    return timing, own


def since_late(violation: str, log_lines: list[str]) -> str:
    """How long before ``violation`` the client last missed a cycle and the server last sent a
    state late (the report prints it beside each violation of the commands' own)."""
    t = _log_time(violation)
    ago = {}
    for line in log_lines:
        for key, event in HOST_LATE_EVENTS.items():
            if event in line and _log_time(line) <= t:
                ago[key] = 1e3 * (t - _log_time(line)).total_seconds()
    return "(" + ", ".join(f"last {key} {ms:.0f} ms before" for key, ms in ago.items()) + ")" if ago else "(no late cycle before it)"


def closest_approaches(log_lines: list[str]) -> list[str]:
    """Per quantity, the largest peak of the commands the server logged (it logs one each time a
    peak grows, so the last is the largest). One logged within LATE_WINDOW_S after a late cycle
    measures the host's timing rather than the commands: the line then names the largest logged
    outside those windows, before it."""
    peaks, own_peaks = {}, {}
    for line, after_late in _after_late_cycles(log_lines, "command peak: "):
        m = re.search(r"command peak: (.+) ([0-9.]+ of its limit \(joint \d\))", line)
        if m:
            peaks[m.group(1)] = (m.group(2), after_late)
            if not after_late:
                own_peaks[m.group(1)] = m.group(2)
    out = []
    for name, (peak, after_late) in peaks.items():
        if not after_late:
            out.append(f"{name} at {peak}")
        else:
            own = f"at {own_peaks[name]}" if name in own_peaks else "no peak logged"
            out.append(f"{name} {own} outside the {1e3 * LATE_WINDOW_S:.0f} ms after late cycles (before {peak} within them)")
    return out


def retry_host_timing(what: str, attempt, log: Path, attempts: int = HOST_TIMING_ATTEMPTS):
    """``attempt()``, run again (up to ``attempts`` times in all) while it fails and every
    violation the server logged to ``log`` while it ran came right after late cycles (the
    host's timing, not the commands: :func:`host_timing_split`). A failure with a violation of the commands'
    own, or with none logged, stands; where all ``attempts`` failed with host-timing violations
    only, the test is skipped, saying so (the host could not run franka-sim's 1 kHz loop on
    time while it ran)."""
    for n in range(1, attempts + 1):
        start = len(log.read_text().splitlines())
        ATTEMPTS.append((what, n, start))
        try:
            return attempt()
        except Exception:
            timing, own = host_timing_split(log.read_text().splitlines()[start:])
            if not timing or own:
                raise
            HOST_TIMING.extend(f"{what} (attempt {n}): {line.split('motion limit violated: ')[-1]}" for line in timing)
    HOST_TIMING_SKIPS.append(what)
    pytest.skip(
        f"{what}: all {attempts} attempts ended in a motion-limit reflex right after a late cycle "
        "(this host ran franka-sim's 1 kHz loop late; docs/real-robot.md)"
    )


def rerun_after_host_timing_violation(test):
    """``test`` under :func:`retry_host_timing` (each test starts from the home pose, clearing a
    reflex the last attempt ended in)."""

    @functools.wraps(test)
    def run(*args, **kwargs):
        return retry_host_timing(test.__name__, lambda: test(*args, **kwargs), SERVER_LOG[0])

    return run


# --------------------------------------------------------------------------- fake driver


class FakeDriver(ArmDriver):
    def __init__(self):
        self.q = HOME.copy()
        self.calls = []
        self.connected = False

    def connect(self):
        self.connected = True

    def close(self):
        self.connected = False

    def read_state(self):
        pose = np.eye(4)
        pose[:3, 3] = [0.5, 0.0, 0.2]
        return ArmDriverState(self.q.copy(), np.zeros(7), self.q.copy(), np.zeros(7), pose, 0.08, False, time.monotonic(), 1.0)

    def set_joint_position_target(self, q):
        self.calls.append(("pos", np.array(q)))
        self.q = np.array(q)

    def set_joint_velocity_target(self, qd):
        self.calls.append(("vel", np.array(qd)))

    def move_to_joints(self, q, speed_factor=0.1, min_duration_s=None):
        self.calls.append(("move", np.array(q), speed_factor, min_duration_s))
        self.q = np.array(q)

    def stop(self, wait=False):
        self.calls.append(("stop",))

    def gripper_move(self, width, speed=0.1):
        return True

    def gripper_grasp(self, width=0.0, speed=0.1, force=4.0, epsilon_inner=0.005, epsilon_outer=0.1):
        self.calls.append(("grasp", width, speed, force, epsilon_inner, epsilon_outer))
        return True

    def gripper_open(self, speed=0.1):
        self.calls.append(("open", speed))
        return True

    def set_collision_thresholds(self, thresholds):
        self.calls.append(("thresholds", thresholds))

    def recover(self):
        self.calls.append(("recover",))
        return True

    def set_impedance(self, k, d=None):
        self.calls.append(("impedance", k, d))

    def set_speed_factor(self, factor):
        self.calls.append(("speed", factor))


def test_robot_io_on_a_fake_driver_plumbs_commands_and_state():
    drv = FakeDriver()
    io = FrankyRobotIO(drv, None, grasp=GraspParams(settle_s=0.0))
    assert drv.connected
    m = io.read()
    np.testing.assert_allclose(m.q, HOME)
    np.testing.assert_allclose(m.ee_pos, [0.5, 0.0, 0.2])
    assert m.image is None and m.finger_width == 0.08 and not m.collided
    io.send_joint_position(HOME + 0.01)
    io.send_joint_velocity(np.zeros(7))
    assert io.gripper_grasp() is True
    io.gripper_open()
    io.move_to_joints(HOME, duration=2.0)
    assert [c[0] for c in drv.calls] == ["pos", "vel", "grasp", "open", "move"]
    assert drv.calls[2][1:] == (0.0, 0.1, 4.0, 0.005, 0.1)  # the reference's grasp call
    assert drv.calls[-1][3] == 2.0
    io_fk = FrankyRobotIO(FakeDriver(), None, ee_source="fk")
    np.testing.assert_allclose(io_fk.read().ee_pos, forward_kinematics(HOME)[0])
    io.close()
    assert not drv.connected


class ShortStoppingDriver(FakeDriver):
    """Ends each joint move ``short`` rad before the target on joint 7 (franka-sim's lag)."""

    def __init__(self, short):
        super().__init__()
        self.short = list(short)

    def move_to_joints(self, q, speed_factor=0.1, min_duration_s=None):
        super().move_to_joints(q, speed_factor, min_duration_s)
        self.q[6] -= self.short.pop(0) if self.short else 0.0


def test_homing_recommands_until_the_pose_is_reached_and_else_raises():
    drv = ShortStoppingDriver([0.022, 0.0])
    io = FrankyRobotIO(drv, None, grasp=GraspParams(settle_s=0.0))
    io.move_to_joints(HOME, duration=2.0)
    moves = [c for c in drv.calls if c[0] == "move"]
    assert len(moves) == 2 and moves[0][3] == 2.0 and moves[1][3] is None  # the re-command covers the residual only
    np.testing.assert_allclose(drv.q, HOME)
    drv = ShortStoppingDriver([0.004])  # inside homing_tolerance: one move
    FrankyRobotIO(drv, None).move_to_joints(HOME)
    assert sum(c[0] == "move" for c in drv.calls) == 1
    drv = ShortStoppingDriver([0.02] * 5)
    with pytest.raises(DriverError, match=r"after 3 moves joint 7 is still 0.0200 rad"):
        FrankyRobotIO(drv, None, homing_attempts=3).move_to_joints(HOME)
    assert sum(c[0] == "move" for c in drv.calls) == 3


def test_robot_io_from_backend_params_builds_its_parts():
    from types import SimpleNamespace

    from actionbench.plugins.backends.real.franky_io import FrankyIOParams, _build, _io_params

    backend_params = SimpleNamespace(robot_ip="10.0.0.9", camera_serial="123")
    env_spec = SimpleNamespace(cfg=SimpleNamespace(robot=SimpleNamespace(ctrl_dt=0.05)))
    p = _io_params(backend_params, env_spec)
    assert (p.host, p.camera.serial, p.ctrl_dt) == ("10.0.0.9", "123", 0.05)
    driver, camera = _build(FrankyIOParams(host="10.0.0.9", camera=None, joint_limits="fr3"))
    assert driver.host == "10.0.0.9" and driver.joint_limits == "fr3" and camera is None


def test_safety_layer_sets_thresholds_and_speed_through_the_robot_io():
    drv = FakeDriver()
    layer = SafetyLayer(FrankyRobotIO(drv, None), SafetyParams(speed_factor=0.5))
    assert ("speed", 0.5) in drv.calls
    assert any(c[0] == "thresholds" for c in drv.calls)
    layer.close()


def test_pacing_holds_25_hz_and_resyncs_after_an_overrun(monkeypatch):
    """The 25 Hz grid on a clock that moves only by the loop's work and the pacer's sleeps
    (``franky_io``'s ``time``), so the test judges the pacing rule, not the CPU's load."""
    from types import SimpleNamespace

    from actionbench.plugins.backends.real import franky_io

    clock = [100.0]

    def sleep(s):
        assert s > 0
        clock[0] += s

    monkeypatch.setattr(franky_io, "time", SimpleNamespace(monotonic=lambda: clock[0], sleep=sleep))
    io = FrankyRobotIO(FakeDriver(), None, ctrl_dt=0.04)
    io.wait_for_next_cycle()
    t0 = clock[0]
    for _ in range(10):
        clock[0] += 0.01  # work inside the cycle
        io.wait_for_next_cycle()
    assert clock[0] - t0 == pytest.approx(0.40) and io.overruns == 0
    clock[0] += 0.05  # a tick 10 ms late (less than a period): counted, the grid kept
    io.wait_for_next_cycle()
    assert io.overruns == 1 and io._last_overrun == pytest.approx(0.01)
    io.wait_for_next_cycle()  # the next tick is on the old grid: 30 ms of sleep, no drift
    assert clock[0] - t0 == pytest.approx(0.40 + 0.05 + 0.03)
    clock[0] += 0.1  # a stall longer than one period
    io.wait_for_next_cycle()
    assert io.overruns == 2
    t1 = clock[0]
    io.wait_for_next_cycle()  # the grid restarted from the late tick: one full period, no catch-up burst
    assert clock[0] - t1 == pytest.approx(0.04) and io.overruns == 2


def test_camera_frames_reach_the_measurement():
    pytest.importorskip("pyrealsense2", reason="pyrealsense2 is not installed")
    from actionbench.plugins.backends.real.camera import RealSenseCamera, SoftwareColourCamera

    sw = SoftwareColourCamera()
    cam = RealSenseCamera(sensor=sw.sensor, profile=sw.profile)
    io = FrankyRobotIO(FakeDriver(), cam)
    img = np.zeros((480, 640, 3), np.uint8)
    img[..., 2] = 255  # red in BGR
    sw.push(img, timestamp_s=time.time() - 0.03)
    m = io.read()
    assert m.image.shape == (480, 640, 3) and tuple(m.image[0, 0]) == (255, 0, 0)
    assert m.extra["camera_latency_s"] == pytest.approx(0.03, abs=0.03)
    assert m.t_image <= m.t_state
    m2 = io.read()
    assert m2.extra["camera_frame_repeat"] is True
    io.close()


def test_planner_limits_keep_motion_switches_inside_the_margin():
    """The readings franky's motion switches add (planner_limits' docstring, measured on
    franka-sim) stay within dynamics_margin of the robot's limits, for both robots."""
    from actionbench.plugins.backends.real.driver import JOINT_DYNAMICS_LIMITS, planner_limits

    for robot, table in JOINT_DYNAMICS_LIMITS.items():
        for margin in (0.9, 0.5, 1.0):
            p = planner_limits(robot, margin)
            a, j = p["acceleration"], p["jerk"]
            np.testing.assert_allclose(p["velocity"], margin * table["velocity"])
            dt = 1e-3
            assert np.all(a / (2 * dt) + j / 6 <= margin * table["jerk"] + 1e-9), robot  # a position target replacing a motion
            assert np.all(7 * j / 6 <= margin * table["jerk"]), robot  # a position loop's first two commands
            assert np.all(3 * j / 2 <= margin * table["jerk"]), robot  # a velocity loop's first two commands
            assert np.all(a + j * dt / 2 <= margin * table["acceleration"] + 1e-9), robot  # a velocity target replacing a motion
    with pytest.raises(ValueError, match="lowpass_cutoff_hz"):
        FrankyDriver("127.0.0.1", lowpass_cutoff_hz=2000.0)
    assert FrankyDriver("127.0.0.1").lowpass_cutoff_hz == 1000.0  # libfranka's command filter off


def test_violations_right_after_late_cycles_are_told_apart():
    """The server log's violations within LATE_WINDOW_S after a late cycle (one the client missed
    or a state the server sent late) are the host's timing; one later, or with no late cycle
    before it, is the commands' own."""
    log = [
        "2026-12-25 01:21:38,388 INFO command_peaks: command missed: the client did not answer state 622; the server extrapolates the cycle",
        "2026-12-25 01:21:38,391 WARNING franka_sim.motion_limits: motion limit violated: joint_motion_generator_velocity_discontinuity: q_c joint 2 = -46.1 rad/s^2, limit 10 rad/s^2",
        "2026-12-25 01:21:38,450 WARNING franka_sim.motion_limits: motion limit violated: joint_motion_generator_acceleration_discontinuity: q_c joint 7 = -5022.5 rad/s^3, limit 5000 rad/s^3",
        "2026-12-25 01:21:39,002 INFO command_peaks: command peak: position-interface jerk 0.26 of its limit (joint 1)",
    ]
    timing, own = host_timing_split(log)
    assert timing == [log[1]] and own == [log[2]]
    assert host_timing_split(log[1:]) == ([], log[1:3])  # no missed cycle before either
    late = "2026-12-25 01:21:38,445 INFO command_peaks: state late: 4.1 ms after the last state (one a millisecond is due)"
    assert host_timing_split(log[1:2] + [late] + log[2:]) == ([log[2]], [log[1]])  # the server's own late state
    assert since_late(log[2], log[:3]) == "(last missed cycle 62 ms before)"
    assert since_late(log[2], log[1:2] + [late] + log[2:]) == "(last late state 5 ms before)"
    assert since_late(log[1], log[1:]) == "(no late cycle before it)"


def test_closest_approaches_tell_peaks_after_late_cycles_apart():
    """A command peak logged right after a late cycle is labelled as such, beside the largest
    logged outside those windows."""
    log = [
        "2026-12-25 01:21:38,100 INFO command_peaks: command peak: position-interface jerk 0.26 of its limit (joint 1)",
        "2026-12-25 01:21:38,200 INFO command_peaks: command peak: velocity-interface velocity 0.2438 of its limit (joint 1)",
        "2026-12-25 01:21:38,388 INFO command_peaks: command missed: the client did not answer state 622; the server extrapolates the cycle",
        "2026-12-25 01:21:38,391 INFO command_peaks: command peak: position-interface jerk 172.0000 of its limit (joint 4)",
        "2026-12-25 01:21:38,395 INFO command_peaks: command peak: position-acceleration jerk 0.5 of its limit (joint 2)",
    ]
    assert closest_approaches(log) == [
        "position-interface jerk at 0.26 of its limit (joint 1) outside the 50 ms after late cycles "
        "(before 172.0000 of its limit (joint 4) within them)",
        "velocity-interface velocity at 0.2438 of its limit (joint 1)",
        "position-acceleration jerk no peak logged outside the 50 ms after late cycles (before 0.5 of its limit (joint 2) within them)",
    ]
    assert closest_approaches(log[:2]) == ["position-interface jerk at 0.26 of its limit (joint 1)",
                                           "velocity-interface velocity at 0.2438 of its limit (joint 1)"]


def test_host_timing_failures_are_retried_and_others_stand(tmp_path):
    """retry_host_timing runs an attempt again only while its failures came with host-timing
    violations alone, at most HOST_TIMING_ATTEMPTS times in all."""
    missed = "2026-12-25 03:03:56,211 INFO command_peaks: command missed: the client did not answer state 390; the server extrapolates the cycle"
    late = "2026-12-25 03:03:56,213 WARNING franka_sim.motion_limits: motion limit violated: joint_motion_generator_velocity_discontinuity: q_c joint 2 = -11.5 rad/s^2, limit 10 rad/s^2"
    own = "2026-12-25 03:03:57,500 WARNING franka_sim.motion_limits: motion limit violated: joint_motion_generator_velocity_discontinuity: q_c joint 2 = -11.5 rad/s^2, limit 10 rad/s^2"
    log = tmp_path / "server.log"
    log.write_text(late + "\n")  # a violation from before the attempt is not the attempt's

    def attempt_that(*outcomes):
        calls = []

        def attempt():
            lines = outcomes[len(calls)]
            calls.append(lines)
            with open(log, "a") as f:
                f.writelines(line + "\n" for line in lines)
            if lines != ["ok"]:
                raise RuntimeError("reflex")
            return len(calls)
        return attempt, calls

    before = len(HOST_TIMING)
    attempt, calls = attempt_that([missed, late], [missed, late], ["ok"])
    assert retry_host_timing("t", attempt, log) == 3 and len(HOST_TIMING) == before + 2
    attempt, calls = attempt_that(*[[missed, late]] * HOST_TIMING_ATTEMPTS, ["ok"])
    with pytest.raises(pytest.skip.Exception, match=f"t: all {HOST_TIMING_ATTEMPTS} attempts"):  # the host's timing throughout
        retry_host_timing("t", attempt, log)
    assert len(calls) == HOST_TIMING_ATTEMPTS and HOST_TIMING_SKIPS[-1] == "t"
    HOST_TIMING_SKIPS.pop()
    attempt, calls = attempt_that(*[[missed, late]] * (HOST_TIMING_ATTEMPTS - 1), [missed, late, own], ["ok"])
    with pytest.raises(RuntimeError):  # an own violation in the last attempt fails
        retry_host_timing("t", attempt, log)
    for first in ([missed, late, own], [own], []):  # an own violation, or a failure with none logged
        attempt, calls = attempt_that(first, ["ok"])
        with pytest.raises(RuntimeError):
            retry_host_timing("t", attempt, log)
        assert len(calls) == 1
    del HOST_TIMING[before:]  # test_motion_limit_report lists the real runs' entries only


def test_driver_argument_checks_and_missing_connection():
    with pytest.raises(ValueError):
        FrankyDriver("127.0.0.1", relative_dynamics_factor=0.0)
    with pytest.raises(ValueError):
        FrankyDriver("127.0.0.1", position_mode="torque")
    with pytest.raises(DriverError):
        FrankyDriver("127.0.0.1").read_state()
    with pytest.raises(ValueError):
        CollisionThresholds(lower_torque=(30.0,) * 7)  # above the upper thresholds


# --------------------------------------------------------------------------- franka-sim

LAUNCHER = r'''
"""Start franka-sim's single-arm server bound to one host address (argv[1]); exit with
the process argv[2] (the test run), however that one ends."""
import logging, os, socket as _socket, sys, threading, time, types
host, parent, strict = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1"
STATE_LATE_S = 0.003
# The stand-in robot runs ahead of the test process in the scheduler, as a real Panda's
# Control box (its own computer) is never late for its 1 kHz cycle: without it, a busy CPU
# delays franka-sim's threads and the server judges a command a cycle late. nice -10 where
# permitted (root or CAP_SYS_NICE), else the default priority; CFS weights, not real-time
# scheduling, so a physics thread that cannot keep up never starves the machine.
try:
    os.nice(-10)
except OSError:
    pass
logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def _exit_with_parent():
    while True:
        time.sleep(0.5)
        try:
            os.kill(parent, 0)
        except OSError:
            os._exit(3)


threading.Thread(target=_exit_with_parent, daemon=True).start()


def _socket_factory(family=_socket.AF_INET, type=_socket.SOCK_STREAM, *args, **kwargs):
    s = _socket.socket(family, type, *args, **kwargs)
    if family == _socket.AF_INET and type == _socket.SOCK_DGRAM:
        s.bind((host, 0))  # the state/command datagrams: loopback only, not the wildcard
    return s


def _watch_commands():
    """Log how close the commanded stream comes to the limits the server judges it by,
    and every cycle the client missed (the server extrapolates those). Read-only: it
    recomputes the checker's own backward differences (franka-sim's private API, pinned
    by .ci/franka_sim.sh) and leaves its verdicts alone."""
    log = logging.getLogger("command_peaks")
    try:
        from franka_sim.limits import checker, tables
        from franka_sim.server.motion_session import MotionSessionMixin

        check_position, check_velocity = checker.MotionLimitChecker._check_position, checker.MotionLimitChecker._check_velocity
        extrapolate = MotionSessionMixin._extrapolate_missed_cycle
        gate, account = MotionSessionMixin._drain_gate, MotionSessionMixin._account_for_communication_cycle
    except (ImportError, AttributeError) as exc:
        log.warning("command peaks: not available for this franka-sim (%s)", exc)
        return
    peaks = {}

    def note(name, values, limits):  # logs a new peak once it is 0.005 above the last one logged
        ratios = [abs(v) / lim if lim > 0 else 0.0 for v, lim in zip(values, limits)]
        k = max(range(7), key=ratios.__getitem__)
        if ratios[k] >= peaks.get(name, 0.0) + 0.005:
            peaks[name] = ratios[k]
            log.info("command peak: %s %.4f of its limit (joint %d)", name, ratios[k], k + 1)

    def envelope(self, velocity):
        up = tables.upper_joint_velocity_limits(self._joint_positions)
        lo = tables.lower_joint_velocity_limits(self._joint_positions)
        return [u if v >= 0 else -l for v, u, l in zip(velocity, up, lo)]

    def position(self, command, cycles):
        if self._active and not self._first_command:
            v, a, j = self._joint.derivatives(command["q_c"], cycles)
            note("position-interface velocity", v, envelope(self, v))
            note("position-interface acceleration", a, tables.MAX_JOINT_ACCELERATION)
            note("position-interface jerk", j, tables.MAX_JOINT_JERK)
        return check_position(self, command, cycles)

    def velocity(self, command, cycles):
        if self._active and not self._first_command:
            a, j, _ = self._joint.derivatives(command["dq_c"], cycles)
            note("velocity-interface velocity", command["dq_c"], envelope(self, command["dq_c"]))
            note("velocity-interface acceleration", a, tables.MAX_JOINT_ACCELERATION)
            note("velocity-interface jerk", j, tables.MAX_JOINT_JERK)
        return check_velocity(self, command, cycles)

    def missed(self, closed_id):
        log.info("command missed: the client did not answer state %d; the server extrapolates the cycle", closed_id)
        return extrapolate(self, closed_id)

    # The stand-in robot's own lateness (a real Control box has none): a state that goes out
    # STATE_LATE_S or more after the last one during a motion, and one that goes out with the
    # client's last command still unapplied (the drain gate timed out).
    last_state = [0.0]

    def drain_gate(self, answer_deadline=0.0):
        waited = gate(self, answer_deadline)
        if waited >= self._DRAIN_GATE_TIMEOUT:
            log.info("state late: the server sends a state with the client's last command unapplied after %.1f ms", 1e3 * waited)
        return waited

    def cycle(self):
        now = time.perf_counter()
        gap, last_state[0] = now - last_state[0], now
        account(self)
        if gap >= STATE_LATE_S and self.robot_state.state["control_command_success_rate"] > 0:
            log.info("state late: %.1f ms after the last state (one a millisecond is due)", 1e3 * gap)

    checker.MotionLimitChecker._check_position = position
    checker.MotionLimitChecker._check_velocity = velocity
    MotionSessionMixin._extrapolate_missed_cycle = missed
    MotionSessionMixin._drain_gate = drain_gate
    MotionSessionMixin._account_for_communication_cycle = cycle


_watch_commands()
shim = types.SimpleNamespace(**{n: getattr(_socket, n) for n in dir(_socket) if not n.startswith("__")})
shim.socket = _socket_factory
import franka_sim.server.state_stream as state_stream
import franka_sim.gripper.server as gripper_server
state_stream.socket = shim
gripper_server.socket = shim
from franka_sim import FrankaSimServer

server = FrankaSimServer(host=host, enable_gripper=True, enforce_motion_limits=strict, enforce_comm_constraints=False)
try:
    server.start()
except KeyboardInterrupt:
    pass
finally:
    server.stop()
'''


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _fr3_archive() -> Path | None:
    for base in (REPO.parent / "shared", REPO / "shared"):
        p = base / "assets" / "menagerie" / "franka_fr3.tar.xz"
        if p.exists():
            return p
    return None


@pytest.fixture(scope="module")
def franka_sim(tmp_path_factory):
    if not SIM_PY:
        pytest.skip("ACTIONBENCH_FRANKA_SIM_PY is not set (.ci/franka_sim.sh builds the franka-sim virtualenv)")
    pytest.importorskip("franky", reason="franky-control (the [real] extra) is not installed")
    if not Path(SIM_PY).exists():
        pytest.fail(f"ACTIONBENCH_FRANKA_SIM_PY={SIM_PY} does not exist")
    archive = _fr3_archive()
    if archive is None:
        pytest.skip("the FR3 model archive (shared/assets/menagerie/franka_fr3.tar.xz) is not available")
    for port in (1337, 1338):  # libfranka's fixed command and gripper ports
        if not _port_free(port):
            pytest.skip(f"127.0.0.1:{port} is in use (another franka-sim or robot bridge running?)")
    work = tmp_path_factory.mktemp("franka_sim")
    with tarfile.open(archive, "r:xz") as tar:
        members = [m for m in tar.getmembers() if m.name.startswith("franka_fr3/")]
        tar.extractall(work, members=members, filter="data")
    model = work / "franka_fr3" / "fr3.xml"
    launcher = work / "serve.py"
    launcher.write_text(LAUNCHER)
    log_path = work / "server.log"
    env = {**os.environ, "FR3_MJCF": str(model), "PYTHONUNBUFFERED": "1"}
    env.pop("PYTHONPATH", None)
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [SIM_PY, str(launcher), "127.0.0.1", str(os.getpid()), "1" if STRICT else "0"], stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )

    import franky

    def tail():
        return log_path.read_text()[-4000:] if log_path.exists() else ""

    deadline = time.monotonic() + 60.0
    while True:
        if proc.poll() is not None:
            pytest.fail(f"franka-sim exited with code {proc.returncode}:\n{tail()}")
        try:
            probe = franky.Robot("127.0.0.1", realtime_config=franky.RealtimeConfig.Ignore)
            del probe
            break
        except Exception as exc:
            if time.monotonic() > deadline:
                proc.kill()
                pytest.fail(f"franka-sim did not accept a franky connection within 60 s ({exc}):\n{tail()}")
            time.sleep(0.2)
    SERVER_LOG[:] = [log_path]
    yield {"process": proc, "log": log_path, "model": model}
    proc.send_signal(signal.SIGINT)
    try:
        # a clean stop takes well under a second; one run of the full suite waited out 20 s here
        # (the server's stop() hung), so the kill comes after 5 s: nothing is read after this
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


@pytest.fixture(scope="module")
def sim_io(franka_sim):
    driver = FrankyDriver("127.0.0.1", realtime=False, joint_limits="fr3")  # franka-sim serves an FR3
    io = FrankyRobotIO(driver, None, ctrl_dt=0.04, grasp=GraspParams(settle_s=0.0), homing_speed_factor=0.3)
    try:
        # the first move of the module: a host-timing reflex here would error every test
        retry_host_timing("sim_io: first homing move", lambda: _home(io, duration=1.0), franka_sim["log"])
    except BaseException:
        io.close()  # else franky's control thread outlives the module and aborts the interpreter at exit
        raise
    yield io
    io.close()


def _joint_speed(io, window=0.05):
    """Speed from two positions ``window`` seconds of robot time apart. (With the Menagerie
    franka_fr3 model the sim's reported joint-7 velocity chatters at about +-0.08 rad/s while
    the joint holds its position to 1e-4 rad, so rest is judged from positions.) The window
    is on the robot's clock, not on wall time: franka-sim's clock slows when the machine is
    loaded, and a wall-clock window would then see less motion than there was."""
    m0 = io.read()
    t0 = m0.extra["robot_time_s"]
    wall_deadline = time.monotonic() + 10.0  # a stalled server clock fails here, not hangs
    while True:
        time.sleep(window / 5)
        m1 = io.read()
        dt = m1.extra["robot_time_s"] - t0
        if dt >= window:
            return np.abs(m1.q - m0.q) / dt
        assert time.monotonic() < wall_deadline, f"franka-sim's robot clock advanced only {dt:.3f} s in 10 s"


def _settle(io, timeout=5.0, stall_s=60.0):
    """Wait until the simulated arm is at rest (the sim servo settles after a motion ends).

    ``timeout`` is robot time: franka-sim's robot clock ran at 0.3-0.9x wall time on this
    2-core machine (2026-12-14), and a 5 s wall-clock wait missed by 6 ms once when the
    suite ran beside another job (2026-12-15). Judged on the robot's clock, the servo gets
    the same 5 s whatever the load. ``stall_s`` of wall time is only a backstop for a server
    whose clock stopped."""
    t_start = io.read().extra["robot_time_s"]
    wall_deadline = time.monotonic() + stall_s
    while np.max(_joint_speed(io)) > 0.01:
        elapsed = io.read().extra["robot_time_s"] - t_start
        assert elapsed < timeout, f"the simulated arm did not come to rest within {timeout} s of robot time"
        assert time.monotonic() < wall_deadline, f"franka-sim's robot clock advanced only {elapsed:.2f} s in {stall_s} s of wall time"


def _home(io, duration=0.5):
    # A test that ended in a reflex leaves the arm in Reflex mode; clear it here (as the
    # operator would, between trials) so later tests still test something, and record it
    # so test_motion_limit_report fails: the reflex is reported, not hidden.
    try:
        io.driver.stop(wait=True)
    except DriverError as exc:
        REFLEXES.append(f"stop before homing: {exc}")
    st = io.driver.read_state()
    if st.error or "Reflex" in st.extra["robot_mode"]:
        REFLEXES.append(f"{st.extra['robot_mode']}: {st.error}")
        io.recover()
    io.move_to_joints(HOME, duration=duration)
    _settle(io)
    m = io.read()
    np.testing.assert_allclose(m.q, HOME, atol=5e-3)
    return m



@pytest.mark.franka_sim
@rerun_after_host_timing_violation
def test_connect_and_read_state(sim_io, franka_sim):
    m = _home(sim_io)
    assert m.q.shape == (7,) and m.qd.shape == (7,) and m.ee_rot.shape == (3, 3)
    assert np.all(_joint_speed(sim_io) < 0.02)
    # franka-sim serves a hand-less FR3 and reports joint 7's frame as O_T_EE (no flange
    # offset, unlike a real robot, whose O_T_EE includes F_T_NE/NE_T_EE). FR3 and Panda share
    # the DH table, so the project's FK TCP is that frame moved 0.2104 m along z and turned
    # -45 deg about it (the Franka Hand mount): a cross-check of FK against the sim's kinematics.
    pos_fk, rot_fk = forward_kinematics(m.q)
    c, s = np.cos(-np.pi / 4), np.sin(-np.pi / 4)
    np.testing.assert_allclose(m.ee_pos + 0.2104 * m.ee_rot[:, 2], pos_fk, atol=2e-3)
    np.testing.assert_allclose(m.ee_rot @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), rot_fk, atol=5e-3)
    assert sim_io.driver.describe()["franky_version"]
    # the whole server, UDP included, is bound to loopback
    out = subprocess.run(["ss", "-H", "-tulnp"], capture_output=True, text=True).stdout if _has_ss() else ""
    pid = str(franka_sim["process"].pid)
    for line in out.splitlines():
        if f"pid={pid}," in line:
            assert "127.0.0.1:" in line, line


def _has_ss():
    from shutil import which

    return which("ss") is not None


@pytest.mark.franka_sim
@rerun_after_host_timing_violation
def test_joint_position_sequence(sim_io, capsys):
    _home(sim_io)
    amp = np.array([0.15, 0.0, 0.0, 0.15, 0.0, 0.0, 0.2])
    targets = [HOME + amp * np.sin(np.pi * k / 25) for k in range(1, 26)]  # 1 s out and back
    lag, reached = [], []
    sim_io.wait_for_next_cycle()
    for tgt in targets:
        sim_io.send_joint_position(tgt)
        sim_io.wait_for_next_cycle()
        q = sim_io.read().q
        lag.append(np.max(np.abs(q - tgt)))
        reached.append(q - HOME)
    # The arm follows the stream out and back: each moving joint reaches its amplitude.
    # (The lag behind the host's targets is printed, not bounded: the robot's motion
    # generator runs on the robot clock, which franka-sim ran at 0.3-0.9x wall time on this
    # machine, so the same stream lagged 0.03 rad in one run and 0.21 in another.)
    moving = amp > 0
    np.testing.assert_allclose(np.max(np.abs(reached), axis=0)[moving], amp[moving], rtol=0.1)
    # ...and comes to rest at the last target. Within 0.05 rad, not 5e-3: franka-sim's joint 7
    # overshoots on the way back and the sim's idle hold keeps the measured pose where the
    # motion ends (0.039 rad past the target in one suite run, 2026-12-14; a fixed 0.5 s wait
    # before had also left the arm 0.014-0.037 rad short when the sim ran slow). Homing, which
    # re-commands until within 5e-3 (test_connect_and_read_state and every test's _home),
    # is what puts each trial back on a precise pose.
    _settle(sim_io)
    m = sim_io.read()
    with capsys.disabled():
        print(
            f"\njoint position stream at 25 Hz on franka-sim: largest lag behind the target {max(lag):.3f} rad, "
            f"at rest {np.max(np.abs(m.q - targets[-1])):.4f} rad from the last target"
        )
    np.testing.assert_allclose(m.q, targets[-1], atol=0.05)
    assert not m.collided and m.extra["robot_error"] is None
    assert sim_io.overruns <= 3


@pytest.mark.franka_sim
@rerun_after_host_timing_violation
def test_joint_velocity_sequence(sim_io, capsys):
    _home(sim_io)
    q0 = sim_io.read().q
    v = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0, -0.2])
    steady = []
    sim_io.wait_for_next_cycle()
    for k in range(25):  # 1 s
        sim_io.send_joint_velocity(v)
        sim_io.wait_for_next_cycle()
        if k >= 10:
            m = sim_io.read()
            steady.append((m.t_state, m.extra["robot_time_s"], m.q, m.qd))
    sim_io.send_joint_velocity(np.zeros(7))
    _settle(sim_io)  # at rest again (a wait for rest, not a fixed 0.4 s: the sim's clocks vary)
    m = sim_io.read()
    # Steady-state speed on the physics' own clock. Neither clock the client sees is that
    # clock: franka-sim steps MuJoCo in one thread paced to wall time (slower under load) and
    # publishes states in another, and libfranka's robot time counts published states (1 ms
    # each), which ran at 0.29-0.98x wall time here (printed below), and made joint 1's speed read
    # 0.26 rad/s in a CI run. Joint 1's reported velocity is steady (std 3e-5 rad/s), so it is
    # checked directly and its displacement gives the physics time elapsed; joint 7's reported
    # velocity chatters (std 0.07 rad/s), so it is judged from its displacement over that time.
    (t_a, r_a, q_a, _), (t_b, r_b, q_b, _) = steady[0], steady[-1]
    qd1 = np.mean([s[3][0] for s in steady])
    assert qd1 == pytest.approx(0.2, abs=0.03)  # joint 1's reported velocity
    physics_dt = (q_b[0] - q_a[0]) / qd1
    np.testing.assert_allclose((q_b - q_a) / physics_dt, v, atol=0.05)
    # 1 s of commands on the wall clock is about `rtf` seconds of physics
    rtf = physics_dt / (t_b - t_a)
    with capsys.disabled():
        print(f"\nfranka-sim clocks over the velocity stream: physics at {rtf:.2f}x wall time, robot clock at {(r_b - r_a) / (t_b - t_a):.2f}x")
    moved = m.q - q0
    assert moved[0] == pytest.approx(0.2 * rtf, abs=0.05) and moved[6] == pytest.approx(-0.2 * rtf, abs=0.05)
    np.testing.assert_allclose(moved[1:6], 0.0, atol=0.01)


@pytest.mark.franka_sim
@rerun_after_host_timing_violation
def test_watchdog_stops_motion_on_franka_sim(sim_io, capsys):
    _home(sim_io)
    driver = sim_io.driver
    hold = driver.velocity_hold_s
    driver.velocity_hold_s = 2.0  # franky would hold the velocity for 2 s; only the watchdog can stop it sooner
    layer = SafetyLayer(sim_io, SafetyParams(watchdog_timeout_s=0.1), fk=forward_kinematics)
    try:
        sim_io.wait_for_next_cycle()
        for _ in range(15):
            layer.send_joint_velocity(np.array([0.3, 0, 0, 0, 0, 0, 0]))
            sim_io.wait_for_next_cycle()
        t_last = layer._last_cmd_t
        samples = []
        rest_since = None

        def keep_reading():
            # 0.9 s at least, then until the arm has been at rest for 0.15 s (at most 5 s: a
            # slow machine ran franka-sim's physics at 0.6-0.9x wall time)
            since = time.monotonic() - t_last
            rested = rest_since is not None and time.monotonic() - rest_since >= 0.15
            return since < 0.9 or (not rested and since < 5.0)

        while keep_reading():
            st = driver.read_state()
            samples.append((st.t - t_last, st.dq_d[0], st.qd[0]))
            resting = st.t > t_last and abs(st.dq_d[0]) < 1e-3 and abs(st.qd[0]) < 0.02
            rest_since = (rest_since or st.t) if resting else None
            time.sleep(0.001)  # a control loop sleeps between reads; a spinning one starves the watchdog's thread
        failed = [iv.reason for iv in layer.interventions if iv.kind == "watchdog" and "FAILED" in iv.reason]
        assert not failed, failed
        (last, t_stop, t_stop_returned), = layer.watchdog_stops
        assert last == t_last
        t = np.array([s[0] for s in samples])
        dq_d = np.array([s[1] for s in samples])
        dq = np.array([s[2] for s in samples])
        # it was still moving after the last command, as long as the velocity stayed commanded
        # (the reads in that window, not a fixed 50 ms one: on a loaded 2-core machine the
        # first read after the last command came later than 50 ms once, 2026-12-13)
        commanded = (t > 0) & (np.abs(dq_d) > 1e-3)
        assert commanded.any(), "no state was read while the velocity was still commanded"
        assert np.max(np.abs(dq[commanded])) > 0.25
        commanded_rest = t[np.argmax((np.abs(dq_d) < 1e-3) & (t > 0))]
        measured_rest = t[np.argmax((np.abs(dq) < 0.02) & (t > 0))]
        with capsys.disabled():
            print(
                f"\nwatchdog on franka-sim: stop issued {1e3 * (t_stop - t_last):.0f} ms after the last command "
                f"(franky's stop call returned {1e3 * (t_stop_returned - t_stop):.0f} ms later), "
                f"commanded velocity 0 after {1e3 * commanded_rest:.0f} ms, measured |dq| < 0.02 after {1e3 * measured_rest:.0f} ms"
            )
        # the watchdog fires on time (issued; until 2026-12-14 this read the time the stop call
        # returned, which adds franky's motion switch: 188 ms once on a loaded machine)
        assert t_stop - t_last <= 0.1 + 0.03
        # and the stop takes effect: a 0.3 rad/s joint decelerates in ~40 ms within the
        # FR3's limits; the rest is how long franky's (non-real-time here) control thread
        # takes to switch motions on a loaded 2-core machine: 45-320 ms seen
        assert commanded_rest - (t_stop - t_last) <= 0.5
        assert measured_rest <= commanded_rest + 0.05
        assert np.all(np.abs(dq[t > commanded_rest + 0.1]) < 0.02)
    finally:
        driver.velocity_hold_s = hold
        layer.close(close_inner=False)  # keep the module's robot connected
        driver.stop(wait=True)


@pytest.mark.franka_sim
@rerun_after_host_timing_violation
def test_dry_run_sends_nothing_to_franka_sim(sim_io):
    _home(sim_io)
    driver = sim_io.driver
    sent = []
    spies = ("set_joint_position_target", "set_joint_velocity_target", "stop", "gripper_grasp", "gripper_open", "move_to_joints", "recover", "set_collision_thresholds")
    originals = {name: getattr(driver, name) for name in spies}
    for name in spies:
        setattr(driver, name, lambda *a, _n=name, **k: sent.append(_n))
    layer = SafetyLayer(sim_io, SafetyParams(dry_run=True, watchdog_timeout_s=0.05), fk=forward_kinematics)
    try:
        q0 = layer.read().q
        for _ in range(20):
            m = layer.read()  # state (and camera) are read as usual
            layer.send_joint_velocity(np.full(7, 0.5))
            layer.send_joint_position(m.q + 0.05)
            sim_io.wait_for_next_cycle()
        layer.gripper_grasp()
        time.sleep(0.2)  # the watchdog fires; its stop is not sent either
        layer.stop()
        m = layer.read()
        assert sent == []
        assert not sim_io.driver.robot.is_in_control  # no motion was ever started
        # the arm stayed where it was (joint 7 creeps ~2 mrad/s in the sim's idle hold)
        np.testing.assert_allclose(m.q[:6], q0[:6], atol=1e-3)
        assert abs(m.q[6] - q0[6]) < 5e-3
        assert len(layer.dry_run_log) >= 40
    finally:
        layer.close(close_inner=False)
        for name, fn in originals.items():
            setattr(driver, name, fn)


@pytest.mark.franka_sim
@rerun_after_host_timing_violation
def test_safety_layer_in_the_loop_keeps_fuzzed_policies_inside_the_limits(sim_io):
    """Fuzzed actions through the safety layer on the simulated robot: the commands stay
    executable (no motion-limit reflex from the server) and the arm stays inside."""
    rng = np.random.default_rng(3)
    p = SafetyParams(watchdog_timeout_s=0.1)
    lo, hi = np.asarray(p.q_min) + p.joint_margin, np.asarray(p.q_max) - p.joint_margin
    for mode, scale in (("position", 0.06), ("velocity", 0.2)):
        _home(sim_io)
        layer = SafetyLayer(sim_io, p, fk=forward_kinematics)
        try:
            sim_io.wait_for_next_cycle()
            for _ in range(40):
                m = layer.read()
                a = rng.normal(0, 1, 7) * rng.choice([1.0, 1.0, 20.0])
                if mode == "position":
                    layer.send_joint_position(m.q + scale * a)
                else:
                    layer.send_joint_velocity(scale * a)
                sim_io.wait_for_next_cycle()
                assert np.all(m.q >= lo - 0.01) and np.all(m.q <= hi + 0.01)
                pos = forward_kinematics(m.q)[0]
                assert np.all(pos >= np.asarray(p.workspace_min) - 0.01) and np.all(pos <= np.asarray(p.workspace_max) + 0.01)
                assert m.extra["robot_error"] is None
            layer.stop()
        finally:
            layer.close(close_inner=False)
        assert layer.watchdog_stops == []


@pytest.mark.franka_sim
@rerun_after_host_timing_violation
def test_gripper_thresholds_and_recovery(sim_io):
    _home(sim_io)
    sim_io.gripper_open()
    time.sleep(0.1)
    assert sim_io.read().finger_width == pytest.approx(0.08, abs=2e-3)
    assert sim_io.gripper_grasp() is True  # width 0, eps_outer 0.1: closing on nothing still "succeeds", as on the robot
    m = sim_io.read()
    assert m.finger_width < 0.035  # which is why the task checks the width (failed grasp, facts section 4)
    sim_io.gripper_open()
    sim_io.set_collision_thresholds(CollisionThresholds())
    sim_io.recover()
    _home(sim_io)


@pytest.mark.franka_sim
@rerun_after_host_timing_violation
def test_impedance_mode_tracks_position_targets(sim_io):
    """franky's client-side joint impedance tracker (torque control) with the reference's gains."""
    _home(sim_io)
    driver = sim_io.driver  # franka-sim serves one client at a time: reuse the connection
    driver.position_mode = "impedance"
    try:
        driver.set_impedance([200, 200, 200, 200, 300, 200, 50], [50, 50, 50, 20, 20, 20, 10])  # reference facts 9.7
        target = HOME + np.array([0.05, 0, 0, 0.05, 0, 0, 0])
        sim_io.wait_for_next_cycle()
        t0 = time.monotonic()
        # stream the target for 1 s, and on (up to 5 s) until the arm is there: the sim's
        # physics ran at 0.6-0.9x wall time on this machine, so 1 s of wall time is less for it
        while True:
            sim_io.send_joint_position(target)
            sim_io.wait_for_next_cycle()
            m = sim_io.read()
            elapsed = time.monotonic() - t0
            if elapsed >= 5.0 or (elapsed >= 1.0 and np.max(np.abs(m.q - target)) < 0.02):
                break
        assert driver.robot.current_control_signal_type == driver._fr.ControlSignalType.Torques
        np.testing.assert_allclose(m.q, target, atol=0.02)
    finally:
        driver.stop(wait=True)
        driver.position_mode = "trajectory"
        driver._k = driver._d = None
    _home(sim_io)


@pytest.mark.franka_sim
@rerun_after_host_timing_violation
def test_robot_side_velocity_hold_stops_motion_within_100ms(sim_io, capsys):
    """The first line of the stale-command defence: every velocity target is a franky
    motion with a duration (``velocity_hold_s``, default 0.05 s = one 40 ms control period
    plus 10 ms of slack), so the robot's own 1 kHz loop ends it and brings the joints to
    rest without a message from the host. Timed on the robot's clock, which franky's hold
    counts (franka-sim's state stream runs slower than real time on a loaded 2-core
    machine; a real robot's clock is real time), from the state read just after the last
    command."""
    _home(sim_io)
    driver = sim_io.driver
    assert driver.velocity_hold_s == pytest.approx(0.05)
    # host watchdog out of the way (the velocity lookahead stays at its usual 0.1 s)
    layer = SafetyLayer(sim_io, SafetyParams(watchdog_timeout_s=5.0, lookahead_s=0.1), fk=forward_kinematics)
    try:
        sim_io.wait_for_next_cycle()
        for _ in range(15):
            layer.send_joint_velocity(np.array([0.3, 0, 0, 0, 0, 0, 0]))
            sim_io.wait_for_next_cycle()
        layer.send_joint_velocity(np.array([0.3, 0, 0, 0, 0, 0, 0]))
        t_last, r_last = layer._last_cmd_t, driver.read_state().robot_time
        samples = []
        # 0.3 s of the robot's clock (a loaded machine ran franka-sim's clock at 0.3x wall
        # time, so a fixed wall-clock window could end before the robot had stopped)
        while not samples or (samples[-1][1] < 0.3 and time.monotonic() - t_last < 5.0):
            st = driver.read_state()
            samples.append((st.t - t_last, st.robot_time - r_last, st.dq_d[0], st.qd[0]))
            time.sleep(0.001)
        t, r, dq_d, dq = (np.array(c) for c in zip(*samples))
        assert np.max(np.abs(dq[t < 0.03])) > 0.25  # it was moving at the last command
        assert r[-1] >= 0.3, f"the robot clock advanced only {r[-1]:.3f} s in 5 s"
        at_rest = (np.abs(dq) < 0.02) & (r > 0)
        assert at_rest.any(), "the arm never came to rest"
        k_cmd = int(np.argmax((np.abs(dq_d) < 1e-3) & (r > 0)))
        k_rest = int(np.argmax(at_rest))
        with capsys.disabled():
            print(
                f"\nvelocity hold {1e3 * driver.velocity_hold_s:.0f} ms on franka-sim: commanded velocity 0 after {1e3 * r[k_cmd]:.0f} ms "
                f"robot clock ({1e3 * t[k_cmd]:.0f} ms wall), |dq| < 0.02 after {1e3 * r[k_rest]:.0f} ms robot clock ({1e3 * t[k_rest]:.0f} ms wall)"
            )
        assert r[k_rest] <= 0.1
        assert np.all(np.abs(dq[r > r[k_rest] + 0.1]) < 0.02)  # and stays at rest
    finally:
        layer.close(close_inner=False)
        driver.stop(wait=True)


@pytest.mark.franka_sim
def test_motion_limit_report(franka_sim, capsys):
    """Runs last: the server's own limit checker over everything the tests
    commanded, the closest the commands came to each limit, and the cycles the client
    missed (franky's control thread has no real-time kernel here)."""
    log_lines = franka_sim["log"].read_text().splitlines()
    lines = [line for line in log_lines if "motion limit violated" in line]
    missed = [line for line in log_lines if HOST_LATE_EVENTS["missed cycle"] in line]
    late = [line for line in log_lines if HOST_LATE_EVENTS["late state"] in line]
    timing, own = host_timing_split(log_lines)
    where = {}  # violation -> the test attempt it came in
    for k, line in enumerate(log_lines):
        if "motion limit violated" in line:
            started = [f"{name} (attempt {n})" for name, n, start in ATTEMPTS if start <= k]
            where[line] = started[-1] if started else "before the tests"
    with capsys.disabled():
        print(f"\nfranka-sim limit checker: {len(lines)} violation(s) logged (strict={STRICT}), {len(timing)} of them within "
              f"{1e3 * LATE_WINDOW_S:.0f} ms after a late cycle; {len(missed)} cycle(s) the client missed, {len(late)} state(s) the server sent late; "
              f"{len(REFLEXES)} reflex(es) cleared between tests; {len(HOST_TIMING)} test(s) run again after such a violation")
        for line in own + timing[:10]:
            print("  ", line.split("motion limit violated: ")[-1], "in", where[line], since_late(line, log_lines) if line in own else "(after a late cycle)")
        for entry in HOST_TIMING:
            print("   run again:", entry)
        for what in HOST_TIMING_SKIPS:
            print("   skipped, every attempt met host-timing violations only:", what)
        for line in closest_approaches(log_lines):
            print("   closest:", line)
    # a reflex is the host's only where every violation is (a reflex with no violation logged,
    # e.g. a collision, or one beside a violation of the commands' own, fails)
    assert not REFLEXES or (timing and not own), REFLEXES
    if STRICT:
        assert not own, [f"{line} in {where[line]}" for line in own]
