"""The safety layer between every policy command and the robot.

:class:`SafetyLayer` is a :class:`~actionbench.plugins.backends.robot_io.RobotIO` that
wraps any other ``RobotIO`` (the franky robot, the twin, a fake) and is on by default in
the real backend. Every command passes through, in this order:

Joint position target ``q*`` (measured state ``q``, period ``dt``):

1. non-finite entries -> the measured value (hold that joint);
2. joint limits: ``q*`` clipped into ``[q_min + margin, q_max - margin]``;
3. velocity cap: ``|q* - q| <= qd_max * speed_factor * dt`` per joint;
4. workspace: the tool centre point along the segment ``q -> q*`` (forward kinematics at
   ``workspace_samples`` points) must stay inside the box; otherwise the step is
   shortened to the last point inside (or, if the arm is already outside, to the point
   that is least outside, so it can only come back).

Joint velocity target ``v*``:

1. non-finite entries -> 0;
2. velocity cap: ``|v*| <= qd_max * speed_factor``;
3. acceleration cap: ``|v* - v_prev| <= qdd_max * speed_factor * dt`` (``v_prev``: the
   last velocity command, or the measured velocity after any other command);
4. joint limits: each joint's speed towards a limit is bounded so that, after
   ``lookahead_s`` at that speed and a stop at ``qdd_max``, it ends inside the margin
   (``v <= a (sqrt(L^2 + 2 d / a) - L)``, ``d`` the distance to the margin);
5. workspace: the TCP at ``q + v* * lookahead_s`` must be inside the box; otherwise
   ``v*`` is scaled down.

Steps 4-5 are hard limits: they may brake harder than the acceleration cap of step 3.
``lookahead_s`` defaults to the watchdog timeout, the longest time one velocity command
can act (franky holds a velocity target for ``velocity_hold_s``, 0.05 s by default, then
stops on its own; the watchdog is the bound if that hold is raised).

The stale-command defence has two lines. On the robot: a velocity target is a franky
motion with a duration, which the robot's 1 kHz loop ends on its own, without a message
from the host (at rest <= 100 ms after the last command on franka-sim; a position target
is simply reached and held). On the host: a watchdog thread (no new arm command within
``watchdog_timeout_s`` -> ``stop()``, logged as an intervention) catches a stalled policy
loop in every mode, impedance tracking included; its stop is a motion switch, which
franky performs within 45-320 ms on a loaded non-real-time machine. Besides the filters:
an abort key (a ``threading.Event`` or callable the
operator loop sets; the arm is stopped at once from the watchdog thread and the next call
raises :class:`OperatorAbort`), dry-run mode (everything runs and is checked and logged,
nothing is sent to the wrapped robot: camera and policy run with the arm still),
reduced-speed mode (``speed_factor`` < 1 scales the caps here and the robot's own
dynamics limits via ``set_speed_factor``), collision/force thresholds set on the robot at
start, and error recovery refused while an episode runs.

Every intervention is logged (``logging``) and kept as an :class:`Intervention` record in
:attr:`SafetyLayer.interventions` for the episode writer (:meth:`pop_interventions`).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from actionbench.core.errors import ActionbenchError

from ..robot_io import Measurement, RobotIO
from .driver import PANDA_Q_MAX, PANDA_Q_MIN, PANDA_QD_MAX, PANDA_QDD_MAX, CollisionThresholds

log = logging.getLogger(__name__)

__all__ = ["Intervention", "OperatorAbort", "SafetyError", "SafetyLayer", "SafetyParams"]


class SafetyError(ActionbenchError):
    """A command or request the safety layer refuses outright."""


class OperatorAbort(SafetyError):
    """The operator pressed the abort key; the arm has been stopped."""


class SafetyParams(BaseModel):
    """Limits and switches of the safety layer (all on by default)."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)

    q_min: tuple[float, ...] = Field(tuple(PANDA_Q_MIN), description="Lower joint limits [rad] (Franka Panda).")
    q_max: tuple[float, ...] = Field(tuple(PANDA_Q_MAX), description="Upper joint limits [rad] (Franka Panda).")
    joint_margin: float = Field(0.05, ge=0.0, le=0.5, description="Distance [rad] kept from every joint limit.")
    qd_max: tuple[float, ...] = Field(tuple(PANDA_QD_MAX), description="Joint velocity caps [rad/s] at speed_factor 1.")
    qdd_max: tuple[float, ...] = Field(
        tuple(PANDA_QDD_MAX), description="Joint acceleration caps [rad/s^2] at speed_factor 1 (change of velocity target per cycle)."
    )
    speed_factor: float = Field(
        1.0, gt=0.0, le=1.0, description="Reduced-speed mode: fraction of the velocity/acceleration caps and of the robot's dynamics limits."
    )
    workspace_min: tuple[float, float, float] = Field(
        (0.25, -0.37, 0.005), description="Lower corner [m] of the box the tool centre point must stay in (robot base frame)."
    )
    workspace_max: tuple[float, float, float] = Field((0.82, 0.37, 0.55), description="Upper corner [m] of the workspace box.")
    workspace_samples: int = Field(8, ge=1, le=64, description="Points checked along each commanded joint-space step.")
    watchdog_timeout_s: float = Field(0.1, gt=0.0, description="No new arm command within this time -> stop.")
    watchdog_period_s: float = Field(0.005, gt=0.0, description="How often the watchdog thread checks.")
    lookahead_s: float | None = Field(
        None, description="Horizon [s] a velocity command is assumed to act for (joint and workspace checks); None = watchdog_timeout_s."
    )
    dry_run: bool = Field(False, description="Run and check everything but send nothing to the robot.")
    collision: CollisionThresholds = Field(default_factory=CollisionThresholds, description="Contact/collision thresholds set on the robot at start.")

    @model_validator(mode="after")
    def _check(self):
        for name in ("q_min", "q_max", "qd_max", "qdd_max"):
            v = getattr(self, name)
            if len(v) != 7 or not all(np.isfinite(v)):
                raise ValueError(f"{name} must have 7 finite entries")
        lo = np.asarray(self.q_min) + self.joint_margin
        hi = np.asarray(self.q_max) - self.joint_margin
        if np.any(lo >= hi):
            raise ValueError("joint_margin leaves no room between q_min and q_max")
        if min(self.qd_max) <= 0 or min(self.qdd_max) <= 0:
            raise ValueError("qd_max and qdd_max must be positive")
        if any(a >= b for a, b in zip(self.workspace_min, self.workspace_max)):
            raise ValueError("workspace_min must be below workspace_max on every axis")
        if self.lookahead_s is not None and self.lookahead_s <= 0:
            raise ValueError("lookahead_s must be positive")
        return self


@dataclass
class Intervention:
    """One thing the safety layer changed or did.

    time: monotonic time [s]; kind: ``joint_limit``, ``velocity_cap``,
    ``acceleration_cap``, ``workspace``, ``non_finite``, ``watchdog``, ``abort``,
    ``collision``, ``recover_refused``, ``dry_run``, ``setup``; reason: human-readable;
    before/after: the command before and after (lists), or None.
    """

    time: float
    kind: str
    reason: str
    before: list | None = None
    after: list | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _lst(x) -> list | None:
    return None if x is None else np.asarray(x, dtype=float).round(6).tolist()


class SafetyLayer(RobotIO):
    """Checks and limits every command to ``inner``; see the module docstring.

    Args:
      inner: the robot to protect.
      params: limits and switches.
      fk: ``q (..., 7) -> (pos (..., 3), rot)`` of the tool centre point; default
        ``actionbench.tasks.panda.kinematics.forward_kinematics`` (imported lazily).
      abort: a ``threading.Event`` or a zero-argument callable that returns True once the
        operator wants to abort.
      clock: the monotonic clock (injectable for tests).
      start: set thresholds/speed on the robot and start the watchdog now.
      dry_run, speed_factor, watchdog_s: shortcuts that override those fields of
        ``params`` (``watchdog_s`` is ``watchdog_timeout_s``).
    """

    def __init__(
        self,
        inner: RobotIO,
        params: SafetyParams | None = None,
        *,
        fk: Callable | None = None,
        abort: threading.Event | Callable[[], bool] | None = None,
        clock: Callable[[], float] = time.monotonic,
        start: bool = True,
        dry_run: bool | None = None,
        speed_factor: float | None = None,
        watchdog_s: float | None = None,
    ):
        params = params or SafetyParams()
        overrides = {k: v for k, v in (("dry_run", dry_run), ("speed_factor", speed_factor), ("watchdog_timeout_s", watchdog_s)) if v is not None}
        if overrides:
            params = SafetyParams(**{**params.model_dump(), **overrides})
        self.inner = inner
        self.params = params
        self.ctrl_dt = float(getattr(inner, "ctrl_dt", RobotIO.ctrl_dt))
        self._fk = fk
        if abort is None:
            self._abort_fn: Callable[[], bool] = lambda: False
        elif isinstance(abort, threading.Event):
            self._abort_fn = abort.is_set
        elif callable(abort):
            self._abort_fn = abort
        else:
            raise TypeError("abort must be a threading.Event or a callable")
        self._clock = clock
        self.dry_run = params.dry_run
        self.lo = np.asarray(params.q_min) + params.joint_margin
        self.hi = np.asarray(params.q_max) - params.joint_margin
        self.box_lo = np.asarray(params.workspace_min, dtype=float)
        self.box_hi = np.asarray(params.workspace_max, dtype=float)
        self.lookahead = params.lookahead_s if params.lookahead_s is not None else params.watchdog_timeout_s
        self._set_speed(params.speed_factor)

        self.interventions: list[Intervention] = []
        self.dry_run_log: deque = deque(maxlen=100_000)  # (time, what, value) not sent in dry-run
        # (last command, stop issued, stop returned): issuing is the watchdog's own timing;
        # the return adds however long the driver's stop call blocked
        self.watchdog_stops: list[tuple[float, float, float]] = []
        self._iv_lock = threading.Lock()
        self._cmd_lock = threading.RLock()  # serialises arm commands and the watchdog's stop
        self._last: Measurement | None = None
        self._last_cmd_t: float | None = None
        self._last_cmd_kind: str | None = None
        self._last_vel_cmd = np.zeros(7)
        self._armed = False
        self._aborted = False
        self._abort_reason = ""
        self._in_episode = False
        self._closed = False
        self._wd_stop = threading.Event()
        self._wd_thread: threading.Thread | None = None
        self._started = False
        if start:
            self.start()

    # ------------------------------------------------------------------ setup

    def _set_speed(self, factor: float) -> None:
        self.speed_factor = float(factor)
        self.vcap = np.asarray(self.params.qd_max) * self.speed_factor
        self.acap = np.asarray(self.params.qdd_max) * self.speed_factor

    def start(self) -> None:
        """Set collision thresholds and speed on the robot; start the watchdog thread."""
        if self._started:
            return
        self._started = True
        p = self.params
        if self.dry_run:
            self._record("dry_run", "dry-run mode: commands are checked and logged, nothing is sent to the robot")
        setter = getattr(self.inner, "set_collision_thresholds", None)
        if setter is None:
            self._record("setup", f"{type(self.inner).__name__} has no set_collision_thresholds; robot-side thresholds not set", level=logging.WARNING)
        elif self.dry_run:
            self.dry_run_log.append((self._clock(), "set_collision_thresholds", p.collision))
        else:
            setter(p.collision)
            log.info("collision thresholds set: %s", p.collision)
        self.set_speed_factor(p.speed_factor)
        self._wd_stop.clear()
        self._wd_thread = threading.Thread(target=self._watchdog, name="safety-watchdog", daemon=True)
        self._wd_thread.start()

    def set_speed_factor(self, factor: float) -> None:
        """Reduced-speed mode: scale the caps here and the robot's dynamics limits."""
        if not 0.0 < factor <= 1.0:
            raise ValueError(f"speed factor must be in (0, 1], got {factor}")
        self._set_speed(factor)
        setter = getattr(self.inner, "set_speed_factor", None)
        if setter is not None and not self.dry_run:
            try:
                setter(factor)
            except NotImplementedError:
                pass

    def _forward_kinematics(self, q: np.ndarray) -> np.ndarray:
        if self._fk is None:
            from actionbench.tasks.panda.kinematics import forward_kinematics

            self._fk = forward_kinematics
        pos, _ = self._fk(q)
        return np.asarray(pos, dtype=float)

    # ------------------------------------------------------------------ records

    def _record(self, kind: str, reason: str, before=None, after=None, level: int = logging.INFO) -> None:
        iv = Intervention(self._clock(), kind, reason, _lst(before), _lst(after))
        with self._iv_lock:
            self.interventions.append(iv)
        log.log(level, "safety %s: %s", kind, reason)

    def pop_interventions(self) -> list[Intervention]:
        """Return and clear the interventions recorded so far (e.g. at an episode's end)."""
        with self._iv_lock:
            out, self.interventions = self.interventions, []
        return out

    # ------------------------------------------------------------------ abort

    def abort(self, reason: str = "abort requested") -> None:
        """Stop the arm now; every later command raises until :meth:`reset_abort`.

        Safe to call from any thread. The stop is sent at once, without waiting for a
        command in progress (a blocking homing move is preempted by it), and once more
        after any in-flight command has been sent.
        """
        if self._aborted:
            return
        self._aborted = True
        self._abort_reason = reason
        self._armed = False
        self._record("abort", reason, level=logging.WARNING)
        try:
            self._inner_stop()
        finally:
            if self._cmd_lock.acquire(timeout=1.0):
                try:
                    self._last_vel_cmd = np.zeros(7)
                    self._inner_stop()
                finally:
                    self._cmd_lock.release()

    def _check_abort(self) -> None:
        if not self._aborted and self._abort_fn():
            self.abort("operator abort key")
        if self._aborted:
            raise OperatorAbort(f"aborted: {self._abort_reason}")

    def reset_abort(self) -> None:
        """Allow commands again after an abort (the operator has made the scene safe)."""
        with self._cmd_lock:
            self._aborted = False
            self._abort_reason = ""

    @property
    def aborted(self) -> bool:
        return self._aborted

    # ------------------------------------------------------------------ episodes

    def begin_episode(self) -> None:
        self._check_abort()
        self._in_episode = True

    def end_episode(self) -> None:
        self._in_episode = False

    @contextlib.contextmanager
    def episode(self):
        """``with safety.episode(): ...`` marks an episode (recovery is refused inside)."""
        self.begin_episode()
        try:
            yield self
        finally:
            self.end_episode()

    # ------------------------------------------------------------------ state

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        fresh = getattr(self.inner, "read_joint_state", None)
        if fresh is not None:
            q, qd = fresh()
            return np.asarray(q, dtype=float).reshape(7), np.asarray(qd, dtype=float).reshape(7)
        if self._last is None:
            self._last = self.inner.read()
        return np.asarray(self._last.q, dtype=float).reshape(7), np.asarray(self._last.qd, dtype=float).reshape(7)

    def read(self) -> Measurement:
        self._check_abort()
        m = self.inner.read()
        self._last = m
        if m.collided:
            self._record("collision", "the robot reports a collision/reflex", level=logging.WARNING)
        return m

    # ------------------------------------------------------------------ filters

    def _in_box(self, pos: np.ndarray) -> np.ndarray:
        return np.all((pos >= self.box_lo) & (pos <= self.box_hi), axis=-1)

    def _box_violation(self, pos: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.maximum(self.box_lo - pos, 0.0) + np.maximum(pos - self.box_hi, 0.0), axis=-1)

    def _workspace_scale(self, q: np.ndarray, dq: np.ndarray) -> tuple[float, str]:
        """Largest fraction ``s`` of the joint step ``dq`` from ``q`` that keeps the TCP in the box."""
        n = self.params.workspace_samples
        alphas = np.arange(0, n + 1) / n
        pos = self._forward_kinematics(q[None, :] + alphas[:, None] * dq[None, :])
        inside = self._in_box(pos)
        if inside.all():
            return 1.0, ""
        if inside[0]:
            k = int(np.argmin(inside)) - 1  # last sample before the first one outside
            return float(alphas[k]), f"TCP would leave the workspace box at {np.round(pos[k + 1], 3).tolist()}"
        # Already outside: allow only the move that is least outside (ties: the longest).
        viol = self._box_violation(pos)
        k = int(np.flatnonzero(viol <= viol.min() + 1e-9)[-1])
        return float(alphas[k]), f"TCP is outside the workspace box at {np.round(pos[0], 3).tolist()}; only moves back in are allowed"

    def filter_position(self, q_target, q: np.ndarray) -> tuple[np.ndarray, list[tuple[str, str, np.ndarray, np.ndarray]]]:
        """Safe joint position target for measured ``q``, and the interventions made."""
        raw = np.asarray(q_target, dtype=float)
        if raw.shape != (7,):
            raise SafetyError(f"joint position target must have shape (7,), got {raw.shape}")
        ivs = []
        t = raw
        if not np.all(np.isfinite(t)):
            t = np.where(np.isfinite(t), t, q)
            ivs.append(("non_finite", "non-finite joint position target; holding those joints", raw, t))
        t1 = np.clip(t, self.lo, self.hi)
        if np.any(t1 != t):
            ivs.append(("joint_limit", f"target clipped into the joint limits (margin {self.params.joint_margin} rad)", t, t1))
        step_cap = self.vcap * self.ctrl_dt
        t2 = q + np.clip(t1 - q, -step_cap, step_cap)
        if np.any(np.abs(t2 - t1) > 1e-12):
            ivs.append(("velocity_cap", f"step limited to qd_max*{self.speed_factor:g}*dt", t1, t2))
        s, why = self._workspace_scale(q, t2 - q)
        if s < 1.0:
            t3 = q + s * (t2 - q)
            ivs.append(("workspace", why, t2, t3))
            t2 = t3
        return t2, ivs

    def _brake_bound(self, d: np.ndarray) -> np.ndarray:
        """Speed towards a limit ``d`` away that can still stop in time (>= 0)."""
        a, L = self.acap, self.lookahead
        d = np.maximum(d, 0.0)
        return a * (np.sqrt(L * L + 2.0 * d / a) - L)

    def filter_velocity(self, qd_target, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, list[tuple[str, str, np.ndarray, np.ndarray]]]:
        """Safe joint velocity target for measured ``q``/``qd``, and the interventions made."""
        raw = np.asarray(qd_target, dtype=float)
        if raw.shape != (7,):
            raise SafetyError(f"joint velocity target must have shape (7,), got {raw.shape}")
        ivs = []
        v = raw
        if not np.all(np.isfinite(v)):
            v = np.where(np.isfinite(v), v, 0.0)
            ivs.append(("non_finite", "non-finite joint velocity target; zero for those joints", raw, v))
        v1 = np.clip(v, -self.vcap, self.vcap)
        if np.any(v1 != v):
            ivs.append(("velocity_cap", f"velocity clipped to qd_max*{self.speed_factor:g}", v, v1))
        prev = self._last_vel_cmd if self._last_cmd_kind == "velocity" else np.clip(qd, -self.vcap, self.vcap)
        dv_cap = self.acap * self.ctrl_dt
        v2 = prev + np.clip(v1 - prev, -dv_cap, dv_cap)
        if np.any(np.abs(v2 - v1) > 1e-12):
            ivs.append(("acceleration_cap", f"velocity change limited to qdd_max*{self.speed_factor:g}*dt", v1, v2))
        up = self._brake_bound(self.hi - q)
        down = self._brake_bound(q - self.lo)
        v3 = np.clip(v2, -down, up)
        if np.any(v3 != v2):
            ivs.append(("joint_limit", "velocity towards a joint limit reduced so the joint can stop inside the margin", v2, v3))
        s, why = self._workspace_scale(q, v3 * self.lookahead)
        if s < 1.0:
            v4 = s * v3
            ivs.append(("workspace", why, v3, v4))
            v3 = v4
        return v3, ivs

    # ------------------------------------------------------------------ commands

    def _note_command(self, kind: str) -> None:
        self._last_cmd_t = self._clock()
        self._last_cmd_kind = kind
        self._armed = True

    def send_joint_position(self, q_target: np.ndarray) -> None:
        with self._cmd_lock:
            self._check_abort()
            q, _ = self._state()
            target, ivs = self.filter_position(q_target, q)
            for kind, why, before, after in ivs:
                self._record(kind, why, before, after)
            self._note_command("position")
            self._last_vel_cmd = np.zeros(7)
            if self.dry_run:
                self.dry_run_log.append((self._clock(), "send_joint_position", target))
            else:
                self.inner.send_joint_position(target)

    def send_joint_velocity(self, qd_target: np.ndarray) -> None:
        with self._cmd_lock:
            self._check_abort()
            q, qd = self._state()
            target, ivs = self.filter_velocity(qd_target, q, qd)
            for kind, why, before, after in ivs:
                self._record(kind, why, before, after)
            self._note_command("velocity")
            self._last_vel_cmd = target
            if self.dry_run:
                self.dry_run_log.append((self._clock(), "send_joint_velocity", target))
            else:
                self.inner.send_joint_velocity(target)

    def _inner_stop(self) -> None:
        if self.dry_run:
            self.dry_run_log.append((self._clock(), "stop", None))
        else:
            self.inner.stop()

    def stop(self) -> None:
        with self._cmd_lock:
            self._armed = False
            self._last_vel_cmd = np.zeros(7)
            self._last_cmd_kind = "stop"
            self._inner_stop()

    def gripper_grasp(self) -> bool:
        self._check_abort()
        if self.dry_run:
            self.dry_run_log.append((self._clock(), "gripper_grasp", None))
            return False
        return self.inner.gripper_grasp()

    def gripper_open(self) -> None:
        self._check_abort()
        if self.dry_run:
            self.dry_run_log.append((self._clock(), "gripper_open", None))
            return
        self.inner.gripper_open()

    def wait_for_next_cycle(self) -> None:
        self._check_abort()
        self.inner.wait_for_next_cycle()

    def move_to_joints(self, q: np.ndarray, duration: float = 3.0) -> None:
        """Checked homing move: the target must be finite, inside the joint limits
        (it is clipped into the margin) and put the TCP inside the workspace box."""
        with self._cmd_lock:
            self._check_abort()
            raw = np.asarray(q, dtype=float)
            if raw.shape != (7,) or not np.all(np.isfinite(raw)):
                raise SafetyError(f"move_to_joints target must be 7 finite numbers, got {raw}")
            target = np.clip(raw, self.lo, self.hi)
            if np.any(target != raw):
                self._record("joint_limit", "homing target clipped into the joint limits", raw, target)
            pos = self._forward_kinematics(target[None, :])[0]
            if not self._in_box(pos):
                self._record("workspace", f"homing target refused: TCP at {np.round(pos, 3).tolist()} is outside the box", raw, None, logging.WARNING)
                raise SafetyError(f"move_to_joints target puts the TCP at {np.round(pos, 3).tolist()}, outside the workspace box")
            self._armed = False  # a blocking move is not streamed
            self._last_cmd_kind = "move"
            self._last_vel_cmd = np.zeros(7)
            if self.dry_run:
                self.dry_run_log.append((self._clock(), "move_to_joints", target))
                return
        # Outside the lock, so that an abort from the watchdog thread can preempt it.
        self.inner.move_to_joints(target, duration)
        self._check_abort()

    def recover(self) -> None:
        if self._in_episode:
            self._record("recover_refused", "error recovery is only allowed between episodes", level=logging.WARNING)
            raise SafetyError("error recovery is only allowed between episodes")
        if self.dry_run:
            self.dry_run_log.append((self._clock(), "recover", None))
            return
        self.inner.recover()

    def close(self, close_inner: bool = True) -> None:
        """Stop the watchdog and the arm; close the wrapped robot unless ``close_inner`` is False."""
        if self._closed:
            return
        self._closed = True
        self._wd_stop.set()
        if self._wd_thread is not None and self._wd_thread is not threading.current_thread():
            self._wd_thread.join(timeout=1.0)
        try:
            with self._cmd_lock:
                self._armed = False
                self._inner_stop()
        finally:
            if close_inner:
                self.inner.close()

    def __enter__(self) -> "SafetyLayer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ watchdog

    def _watchdog(self) -> None:
        p = self.params
        while not self._wd_stop.wait(p.watchdog_period_s):
            try:
                if not self._aborted and self._abort_fn():
                    self.abort("operator abort key")
                    continue
                last = self._last_cmd_t
                if not self._armed or last is None or self._clock() - last <= p.watchdog_timeout_s:
                    continue
                with self._cmd_lock:
                    last = self._last_cmd_t
                    now = self._clock()
                    if not self._armed or last is None or now - last <= p.watchdog_timeout_s:
                        continue
                    try:
                        self._inner_stop()
                    except Exception as exc:  # keep watching; retry after another timeout
                        self._last_cmd_t = self._clock()
                        self._record("watchdog", f"stop after {(now - last) * 1e3:.0f} ms without a command FAILED: {exc}", level=logging.ERROR)
                        continue
                    t_returned = self._clock()
                    self._armed = False
                    self._last_vel_cmd = np.zeros(7)
                    self._last_cmd_kind = "stop"
                    self.watchdog_stops.append((last, now, t_returned))
                self._record(
                    "watchdog",
                    f"no arm command for {(now - last) * 1e3:.0f} ms (timeout {p.watchdog_timeout_s * 1e3:.0f} ms): stopped",
                    level=logging.WARNING,
                )
            except Exception:  # the watchdog thread itself must never die
                log.exception("safety watchdog error")

    # ------------------------------------------------------------------ misc

    def describe(self) -> dict:
        p = self.params
        return {
            "safety": p.model_dump(mode="json"),
            "inner": getattr(self.inner, "describe", lambda: {"robot_io": type(self.inner).__name__})(),
        }
