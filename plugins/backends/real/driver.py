"""Arm drivers: a small adapter interface and its franky implementation.

:class:`ArmDriver` is everything the real backend needs from a Franka client library.
:class:`FrankyDriver` implements it on `franky <https://github.com/TimSchneider42/franky>`_
(PyPI ``franky-control``, import name ``franky``); a second adapter (e.g. panda-py) only
has to implement the same dozen methods. Nothing here knows about policies, safety or
cameras: :class:`~actionbench.plugins.backends.real.franky_io.FrankyRobotIO` builds the
``RobotIO`` on top, and :class:`~actionbench.plugins.backends.real.safety.SafetyLayer`
sits above that.

Streaming at the policy rate (25 Hz) uses franky's asynchronous motions: every call of
:meth:`ArmDriver.set_joint_position_target` / :meth:`ArmDriver.set_joint_velocity_target`
starts a new motion with ``asynchronous=True``, which preempts the running one, and
franky's Ruckig re-plans a jerk-limited trajectory from the current state within one
1 kHz cycle. Two built-in fallbacks make a dead Python process safe on its own:

* a position target is a ``JointMotion(..., return_when_finished=False)``: the robot
  holds the last target until told otherwise;
* a velocity target is a ``JointVelocityMotion`` held for ``velocity_hold_s`` only
  (default 0.05 s: one 40 ms control period plus 10 ms of slack); after that franky brings the joints to
  rest and the motion ends.

Units: m, rad, s.
"""

from __future__ import annotations

import abc
import contextlib
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np

from actionbench.core.errors import ActionbenchError

log = logging.getLogger(__name__)

__all__ = [
    "ArmDriver",
    "ArmDriverState",
    "CollisionThresholds",
    "DriverError",
    "FrankyDriver",
    "PANDA_Q_MIN",
    "PANDA_Q_MAX",
    "PANDA_QD_MAX",
    "PANDA_QDD_MAX",
    "PANDA_QDDD_MAX",
    "JOINT_DYNAMICS_LIMITS",
    "planner_limits",
]

PANDA_Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PANDA_Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
PANDA_QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
#: Franka's published joint acceleration limits (rad/s^2); franky reports the same.
PANDA_QDD_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
PANDA_QDDD_MAX = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])

#: Joint velocity/acceleration/jerk limits franky's Ruckig plans within, per robot model.
#: franky's defaults are the Panda's (FER); an FR3 (and franka-sim, which serves one) has
#: lower acceleration/jerk limits (10 rad/s^2, 5000 rad/s^3 on every joint), and planning
#: to the Panda's would trip its discontinuity reflexes.
JOINT_DYNAMICS_LIMITS = {
    "panda": {"velocity": PANDA_QD_MAX, "acceleration": PANDA_QDD_MAX, "jerk": PANDA_QDDD_MAX},
    "fr3": {
        "velocity": np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26]),
        "acceleration": np.full(7, 10.0),
        "jerk": np.full(7, 5000.0),
    },
}


def planner_limits(joint_limits: str, margin: float) -> dict[str, np.ndarray]:
    """The velocity/acceleration/jerk limits franky's Ruckig is given, per joint.

    Every streamed target is a new franky motion that replaces the running one, and the
    robot differences the command stream across that switch. The switches add to what
    Ruckig plans (``a``, ``j``: the planner's acceleration and jerk limits; backward
    differences over the 1 ms cycle ``dt``, as the robot takes them; measured on
    franka-sim, docs/real-robot.md):

    * a position target replacing a motion: franky restarts Ruckig from the robot's
      ``dq_d``, a backward difference that lags the motion's velocity by ``a dt / 2``,
      so the commanded acceleration drops by about half in one cycle: a jerk of up to
      ``a / (2 dt) + j / 6`` (5000 rad/s^3 at a = 9, j = 3000: the FR3's limit);
    * the first command of a control loop: franky already sends the first Ruckig step;
      franka-sim (and possibly the robot) takes it as a standstill, so the second step
      reads ``7 j / 6`` (position) or ``3 j / 2`` (velocity interface, where Ruckig's
      acceleration is the joint jerk), and a velocity switch adds ``j dt / 2`` to the
      joint acceleration;
    * a cycle the robot had to extrapolate (a command that came late) leaves the
      reference off the client's plan by about ``j dt^2``, which libfranka's rate limiter
      then corrects against; a small ``j`` keeps that correction inside the limits (on an
      overloaded 2-core machine, ``j`` at 0.45 of the limit tripped a reflex after such a
      cycle in each of three suite runs, at 0.225 in none of three).

    Franka's jerk limits are 500 1/s times its acceleration limits on every joint (Panda
    and FR3), so with ``f_a``, ``f_j`` the fractions of the robot's limits given to the
    planner the four readings above are ``f_a + f_j / 6``, ``7 f_j / 6``, ``3 f_j / 2``
    and ``f_a + f_j / 4`` of the robot's limits. ``f_a = 7 margin / 8`` and
    ``f_j = margin / 4`` keep each at most ``margin`` (0.83, 0.26, 0.34 and 0.84 of the
    limits at the default 0.9); velocities get ``margin`` itself. Ruckig then needs 7 ms
    instead of 2 to reach full acceleration, a small part of a 40 ms control period.
    """
    table = JOINT_DYNAMICS_LIMITS[joint_limits]
    return {
        "velocity": margin * table["velocity"],
        "acceleration": 0.875 * margin * table["acceleration"],
        "jerk": 0.25 * margin * table["jerk"],
    }


#: libfranka's ``kMaxCutoffFrequency``: a low-pass cutoff at or above it switches the
#: command filter off (``ControlLoop::convertMotion`` filters only below it).
LOWPASS_OFF_HZ = 1000.0


class DriverError(ActionbenchError):
    """The robot or its client library reported an error (reflex, network, version)."""


@dataclass(frozen=True)
class CollisionThresholds:
    """Collision/contact thresholds set on the robot (libfranka ``setCollisionBehavior``).

    ``lower_*`` are contact thresholds: above them the robot only *reports* contact
    (``joint_contact``/``cartesian_contact``). ``upper_*`` are collision thresholds: above
    them the robot stops with a reflex (``joint_reflex``/``cartesian_reflex``) and reports
    ``joint_collision``/``cartesian_collision``. Torques in Nm per joint, forces in N/Nm
    for (x, y, z, R, P, Y). The defaults are libfranka's example values for the upper
    thresholds and half of them for contact.
    """

    lower_torque: tuple[float, ...] = (10.0, 10.0, 9.0, 9.0, 8.0, 7.0, 6.0)
    upper_torque: tuple[float, ...] = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)
    lower_force: tuple[float, ...] = (10.0, 10.0, 10.0, 12.5, 12.5, 12.5)
    upper_force: tuple[float, ...] = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)

    def __post_init__(self):
        for name, n in (("lower_torque", 7), ("upper_torque", 7), ("lower_force", 6), ("upper_force", 6)):
            v = getattr(self, name)
            if len(v) != n or not all(np.isfinite(v)) or min(v) <= 0:
                raise ValueError(f"CollisionThresholds.{name} must be {n} positive numbers, got {v}")
        if any(lo > hi for lo, hi in zip(self.lower_torque, self.upper_torque)) or any(
            lo > hi for lo, hi in zip(self.lower_force, self.upper_force)
        ):
            raise ValueError("CollisionThresholds: every lower threshold must be <= its upper one")


@dataclass
class ArmDriverState:
    """One reading of the arm and gripper.

    q, qd: (7,) measured joint positions/velocities. q_d, dq_d: (7,) the last commanded
    joint position/velocity the robot echoes back (what the motion generator asked for).
    ee_pose: (4, 4) ``O_T_EE`` (base to end effector, as configured in Desk; the Franka
    Hand's TCP on a robot with a hand). finger_width: distance between the fingers [m];
    grasped: the gripper holds an object. t: host monotonic time of the reading [s];
    robot_time: the robot's own clock [s]. collided: a collision threshold was exceeded
    (``joint_collision``/``cartesian_collision``); contact: a contact threshold was.
    in_control: a motion is running. error: text of the robot's current errors, or None.
    """

    q: np.ndarray
    qd: np.ndarray
    q_d: np.ndarray
    dq_d: np.ndarray
    ee_pose: np.ndarray
    finger_width: float
    grasped: bool
    t: float
    robot_time: float
    collided: bool = False
    contact: bool = False
    in_control: bool = False
    error: str | None = None
    extra: dict = field(default_factory=dict)


class ArmDriver(abc.ABC):
    """What the real backend needs from a Franka client library.

    Motion targets are non-blocking and each one replaces the previous one. Everything
    else may block. Implementations raise :class:`DriverError` for robot-side errors.
    """

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the connection to the arm (and gripper)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop any motion and release the connection."""

    @abc.abstractmethod
    def read_state(self) -> ArmDriverState: ...

    @abc.abstractmethod
    def set_joint_position_target(self, q: np.ndarray) -> None:
        """Joint position (impedance) target (7,) [rad]; returns at once."""

    @abc.abstractmethod
    def set_joint_velocity_target(self, qd: np.ndarray) -> None:
        """Joint velocity target (7,) [rad/s], held for a short time only; returns at once."""

    @abc.abstractmethod
    def move_to_joints(self, q: np.ndarray, speed_factor: float = 0.1, min_duration_s: float | None = None) -> None:
        """Blocking point-to-point joint move at ``speed_factor`` of the robot's limits,
        taking at least ``min_duration_s``."""

    @abc.abstractmethod
    def stop(self, wait: bool = False) -> None:
        """Decelerate to rest within the robot's limits; with ``wait`` block until at rest."""

    @abc.abstractmethod
    def gripper_move(self, width: float, speed: float = 0.1) -> bool: ...

    @abc.abstractmethod
    def gripper_grasp(
        self, width: float = 0.0, speed: float = 0.1, force: float = 4.0, epsilon_inner: float = 0.005, epsilon_outer: float = 0.1
    ) -> bool:
        """Close until the fingers stall; True if the stall width is within the epsilons."""

    @abc.abstractmethod
    def gripper_open(self, speed: float = 0.1) -> bool: ...

    @abc.abstractmethod
    def set_collision_thresholds(self, thresholds: CollisionThresholds) -> None:
        """Set contact/collision thresholds (only while no motion runs)."""

    @abc.abstractmethod
    def recover(self) -> bool:
        """Clear reflexes/errors (automatic error recovery). True on success."""

    @abc.abstractmethod
    def set_impedance(self, k: Sequence[float], d: Sequence[float] | None = None) -> None:
        """Joint stiffness ``k`` [Nm/rad] (and damping ``d`` [Nms/rad] where supported)."""

    def set_speed_factor(self, factor: float) -> None:
        """Scale the robot's velocity/acceleration/jerk limits (reduced-speed mode)."""
        raise NotImplementedError

    def describe(self) -> dict:
        """Library/robot facts for the run manifest."""
        return {}


def _franky():
    try:
        import franky
    except ImportError as exc:  # pragma: no cover - exercised where franky is missing
        raise DriverError(
            "the real backend needs franky: pip install 'actionbench[real]' (franky-control); "
            "for a Panda (FER) pick the wheel matching its robot server version, see docs/real-robot.md"
        ) from exc
    return franky


def _thread_scheduling() -> tuple[int, int] | None:
    """(policy, priority) of the calling thread, or None where the OS has no such call."""
    try:
        return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    except (AttributeError, OSError):
        return None


def _set_thread_scheduling(sched: tuple[int, int]) -> None:
    os.sched_setscheduler(0, sched[0], os.sched_param(sched[1]))


def _errors_text(errors) -> str | None:
    """The names of the set flags of a franky ``Errors`` object, or None if none are set."""
    if errors is None:
        return None
    if isinstance(errors, bool):
        return "error" if errors else None
    names = [n for n in dir(errors) if not n.startswith("_") and isinstance(getattr(errors, n, None), bool) and getattr(errors, n)]
    return ", ".join(names) if names else None


class FrankyDriver(ArmDriver):
    """:class:`ArmDriver` on franky.

    Args:
      host: FCI address of the robot (``127.0.0.1`` for franka-sim).
      relative_dynamics_factor: global fraction (0, 1] of the robot's velocity,
        acceleration and jerk limits franky plans within (reduced-speed mode: e.g. 0.25).
      position_mode: ``"trajectory"`` (default): a position target is a franky
        ``JointMotion`` run by the robot's internal joint impedance controller, with a
        Ruckig trajectory to the target; ``"impedance"``: franky's client-side
        ``JointImpedanceTrackingMotion`` (torque control) tracks the target with the
        stiffness/damping of :meth:`set_impedance` (the gains of reference facts 9.7 can
        be reproduced this way).
      velocity_hold_s: how long one velocity target is held if no new one arrives.
      realtime: require a PREEMPT_RT kernel (``RealtimeConfig.Enforce``); off for
        franka-sim and desktops, on for the robot PC.
      joint_limits: ``"panda"`` or ``"fr3"``: the robot's limit table
        (:data:`JOINT_DYNAMICS_LIMITS`); franky plans within :func:`planner_limits` of it.
      dynamics_margin: fraction (0, 1] of the robot's limits that the commanded stream may
        reach, motion switches included (:func:`planner_limits`), so a command never sits
        on the robot's reflex thresholds.
      limit_rate: libfranka's rate limiter on every streamed command (libfranka's own
        default, off in franky): it clamps the commanded derivatives to the robot's
        limits before they reach the robot.
      lowpass_cutoff_hz: libfranka's first-order low-pass filter on the commanded signal
        (franky's and libfranka's default is 100 Hz); 1000 (libfranka's
        ``kMaxCutoffFrequency``, the default here) switches it off. Why off: franky's
        Ruckig output is already jerk-limited, and the filter makes the command the robot
        receives lag it (velocity by about ``a * 1.6 ms`` at 100 Hz). Each streamed target
        is a new franky motion, whose Ruckig restarts from franky's own last (unfiltered)
        position but the robot's (filtered) velocity and acceleration; the filter turns
        that mismatch into a one-cycle acceleration step of about ``0.6 * a`` [rad/s^2]
        per ms, a jerk of ~5500 rad/s^3 at a = 9 rad/s^2, above the FR3's 5000 however
        far inside its limits Ruckig plans (measured on franka-sim, docs/real-robot.md).
      with_gripper: connect to the Franka Hand (port 1338).
      gripper_poll_s: the gripper's state is read by a background thread (one libfranka
        read blocks ~16 ms for the next state datagram), so :meth:`read_state` never waits
        on it; 0 disables the thread and reads it synchronously.
    """

    def __init__(
        self,
        host: str,
        relative_dynamics_factor: float = 1.0,
        position_mode: Literal["trajectory", "impedance"] = "trajectory",
        velocity_hold_s: float = 0.05,
        realtime: bool = False,
        with_gripper: bool = True,
        gripper_poll_s: float = 0.02,
        joint_limits: Literal["panda", "fr3"] = "panda",
        dynamics_margin: float = 0.9,
        limit_rate: bool = True,
        lowpass_cutoff_hz: float = LOWPASS_OFF_HZ,
    ):
        if not 0.0 < relative_dynamics_factor <= 1.0:
            raise ValueError(f"relative_dynamics_factor must be in (0, 1], got {relative_dynamics_factor}")
        if position_mode not in ("trajectory", "impedance"):
            raise ValueError(f"position_mode must be 'trajectory' or 'impedance', got {position_mode!r}")
        if velocity_hold_s <= 0:
            raise ValueError("velocity_hold_s must be positive")
        if joint_limits not in JOINT_DYNAMICS_LIMITS:
            raise ValueError(f"joint_limits must be one of {sorted(JOINT_DYNAMICS_LIMITS)}, got {joint_limits!r}")
        if not 0.0 < dynamics_margin <= 1.0:
            raise ValueError(f"dynamics_margin must be in (0, 1], got {dynamics_margin}")
        if not 0.0 < lowpass_cutoff_hz <= LOWPASS_OFF_HZ:
            raise ValueError(f"lowpass_cutoff_hz must be in (0, {LOWPASS_OFF_HZ:g}], got {lowpass_cutoff_hz}")
        self.host = host
        self.joint_limits = joint_limits
        self.dynamics_margin = float(dynamics_margin)
        self.limit_rate = bool(limit_rate)
        self.lowpass_cutoff_hz = float(lowpass_cutoff_hz)
        self.relative_dynamics_factor = float(relative_dynamics_factor)
        self.position_mode = position_mode
        self.velocity_hold_s = float(velocity_hold_s)
        self.realtime = realtime
        self.with_gripper = with_gripper
        self.gripper_poll_s = gripper_poll_s
        self.robot = None
        self.gripper = None
        self._fr = None
        self._k: np.ndarray | None = None
        self._d: np.ndarray | None = None
        self._tracker_motion = None  # the running JointImpedanceTrackingMotion
        self._gripper_cache = (0.0, False, -1.0)  # width, grasped, monotonic time
        self._gripper_lock = threading.Lock()
        self._gripper_stop = threading.Event()
        self._gripper_thread: threading.Thread | None = None
        self._control_sched: tuple[int, int] | None = None  # what libfranka gave its thread

    # ------------------------------------------------------------------ connection

    def connect(self) -> None:
        fr = self._fr = _franky()
        rt = fr.RealtimeConfig.Enforce if self.realtime else fr.RealtimeConfig.Ignore
        before = _thread_scheduling()
        try:
            self.robot = fr.Robot(self.host, realtime_config=rt)
        except fr.IncompatibleVersionException as exc:
            raise DriverError(
                f"franky/libfranka does not speak this robot's protocol ({exc}). Install the "
                "franky-control wheel built for the robot's server version (docs/real-robot.md)."
            ) from exc
        except Exception as exc:
            raise DriverError(f"cannot connect to the robot at {self.host}: {exc}") from exc
        finally:
            self._confine_realtime_priority(before)
        self.robot.relative_dynamics_factor = self.relative_dynamics_factor
        planned = planner_limits(self.joint_limits, self.dynamics_margin)
        for name, limit in (("velocity", self.robot.joint_velocity_limit), ("acceleration", self.robot.joint_acceleration_limit), ("jerk", self.robot.joint_jerk_limit)):
            limit.set(np.minimum(planned[name], np.asarray(limit.max, dtype=float).reshape(7)))
        if self.with_gripper:
            try:
                self.gripper = fr.Gripper(self.host)
            except Exception as exc:
                raise DriverError(f"cannot connect to the gripper at {self.host}: {exc}") from exc
            self._read_gripper_now()
            if self.gripper_poll_s > 0:
                self._gripper_stop.clear()
                self._gripper_thread = threading.Thread(target=self._poll_gripper, name="franky-gripper-state", daemon=True)
                self._gripper_thread.start()
        log.info("connected to Franka at %s (franky %s)", self.host, self.describe().get("franky_version"))

    def _confine_realtime_priority(self, before: tuple[int, int] | None) -> None:
        """Keep libfranka's real-time priority for franky's control thread only.

        libfranka (0.21.2) sets the thread that constructs the robot to the highest
        ``SCHED_FIFO`` priority wherever it may (as root, or with ``rtprio`` rights), even
        with ``RealtimeConfig.Ignore``, and every thread started from it later inherits
        that: the policy loop, its inference threads, the gripper poller, the safety
        watchdog. At one priority under FIFO none of them yields to franky's 1 kHz control
        thread, and on franka-sim they starve the server. So the calling thread goes back
        to its own scheduling here, and :meth:`_control_priority` lends it libfranka's
        only while franky starts its control thread (which inherits it).
        """
        after = _thread_scheduling()
        if before is None or after is None or after == before:
            return
        self._control_sched = after
        _set_thread_scheduling(before)
        log.info("libfranka raised the calling thread to scheduling %s; kept for franky's control thread only", after)

    @contextlib.contextmanager
    def _control_priority(self):
        """Around a ``robot.move`` that may start franky's control thread: the caller runs at
        libfranka's priority meanwhile, so the new thread inherits it."""
        own = _thread_scheduling() if self._control_sched is not None else None
        if own is None or own == self._control_sched:
            yield
            return
        try:
            _set_thread_scheduling(self._control_sched)
        except OSError as exc:  # e.g. the rights were dropped since connect()
            log.warning("cannot lend the control thread libfranka's priority (%s)", exc)
            yield
            return
        try:
            yield
        finally:
            _set_thread_scheduling(own)

    def close(self) -> None:
        self._gripper_stop.set()
        if self._gripper_thread is not None:
            self._gripper_thread.join(timeout=1.0)
            self._gripper_thread = None
        if self.robot is not None:
            try:
                self.stop(wait=True)
            except Exception as exc:  # closing must not raise over the original error
                log.warning("stop on close failed: %s", exc)
        self.robot = None
        self.gripper = None

    def describe(self) -> dict:
        out = {
            "driver": "franky",
            "host": self.host,
            "position_mode": self.position_mode,
            "joint_limits": self.joint_limits,
            "dynamics_margin": self.dynamics_margin,
            "limit_rate": self.limit_rate,
            "lowpass_cutoff_hz": self.lowpass_cutoff_hz,
        }
        try:
            from importlib.metadata import version

            out["franky_version"] = version("franky-control")
        except Exception:
            pass
        if self.gripper is not None:
            try:
                out["gripper_server_version"] = int(self.gripper.server_version)
            except Exception:
                pass
        return out

    def _require(self):
        if self.robot is None:
            raise DriverError("FrankyDriver is not connected (call connect())")
        return self.robot

    # ------------------------------------------------------------------ state

    def _read_gripper_now(self) -> None:
        st = self.gripper.state
        with self._gripper_lock:
            self._gripper_cache = (float(st.width), bool(st.is_grasped), time.monotonic())

    def _poll_gripper(self) -> None:
        while not self._gripper_stop.is_set():
            try:
                self._read_gripper_now()
            except Exception as exc:
                log.debug("gripper state read failed: %s", exc)
            self._gripper_stop.wait(self.gripper_poll_s)

    def read_state(self) -> ArmDriverState:
        robot = self._require()
        t = time.monotonic()
        s = robot.state
        if self.gripper is not None and self._gripper_thread is None:
            self._read_gripper_now()
        with self._gripper_lock:
            width, grasped, t_grip = self._gripper_cache
        errors = _errors_text(s.current_errors)
        return ArmDriverState(
            q=np.array(s.q, dtype=float).reshape(7),
            qd=np.array(s.dq, dtype=float).reshape(7),
            q_d=np.array(s.q_d, dtype=float).reshape(7),
            dq_d=np.array(s.dq_d, dtype=float).reshape(7),
            ee_pose=np.array(s.O_T_EE.matrix, dtype=float).reshape(4, 4),
            finger_width=width,
            grasped=grasped,
            t=t,
            robot_time=s.time.to_sec(),
            collided=bool(np.any(np.asarray(s.joint_collision)) or np.any(np.asarray(s.cartesian_collision))),
            contact=bool(np.any(np.asarray(s.joint_contact)) or np.any(np.asarray(s.cartesian_contact))),
            in_control=bool(robot.is_in_control),
            error=errors,
            extra={"gripper_state_age_s": (t - t_grip) if t_grip >= 0 else None, "robot_mode": str(s.robot_mode)},
        )

    # ------------------------------------------------------------------ motion

    def _move_async(self, motion, signal_type) -> None:
        robot = self._require()
        if robot.is_in_control and robot.current_control_signal_type != signal_type:
            # franky cannot switch a running motion between control signal types.
            self.stop(wait=True)
        # The filter and limiter settings belong to libfranka's control loop, which the
        # motion that starts it opens; a motion that replaces a running one keeps them.
        try:
            with self._control_priority():
                robot.move(motion, asynchronous=True, limit_rate=self.limit_rate, cutoff_frequency=self.lowpass_cutoff_hz)
        except self._fr.ControlException as exc:
            if "preempted" in str(exc).lower():
                # The previous motion ended by our own stop(); franky reports it once.
                with self._control_priority():
                    robot.move(motion, asynchronous=True, limit_rate=self.limit_rate, cutoff_frequency=self.lowpass_cutoff_hz)
                return
            raise DriverError(f"robot rejected the motion: {exc}") from exc
        except self._fr.Exception as exc:
            raise DriverError(f"robot error: {exc}") from exc

    def set_joint_position_target(self, q: np.ndarray) -> None:
        fr = self._fr
        q = np.asarray(q, dtype=float).reshape(7)
        if self.position_mode == "impedance":
            self._impedance_target(q)
            return
        self._move_async(fr.JointMotion(q, return_when_finished=False), fr.ControlSignalType.JointPositions)

    def _impedance_target(self, q: np.ndarray) -> None:
        fr = self._fr
        robot = self._require()
        if self._tracker_motion is None or not robot.is_in_control:
            kwargs = {}
            if self._k is not None:
                kwargs["stiffness"] = self._k
            if self._d is not None:
                kwargs["damping"] = self._d
            motion = fr.JointImpedanceTrackingMotion(**kwargs)
            motion.set_reference(fr.JointReference(q=q))
            self._move_async(motion, fr.ControlSignalType.Torques)
            self._tracker_motion = motion
        else:
            self._tracker_motion.set_reference(fr.JointReference(q=q))

    def set_joint_velocity_target(self, qd: np.ndarray) -> None:
        fr = self._fr
        qd = np.asarray(qd, dtype=float).reshape(7)
        hold = fr.Duration(max(1, int(round(self.velocity_hold_s * 1000))))
        self._move_async(fr.JointVelocityMotion(qd, duration=hold), fr.ControlSignalType.JointVelocities)

    def move_to_joints(self, q: np.ndarray, speed_factor: float = 0.1, min_duration_s: float | None = None) -> None:
        fr = self._fr
        robot = self._require()
        q = np.asarray(q, dtype=float).reshape(7)
        self.stop(wait=True)
        factor = float(speed_factor)
        if min_duration_s:
            # Slow the move down so it takes about min_duration_s. (franky 2.0.0's
            # JointWaypoint(minimum_time=...) fails with Ruckig error -111 on about one
            # homing move in five against franka-sim, so the duration is set through the
            # dynamics factor instead: a trapezoid's mean speed is about 2/3 of its peak.)
            vmax = self.dynamics_margin * JOINT_DYNAMICS_LIMITS[self.joint_limits]["velocity"]
            dist = np.abs(q - np.asarray(robot.current_joint_positions, dtype=float).reshape(7))
            needed = float(np.max(1.5 * dist / vmax)) / float(min_duration_s)
            factor = min(factor, max(0.02, needed))
        motion = fr.JointMotion(q, relative_dynamics_factor=factor)
        try:
            with self._control_priority():
                robot.move(motion, limit_rate=self.limit_rate, cutoff_frequency=self.lowpass_cutoff_hz)
        except fr.ControlException as exc:
            if "preempted" in str(exc).lower():
                raise DriverError("move_to_joints was stopped before reaching its target") from exc
            raise DriverError(f"move_to_joints failed: {exc}") from exc
        except fr.Exception as exc:
            raise DriverError(f"move_to_joints failed: {exc}") from exc

    def stop(self, wait: bool = False) -> None:
        fr = self._fr
        robot = self._require()
        self._tracker_motion = None
        if not robot.is_in_control:
            self._drain()
            return
        kind = robot.current_control_signal_type
        stop_motion = {fr.ControlSignalType.JointVelocities: fr.JointVelocityStopMotion, fr.ControlSignalType.JointPositions: fr.JointStopMotion}.get(kind)
        try:
            if stop_motion is not None:
                with self._control_priority():
                    robot.move(stop_motion(), asynchronous=True, limit_rate=self.limit_rate, cutoff_frequency=self.lowpass_cutoff_hz)
            else:  # torque (impedance mode) or unknown: preempt; the robot holds position
                robot.stop()
        except fr.Exception as exc:
            log.warning("stop motion failed (%s); preempting", exc)
            robot.stop()
        if wait:
            self._drain(timeout=2.0)

    def _drain(self, timeout: float = 0.0) -> None:
        """Join a finished/stopping motion and swallow the 'preempted' report of our own stop."""
        robot = self.robot
        try:
            robot.join_motion(timeout)
        except self._fr.ControlException as exc:
            if "preempted" not in str(exc).lower():
                raise DriverError(f"robot error: {exc}") from exc
        except self._fr.Exception as exc:
            raise DriverError(f"robot error: {exc}") from exc

    # ------------------------------------------------------------------ gripper

    def _gripper_errors(self):
        # franky's GripperException does not derive from franky.Exception.
        return (self._fr.Exception, self._fr.GripperException)

    def _gripper(self):
        if self.gripper is None:
            raise DriverError("no gripper connected (with_gripper=False)")
        return self.gripper

    def gripper_move(self, width: float, speed: float = 0.1) -> bool:
        try:
            return bool(self._gripper().move(float(width), float(speed)))
        except self._gripper_errors() as exc:
            raise DriverError(f"gripper move failed: {exc}") from exc

    def gripper_grasp(self, width=0.0, speed=0.1, force=4.0, epsilon_inner=0.005, epsilon_outer=0.1) -> bool:
        try:
            ok = bool(self._gripper().grasp(float(width), float(speed), float(force), float(epsilon_inner), float(epsilon_outer)))
        except self._gripper_errors() as exc:
            raise DriverError(f"gripper grasp failed: {exc}") from exc
        self._read_gripper_now()
        return ok

    def gripper_open(self, speed: float = 0.1) -> bool:
        try:
            ok = bool(self._gripper().open(float(speed)))
        except self._gripper_errors() as exc:
            raise DriverError(f"gripper open failed: {exc}") from exc
        self._read_gripper_now()
        return ok

    # ------------------------------------------------------------------ settings

    def set_collision_thresholds(self, thresholds: CollisionThresholds) -> None:
        robot = self._require()
        try:
            robot.set_collision_behavior(
                list(thresholds.lower_torque), list(thresholds.upper_torque), list(thresholds.lower_force), list(thresholds.upper_force)
            )
        except self._fr.Exception as exc:
            raise DriverError(f"set_collision_behavior failed: {exc}") from exc

    def recover(self) -> bool:
        robot = self._require()
        self._tracker_motion = None
        try:
            return bool(robot.recover_from_errors())
        except self._fr.Exception as exc:
            raise DriverError(f"automatic error recovery failed: {exc}") from exc

    def set_impedance(self, k, d=None) -> None:
        k = np.asarray(k, dtype=float).reshape(7)
        self._k = k
        self._d = None if d is None else np.asarray(d, dtype=float).reshape(7)
        if self.position_mode == "trajectory":
            # libfranka's internal joint impedance controller takes stiffness only; its
            # damping is derived by the controller itself.
            if d is not None:
                log.warning("position_mode='trajectory': the robot's internal controller takes no damping; d ignored")
            try:
                self._require().set_joint_impedance(list(k))
            except self._fr.Exception as exc:
                raise DriverError(f"set_joint_impedance failed: {exc}") from exc

    def set_speed_factor(self, factor: float) -> None:
        if not 0.0 < factor <= 1.0:
            raise ValueError(f"speed factor must be in (0, 1], got {factor}")
        self.relative_dynamics_factor = float(factor)
        if self.robot is not None:
            self.robot.relative_dynamics_factor = float(factor)
