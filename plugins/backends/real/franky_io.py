"""``RobotIO`` for a real Franka: an :class:`ArmDriver` (franky) + the wrist RealSense camera.

:class:`FrankyRobotIO` is the real backend's robot. It adds nothing but plumbing and
timing on top of its parts: state and the newest camera frame become a
:class:`~actionbench.plugins.backends.robot_io.Measurement`, commands go to the driver,
and :meth:`FrankyRobotIO.wait_for_next_cycle` paces the loop at ``1 / ctrl_dt`` (25 Hz)
on ``time.monotonic``. Safety lives in
:class:`~actionbench.plugins.backends.real.safety.SafetyLayer`, which wraps this object;
:func:`make_real_robot` builds the pair.

Per step, ``Measurement.extra`` carries what the episode writer logs next to the
metrics: ``camera_latency_s`` (host arrival - device timestamp), ``camera_frame``,
``camera_frame_age_s`` (how old the frame is when read), ``camera_frame_repeat`` (the
same frame as last step), ``contact``, ``robot_error``, ``q_d``/``dq_d`` (what the robot
was last commanded), ``robot_time_s`` (the robot's own clock) and ``cycle_overrun_s``
(how late the previous tick was).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..robot_io import Measurement, RobotIO
from .camera import RealSenseCamera
from .driver import ArmDriver, CollisionThresholds, DriverError, FrankyDriver

log = logging.getLogger(__name__)

__all__ = ["CameraParams", "FrankyIOParams", "FrankyRobotIO", "GraspParams", "make_real_robot"]


class GraspParams(BaseModel):
    """The reference's grasp call (facts section 4): width 0, 4 N, 0.1 m/s, eps_outer 0.1."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    width: float = Field(0.0, ge=0.0, le=0.08, description="Grasp target width [m].")
    speed: float = Field(0.1, gt=0.0, le=0.2, description="Finger speed [m/s].")
    force: float = Field(4.0, gt=0.0, le=70.0, description="Grasp force [N].")
    epsilon_inner: float = Field(0.005, ge=0.0, description="Accepted stall width below the target [m].")
    epsilon_outer: float = Field(0.1, ge=0.0, description="Accepted stall width above the target [m].")
    settle_s: float = Field(0.25, ge=0.0, description="Pause after a grasp or release [s] (the reference's sleep).")
    open_speed: float = Field(0.1, gt=0.0, le=0.2, description="Speed of gripper_open [m/s].")


class CameraParams(BaseModel):
    """The wrist camera's colour stream."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    serial: str | None = Field(None, description="Camera serial number; None = the first one found.")
    width: int = Field(640, description="Colour stream width [px].")
    height: int = Field(480, description="Colour stream height [px].")
    fps: int = Field(30, description="Colour stream rate [frames/s].")
    stream_format: Literal["bgr8", "rgb8"] = Field("bgr8", description="Stream pixel format (frames are returned as RGB).")
    playback_file: str | None = Field(None, description="Replay a recording (.bag/.db3) instead of a camera.")


class FrankyIOParams(BaseModel):
    """How to reach and drive the real robot."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    host: str = Field("172.16.0.2", description="FCI address of the robot (the Franka default network).")
    ctrl_dt: float = Field(0.04, gt=0.0, description="Control period [s] (25 Hz in the paper).")
    position_mode: Literal["trajectory", "impedance"] = Field(
        "trajectory", description="Joint position targets via the robot's joint impedance controller + Ruckig, or franky's client-side impedance tracker."
    )
    impedance_k: tuple[float, ...] | None = Field(None, description="Joint stiffness [Nm/rad], 7 values; None = the robot's default.")
    impedance_d: tuple[float, ...] | None = Field(None, description="Joint damping [Nms/rad] (impedance mode only).")
    velocity_hold_s: float = Field(0.05, gt=0.0, description="A velocity target is held this long if no new one arrives.")
    realtime: bool = Field(True, description="Require a PREEMPT_RT kernel (franky RealtimeConfig.Enforce).")
    joint_limits: Literal["panda", "fr3"] = Field("panda", description="Limit table franky plans within: the Panda's (FER) or the FR3's.")
    dynamics_margin: float = Field(0.9, gt=0.0, le=1.0, description="Fraction of the robot's limits the commanded stream may reach, motion switches included (driver.planner_limits).")
    limit_rate: bool = Field(True, description="libfranka's rate limiter on streamed commands.")
    lowpass_cutoff_hz: float = Field(
        1000.0, gt=0.0, le=1000.0, description="libfranka's low-pass filter on commands [Hz]; 1000 = off (see FrankyDriver)."
    )
    with_gripper: bool = Field(True, description="Connect to the Franka Hand.")
    homing_speed_factor: float = Field(0.15, gt=0.0, le=1.0, description="Dynamics factor of move_to_joints.")
    homing_tolerance: float = Field(5e-3, gt=0.0, description="move_to_joints re-commands the pose until every joint is this close [rad].")
    homing_attempts: int = Field(3, ge=1, description="Moves move_to_joints makes before it gives up with a DriverError.")
    ee_source: Literal["robot", "fk"] = Field(
        "robot", description="Measurement.ee_pos/ee_rot from the robot's O_T_EE (Desk's end effector) or from the project's Panda FK of q."
    )
    grasp: GraspParams = Field(default_factory=GraspParams)
    camera: CameraParams | None = Field(default_factory=CameraParams, description="The wrist camera; None = no camera (image is None).")


class FrankyRobotIO(RobotIO):
    """RobotIO on an :class:`ArmDriver` and an optional :class:`RealSenseCamera`.

    ``FrankyRobotIO(params, env_spec)`` also works: ``params`` a :class:`FrankyIOParams`
    or the real backend's params (``robot_ip``, ``camera_serial``), ``env_spec`` (or None)
    supplying ``cfg.robot.ctrl_dt``; the driver and camera are then built from them.

    Args:
      driver: a connected (or connectable: ``connect=True``) arm driver.
      camera: the wrist camera (started here if not yet), or None.
      ctrl_dt: control period [s].
      grasp: gripper parameters.
      ee_source: see :class:`FrankyIOParams`.
      connect: call ``driver.connect()`` now.
    """

    def __init__(
        self,
        driver: ArmDriver,
        camera: RealSenseCamera | None = None,
        *,
        ctrl_dt: float = 0.04,
        grasp: GraspParams | None = None,
        ee_source: str = "robot",
        homing_speed_factor: float = 0.15,
        homing_tolerance: float = 5e-3,
        homing_attempts: int = 3,
        connect: bool = True,
        first_frame_timeout_s: float = 2.0,
    ):
        if not isinstance(driver, ArmDriver):  # FrankyRobotIO(params, env_spec)
            params = _io_params(driver, camera)
            driver, camera = _build(params)
            ctrl_dt, grasp, ee_source, homing_speed_factor = params.ctrl_dt, params.grasp, params.ee_source, params.homing_speed_factor
            homing_tolerance, homing_attempts = params.homing_tolerance, params.homing_attempts
            if params.impedance_k is not None:
                self._pending_impedance = (params.impedance_k, params.impedance_d)
        self.driver = driver
        self.camera = camera
        self.ctrl_dt = float(ctrl_dt)
        self.grasp = grasp or GraspParams()
        self.ee_source = ee_source
        self.homing_speed_factor = homing_speed_factor
        self.homing_tolerance = float(homing_tolerance)
        self.homing_attempts = int(homing_attempts)
        self.first_frame_timeout_s = first_frame_timeout_s
        self._next_tick: float | None = None
        self._last_overrun = 0.0
        self.overruns = 0
        self._last_frame_number: int | None = None
        self._fk = None
        if connect:
            driver.connect()
        pending = getattr(self, "_pending_impedance", None)
        if pending is not None:
            driver.set_impedance(*pending)
        if camera is not None and not camera.started:
            try:
                camera.start()
            except BaseException:
                driver.close()
                raise

    @classmethod
    def from_params(cls, params: FrankyIOParams) -> "FrankyRobotIO":
        return cls(params, None)

    # ------------------------------------------------------------------ reading

    def read_joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh (q, qd) without a camera frame (used by the safety layer per command)."""
        st = self.driver.read_state()
        return st.q, st.qd

    def _ee(self, st) -> tuple[np.ndarray, np.ndarray]:
        if self.ee_source == "fk":
            if self._fk is None:
                from actionbench.tasks.panda.kinematics import forward_kinematics

                self._fk = forward_kinematics
            pos, rot = self._fk(st.q)
            return np.asarray(pos, dtype=float), np.asarray(rot, dtype=float)
        return st.ee_pose[:3, 3].copy(), st.ee_pose[:3, :3].copy()

    def read(self) -> Measurement:
        st = self.driver.read_state()
        image, t_image = None, float("nan")
        extra = {
            "contact": st.contact,
            "robot_error": st.error,
            "q_d": st.q_d,
            "dq_d": st.dq_d,
            "cycle_overrun_s": self._last_overrun,
            "robot_time_s": st.robot_time,
            **st.extra,
        }
        if self.camera is not None:
            frame = self.camera.latest()
            if frame is None:
                frame = self.camera.wait_for_frame(timeout=self.first_frame_timeout_s)
            image, t_image = frame.image, frame.capture_monotonic_s
            extra.update(
                camera_frame=frame.frame_number,
                camera_latency_s=frame.latency_s,
                camera_frame_age_s=time.monotonic() - frame.host_monotonic_s,
                camera_frame_repeat=frame.frame_number == self._last_frame_number,
                camera_timestamp_domain=frame.timestamp_domain,
            )
            self._last_frame_number = frame.frame_number
        ee_pos, ee_rot = self._ee(st)
        return Measurement(
            q=st.q,
            qd=st.qd,
            ee_pos=ee_pos,
            ee_rot=ee_rot,
            finger_width=st.finger_width,
            grasped=st.grasped,
            image=image,
            t_state=st.t,
            t_image=t_image,
            collided=st.collided,
            extra=extra,
        )

    # ------------------------------------------------------------------ commands

    def send_joint_position(self, q_target: np.ndarray) -> None:
        self.driver.set_joint_position_target(q_target)

    def send_joint_velocity(self, qd_target: np.ndarray) -> None:
        self.driver.set_joint_velocity_target(qd_target)

    def gripper_grasp(self) -> bool:
        g = self.grasp
        ok = self.driver.gripper_grasp(g.width, g.speed, g.force, g.epsilon_inner, g.epsilon_outer)
        if g.settle_s:
            time.sleep(g.settle_s)
        return ok

    def gripper_open(self) -> None:
        self.driver.gripper_open(self.grasp.open_speed)
        if self.grasp.settle_s:
            time.sleep(self.grasp.settle_s)

    def stop(self) -> None:
        self.driver.stop(wait=False)
        self._next_tick = None

    def wait_for_next_cycle(self) -> None:
        """Sleep until the next tick of a ``ctrl_dt`` grid on ``time.monotonic``.

        A tick that comes more than one period late restarts the grid from now (no
        burst of catch-up cycles); every late tick is counted in :attr:`overruns`.
        """
        now = time.monotonic()
        if self._next_tick is None:
            self._next_tick = now + self.ctrl_dt
        else:
            self._next_tick += self.ctrl_dt
        delay = self._next_tick - now
        if delay > 0:
            time.sleep(delay)
            self._last_overrun = 0.0
        else:
            self._last_overrun = -delay
            self.overruns += 1
            if -delay > self.ctrl_dt:
                log.warning("control loop %.1f ms late; restarting the %d Hz grid", -delay * 1e3, round(1 / self.ctrl_dt))
                self._next_tick = now

    def move_to_joints(self, q: np.ndarray, duration: float = 3.0) -> None:
        """Point-to-point move, repeated until every joint is within ``homing_tolerance``.

        Why repeat: a joint motion ends when its trajectory does, and the robot then holds
        wherever the arm is. A real Panda's joint controller tracks to ~1e-4 rad, so one
        move arrives; franka-sim's idle hold keeps the arm where the motion's end found it,
        and on a loaded CI machine that was 0.011-0.022 rad short on joint 7 (two suite runs
        in three, 2026-12-14). Each trial is meant to start from the same pose, so homing
        checks arrival instead of trusting it.
        """
        self._next_tick = None
        q = np.asarray(q, dtype=float).reshape(7)
        for attempt in range(1, self.homing_attempts + 1):
            # the first move takes `duration`; a re-command only covers the residual
            self.driver.move_to_joints(q, speed_factor=self.homing_speed_factor, min_duration_s=duration if attempt == 1 else None)
            err = np.abs(np.asarray(self.driver.read_state().q, dtype=float) - q)
            if float(err.max()) <= self.homing_tolerance:
                return
            log.info("homing attempt %d ended %.4f rad from the target on joint %d; moving again", attempt, err.max(), int(err.argmax()) + 1)
        raise DriverError(
            f"move_to_joints: after {self.homing_attempts} moves joint {int(err.argmax()) + 1} is still "
            f"{err.max():.4f} rad from its target (homing_tolerance {self.homing_tolerance} rad)"
        )

    def recover(self) -> None:
        if not self.driver.recover():
            log.warning("automatic error recovery reported failure")

    def set_collision_thresholds(self, thresholds: CollisionThresholds) -> None:
        self.driver.set_collision_thresholds(thresholds)

    def set_speed_factor(self, factor: float) -> None:
        self.driver.set_speed_factor(factor)

    def set_impedance(self, k, d=None) -> None:
        self.driver.set_impedance(k, d)

    def close(self) -> None:
        try:
            self.driver.close()
        finally:
            if self.camera is not None:
                self.camera.stop()

    def describe(self) -> dict:
        out = {"robot_io": "franky", **self.driver.describe()}
        if self.camera is not None:
            out["camera"] = {"source": self.camera.source, "width": self.camera.width, "height": self.camera.height, "fps": self.camera.fps}
        return out


def _io_params(params, env_spec=None) -> FrankyIOParams:
    """FrankyIOParams from itself or from the real backend's params (robot_ip, camera_serial)."""
    if isinstance(params, FrankyIOParams):
        out = params
    else:
        fields = {}
        host = getattr(params, "robot_ip", None) or getattr(params, "host", None)
        if host:
            fields["host"] = host
        serial = getattr(params, "camera_serial", None)
        fields["camera"] = CameraParams(serial=serial)
        out = FrankyIOParams(**fields)
    ctrl_dt = getattr(getattr(getattr(env_spec, "cfg", None), "robot", None), "ctrl_dt", None)
    if ctrl_dt is not None and float(ctrl_dt) != out.ctrl_dt:
        out = out.model_copy(update={"ctrl_dt": float(ctrl_dt)})
    return out


def _build(params: FrankyIOParams) -> tuple[FrankyDriver, RealSenseCamera | None]:
    driver = FrankyDriver(
        params.host,
        position_mode=params.position_mode,
        velocity_hold_s=params.velocity_hold_s,
        realtime=params.realtime,
        with_gripper=params.with_gripper,
        joint_limits=params.joint_limits,
        dynamics_margin=params.dynamics_margin,
        limit_rate=params.limit_rate,
        lowpass_cutoff_hz=params.lowpass_cutoff_hz,
    )
    camera = None
    if params.camera is not None:
        c = params.camera
        camera = RealSenseCamera(c.width, c.height, c.fps, c.stream_format, serial=c.serial, playback_file=c.playback_file)
    return driver, camera


def make_real_robot(params: FrankyIOParams, safety=None, abort: threading.Event | None = None):
    """``SafetyLayer(FrankyRobotIO.from_params(params))``: the robot the real backend uses.

    ``safety`` is a :class:`~actionbench.plugins.backends.real.safety.SafetyParams` (default
    limits if None). In dry-run mode the robot is still connected and read, never commanded.
    """
    from .safety import SafetyLayer, SafetyParams

    io = FrankyRobotIO.from_params(params)
    try:
        return SafetyLayer(io, safety or SafetyParams(), abort=abort)
    except BaseException:
        io.close()
        raise

