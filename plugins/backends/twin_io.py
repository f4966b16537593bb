"""The twin's robot: MuJoCo C (``mujoco.MjData``, NumPy) behind the real robot's interface.

:class:`TwinRobotIO` implements :class:`~actionbench.plugins.backends.robot_io.RobotIO`
the way the real Panda behaves under franky/libfranka and a RealSense wrist camera, so
the episode loop (``episode_loop.run_protocol_episodes``) cannot tell the two apart:

* **Controllers.** The scene's arm actuators are switched off (zero gain and bias) and
  replaced by a Python emulation of the robot's own 1 kHz joint controllers, evaluated
  every physics step (``sim_dt = 1 / TwinParams.controller_hz``, 1 ms) and applied as
  joint torques through ``qfrc_applied``:

  - joint position command: impedance ``tau = K (q* - q) - D qd`` (libfranka joint
    impedance, ``TwinParams.impedance_k`` / ``impedance_d``);
  - joint velocity command: ``tau = Kv (qd* - qd)`` (``TwinParams.velocity_kv``); a
    velocity target expires after :attr:`TwinRobotIO.velocity_hold_s` without a new one
    (franky/the safety watchdog stop the arm), so a blocking gripper call never leaves
    the arm running;
  - torque action space (``send_torque_goal``): the space's own control law
    (``ActionSpace.torque``) runs in this 1 kHz loop on NumPy, from the goal of the last
    command and the arm's dynamics at each step (MuJoCo C after ``mj_step1``: ``mj_fullM``,
    ``mj_jacSite``, ``qfrc_bias - qfrc_gravcomp``), as a torque controller on the robot
    would; like a velocity target, a torque goal expires after
    :attr:`TwinRobotIO.velocity_hold_s` without a new one (the robot's torque interface
    stops a motion whose commands stop: franky's torque motions time out after 50 ms),
    and the arm is then held at its configuration by the joint impedance;
  - torques are clipped to the Panda's limits (87 N m joints 1-4, 12 N m joints 5-7);
    gravity stays compensated by the model's ``gravcomp``.

  The model's passive arm joint damping (40 / 2 N m s/rad, a property of the reference
  *sim* actuators) is removed: the real robot's controller compensates its joint
  friction, and with it a velocity command would settle at a third of its target.
* **Latency.** A command takes effect ``command_latency_s`` after it is sent (queued and
  switched in at the physics step that reaches that time).
* **Camera.** The state of every physics step goes into a ring buffer; :meth:`read`
  renders the one ``camera_latency_s`` old at 640x480 from the wrist camera through
  ``mujoco.Renderer`` (shadows and reflections off), i.e. the image a real frame of that
  age would show. The episode loop then applies ``image_pipeline.preprocess``, the same
  function the real backend uses.
* **Sensors.** Joint positions carry Gaussian noise (``joint_noise_std``); the end
  effector pose is the forward kinematics of the *measured* joints, as the robot
  reports ``O_T_EE`` from its own readings.
* **Gripper.** :meth:`gripper_grasp` closes at 0.1 m/s with the finger force limited to
  4 N (the reference call ``grasp(0, speed 0.1, force 4, epsilon_outer 0.1)``), waits
  until the fingers stop and 0.25 s more (the reference sleeps that long), and reports
  libfranka's result: ``width - eps_inner < w < width + eps_outer``. With the
  reference's epsilon of 0.1 a grasp on nothing also "succeeds"; the episode loop's
  failed-grasp rule (width < 0.035 m) catches that, exactly as on the robot.
  :meth:`gripper_open` moves the fingers to 0.08 m. Both block and advance physics
  while the arm keeps its command.
* :meth:`wait_for_next_cycle` advances physics by ``ctrl_dt`` (40 steps of 1 ms).

Beyond ``RobotIO`` the twin offers :meth:`reset_scene` (place the cuboid at an episode's
start pose and put the arm at the reference home), :meth:`privileged` (ground truth for
scripted baselines) and :meth:`scene_state` (the task's ``SceneState`` for metrics).
"""

from __future__ import annotations

import copy
import inspect
import logging
import math
import os
import warnings
from collections import deque

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede importing mujoco

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from actionbench.core.types import PANDA_TAU_MAX  # noqa: E402

from .robot_io import Measurement, RobotIO  # noqa: E402
from .twin_params import TwinParams  # noqa: E402

log = logging.getLogger(__name__)

__all__ = ["TwinRobotIO", "TAU_MAX", "GRASP_FORCE", "GRASP_SPEED", "GRASP_EPSILON_INNER", "GRASP_EPSILON_OUTER"]

#: Panda joint torque limits [N m].
TAU_MAX = np.array(PANDA_TAU_MAX)
_NEG_TAU_MAX = -TAU_MAX


def mujoco_arm_dynamics(m, d, qa, va, site, full_m=None, jacp=None, jacr=None):
    """The arm's :class:`~actionbench.core.DynamicsState` from MuJoCo C (valid after
    ``mj_forward`` or ``mj_step1``): ``mj_fullM`` and ``mj_jacSite`` of ``site`` restricted to
    the arm's dofs ``va`` (a slice or an index array), ``qfrc_bias - qfrc_gravcomp``, and the
    true joint state at ``qa``/``va``. ``full_m`` (nv, nv), ``jacp``/``jacr`` (3, nv): buffers
    to reuse (the twin's 1 kHz loop), else allocated."""
    from actionbench.core import DynamicsState

    full_m = np.zeros((m.nv, m.nv)) if full_m is None else full_m
    jacp = np.zeros((3, m.nv)) if jacp is None else jacp
    jacr = np.zeros((3, m.nv)) if jacr is None else jacr
    mujoco.mj_fullM(m, d, full_m)
    mujoco.mj_jacSite(m, d, jacp, jacr, site)
    jac = np.concatenate([jacp[:, va], jacr[:, va]], axis=0)
    mass = full_m[va][:, va].copy()  # the arm's block, for a slice or an index array alike
    return DynamicsState(d.qpos[qa].copy(), d.qvel[va].copy(), d.site_xpos[site].copy(),
                         d.site_xmat[site].reshape(3, 3).copy(), jac, mass, (d.qfrc_bias - d.qfrc_gravcomp)[va])


#: the reference grasp call (reference-code-facts §4): width 0, force 4 N, speed 0.1 m/s
GRASP_FORCE = 4.0
GRASP_SPEED = 0.1
GRASP_EPSILON_INNER = 0.005  # franky's default
GRASP_EPSILON_OUTER = 0.1  # the reference's value
#: the reference sleeps this long after a grasp call [s]
GRASP_SETTLE_S = 0.25
#: full opening width of the Franka Hand [m]
OPEN_WIDTH = 0.08


def _gl_context_ready() -> None:
    """Make ``mujoco.Renderer`` headless even if mujoco was imported before MUJOCO_GL was set.

    mujoco picks its GL backend when it is first imported; with MUJOCO_GL unset it takes
    GLFW, which needs a display. Without a display, switch its choice to EGL.
    """
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:  # other mujoco layouts: nothing to fix
        return
    name = getattr(getattr(gl_context, "GLContext", None), "__module__", "")
    if "glfw" in name and not os.environ.get("DISPLAY"):
        from mujoco.egl import GLContext

        gl_context.GLContext = GLContext
        try:
            from mujoco.rendering.classic import renderer as _renderer

            _renderer.GLContext = GLContext
        except ImportError:
            pass


def _as_slice(index):
    """``index`` (1-D integer array) as a slice where it is a contiguous ascending range, else
    the array: indexing by a slice reads the same values without a gather."""
    idx = np.asarray(index).reshape(-1)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + int(idx.size))
    return idx


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _crop_box(width: int, height: int):
    from .image_pipeline import centre_crop_box

    return centre_crop_box(width, height)


def _crop_of(frame: np.ndarray) -> np.ndarray:
    from .image_pipeline import centre_square_crop

    return np.ascontiguousarray(centre_square_crop(frame))


_PENDING = object()


class TwinMeasurement(Measurement):
    """A twin :class:`Measurement` whose camera frame is rendered only when it is read: a
    policy that never looks at pixels (the scripted pick, which reads the twin's ground
    truth) and the gripper's width checks cost no render. Rendering reads a copy of the
    frame's physics state, never the live one, so when (or whether) it happens changes
    nothing else. :meth:`policy_pixels` gives ``image_pipeline.preprocess(image, size)``
    from a render of the centre crop only (the same pixels, less work)."""

    def __init__(self, *args, _io=None, _qpos=None, **kwargs):
        self._io, self._qpos = _io, _qpos
        super().__init__(*args, **kwargs)

    @property
    def image(self):
        if self._image is _PENDING:
            self._image = self._io._render_full(self.t_image, self._qpos)
        return self._image

    @image.setter
    def image(self, value):
        self._image = value

    def policy_pixels(self, size: int) -> np.ndarray:
        from .image_pipeline import preprocess

        if self._image is not _PENDING:
            return preprocess(self._image, size)
        crop = self._io._render_crop(self.t_image, self._qpos)
        return preprocess(crop, size)  # the crop of a square is itself: the same numbers as from the full frame


class TwinRobotIO(RobotIO):
    """The stand-in Panda; see the module docstring.

    Args:
      env_spec: the (task, action space) pairing; its ``mj_model`` is copied, never changed.
      params: :class:`~actionbench.plugins.backends.twin_params.TwinParams` (defaults if None).
      render: render camera frames (``False``: ``Measurement.image`` is None; for tests
        and benchmarks of the controller alone).
      seed: seed of the sensor noise until :meth:`reset_scene` reseeds it per episode.
    """

    #: a velocity target is dropped to zero (a torque goal to a joint impedance hold) after
    #: this long without a new command [s]
    velocity_hold_s: float = 0.05
    #: passive viscous damping left on the arm joints in the twin [N m s/rad] (None: the model's)
    arm_passive_damping: float | None = 0.0

    def __init__(self, env_spec, params=None, *, render: bool = True, seed: int = 0):
        self.spec = env_spec
        self.params = p = params if params is not None else TwinParams()
        self.ctrl_dt = float(env_spec.cfg.robot.ctrl_dt)
        self.sim_dt = 1.0 / float(p.controller_hz)
        self.n_sub = int(round(self.ctrl_dt / self.sim_dt))
        if abs(self.n_sub * self.sim_dt - self.ctrl_dt) > 1e-9:
            raise ValueError(f"ctrl_dt {self.ctrl_dt} is not a whole number of controller periods {self.sim_dt}")
        self.ids = env_spec.ids
        self.model = self._make_model(env_spec, seed)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qa = _as_slice(self.ids["qpos_arm"])  # a slice where contiguous: views, no gather per substep
        self._va = _as_slice(self.ids["qvel_arm"])
        self._qf = np.asarray(self.ids["qpos_fingers"])
        self._box_q = int(self.ids["qpos_box"])
        self._box_v = int(self.ids["qvel_box"])
        self._box_body = int(self.ids["box_body"])
        box_geom = int(np.flatnonzero(m.geom_bodyid == self._box_body)[0])
        self.box_half = np.array(m.geom_size[box_geom], dtype=float)
        self._grip_act = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "gripper")
        self._grip_forcerange = m.actuator_forcerange[self._grip_act].copy() if self._grip_act >= 0 else None
        self.K = np.asarray(p.impedance_k, dtype=float)
        self.D = np.asarray(p.impedance_d, dtype=float)
        self.Kv = np.asarray(p.velocity_kv, dtype=float)
        for name, g in (("impedance_k", self.K), ("impedance_d", self.D), ("velocity_kv", self.Kv)):
            if g.shape != (7,):
                raise ValueError(f"TwinParams.{name} needs 7 values, got {g.shape}")
        self.rng = np.random.default_rng(seed)

        # controller state (torque mode: _target is (action space, goal ArmCommand))
        self._mode = "position"
        self._target = np.zeros(7)
        self._tcp = int(self.ids["tcp_site"])
        self._full_m = np.zeros((m.nv, m.nv))
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._t_cmd = 0.0
        self._pending: deque = deque()
        # gripper state: per-finger ctrl target ramping toward _grip_goal at _grip_rate [m/s]
        self._grip_goal = OPEN_WIDTH / 2
        self._grip_ctrl = OPEN_WIDTH / 2
        self._grip_rate = GRASP_SPEED / 2
        self._grasped = False
        # camera: (time, qpos) of recent physics steps
        self.render_enabled = render
        keep = int(math.ceil(p.camera_latency_s / self.sim_dt)) + self.n_sub + 4
        self._history: deque = deque(maxlen=keep)
        self._frame_cache: tuple[float, str, np.ndarray] | None = None  # (time, "full" or "crop", pixels)
        self._renderer = None
        self._rdata = mujoco.MjData(m) if render else None
        self._cam = int(self.ids["camera"])
        self.sim_steps = 0  # physics steps taken (for benchmarks)
        self.frames_rendered = {"full": 0, "crop": 0}  # camera renders (for benchmarks)
        self._version = 0  # bumped whenever the physics state changes (scene_state's cache key)
        self._scene_cache: tuple | None = None
        self._crop_renderer = None
        mujoco.mj_forward(m, self.data)
        self._hold_here()
        self._push_history()

    # ---------------------------------------------------------------- model

    def _make_model(self, env_spec, seed: int):
        m = copy.deepcopy(env_spec.mj_model)
        m.opt.timestep = self.sim_dt
        self._apply_model_dr(m, env_spec, seed)
        # Switch the scene's arm actuators off: the emulated controllers drive the arm.
        arm_dofs = set(int(v) for v in env_spec.ids["qvel_arm"])
        self._arm_actuators = []
        for i in range(m.nu):
            if m.actuator_trntype[i] != mujoco.mjtTrn.mjTRN_JOINT:
                continue
            j = int(m.actuator_trnid[i, 0])
            if int(m.jnt_dofadr[j]) in arm_dofs:
                m.actuator_gainprm[i, :] = 0.0
                m.actuator_biasprm[i, :] = 0.0
                self._arm_actuators.append(i)
        if self.arm_passive_damping is not None:
            m.dof_damping[np.asarray(env_spec.ids["qvel_arm"])] = float(self.arm_passive_damping)
        return m

    @staticmethod
    def _apply_model_dr(m, env_spec, seed: int) -> None:
        """Call ``plugins/randomizers/model_dr.apply_to_mjmodel`` if that hook exists."""
        try:
            from actionbench.plugins.randomizers import model_dr
        except ImportError:
            return
        fn = getattr(model_dr, "apply_to_mjmodel", None)
        if fn is None:
            return
        offered = {
            "model": m, "mj_model": m, "m": m, "mjm": m,
            "randomizers": list(getattr(env_spec, "randomizers", [])),
            "rng": np.random.default_rng(seed), "seed": seed,
            "env_spec": env_spec, "spec": env_spec, "cfg": env_spec.cfg,
        }
        try:
            params = inspect.signature(fn).parameters
            kwargs = {k: v for k, v in offered.items() if k in params}
            out = fn(**kwargs) if kwargs else fn(m)
        except Exception as exc:  # an optional hook must not break the twin
            warnings.warn(f"twin: model domain randomization hook failed, running without it: {exc}", stacklevel=3)
            return
        if out is not None and out is not m and isinstance(out, mujoco.MjModel):
            raise TypeError("model_dr.apply_to_mjmodel must modify the model in place")

    # ---------------------------------------------------------------- physics

    def _hold_here(self) -> None:
        self._mode = "position"
        self._target = self.data.qpos[self._qa].copy()
        self._t_cmd = self.data.time
        self._pending.clear()

    def _queue(self, mode: str, target: np.ndarray) -> None:
        target = np.asarray(target, dtype=float).reshape(7)
        if not np.all(np.isfinite(target)):
            raise ValueError(f"twin: non-finite {mode} command {target}")
        self._pending.append((self.data.time + self.params.command_latency_s, mode, target.copy()))

    def _queue_torque(self, space, goal) -> None:
        goal = type(goal)(*(np.array(x, dtype=float) if np.asarray(x).dtype != bool else np.array(x) for x in goal))
        if not all(np.all(np.isfinite(x)) for x in goal):
            raise ValueError(f"twin: non-finite torque goal {goal}")
        self._pending.append((self.data.time + self.params.command_latency_s, "torque", (space, goal)))

    def arm_dynamics(self):
        """The arm's :class:`~actionbench.core.DynamicsState` now (:func:`mujoco_arm_dynamics`
        of the TCP site); true joint readings (the robot's own controller reads its encoders,
        not the noisy measurement)."""
        return mujoco_arm_dynamics(self.model, self.data, self._qa, self._va, self._tcp, self._full_m, self._jacp, self._jacr)

    def _torque_substep(self) -> None:
        """One physics step of the torque mode: forward to this state, the space's torque from
        its dynamics, then the rest of the step (``mj_step1``/``mj_step2``: what ``mj_step``
        does, with the control computed in between, as MuJoCo's control callback would)."""
        mujoco.mj_step1(self.model, self.data)
        space, goal = self._target
        tau = np.asarray(space.torque(goal, self.arm_dynamics()), dtype=float).reshape(7)
        if not np.all(np.isfinite(tau)):
            raise ValueError(f"twin: action space {space.name!r} returned non-finite torques {tau}")
        self._finish_step(tau, mujoco.mj_step2)

    def _finish_step(self, tau, step) -> None:
        """The end of every physics step: the arm torques ``tau`` clipped to the Panda's limits
        and applied, the gripper's ctrl ramp, ``step`` (``mj_step``, or ``mj_step2`` after an
        ``mj_step1``), the counters and the frame history."""
        np.minimum(tau, TAU_MAX, out=tau)
        np.maximum(tau, _NEG_TAU_MAX, out=tau)
        self.data.qfrc_applied[self._va] = tau
        self._gripper_ctrl_step()
        step(self.model, self.data)
        self.sim_steps += 1
        self._version += 1
        self._push_history()

    def _gripper_ctrl_step(self) -> None:
        if self._grip_act >= 0:
            step = self._grip_rate * self.sim_dt
            diff = self._grip_goal - self._grip_ctrl
            self._grip_ctrl += step if diff > step else (-step if diff < -step else diff)
            self.data.ctrl[self._grip_act] = self._grip_ctrl

    def _substep(self) -> None:
        d = self.data
        t = d.time
        pending = self._pending
        while pending and pending[0][0] <= t + 1e-9:
            _, self._mode, self._target = pending.popleft()
            self._t_cmd = t
        if self._mode == "torque":
            if t - self._t_cmd <= self.velocity_hold_s + 1e-9:
                return self._torque_substep()
            self._mode, self._target = "position", d.qpos[self._qa].copy()  # expired: hold where the arm is
        va = self._va
        qd = d.qvel[va]
        if self._mode == "velocity":
            if t - self._t_cmd <= self.velocity_hold_s + 1e-9:
                tau = self.Kv * (self._target - qd)
            else:
                tau = -self.Kv * qd
        else:
            tau = self.K * (self._target - d.qpos[self._qa]) - self.D * qd
        self._finish_step(tau, mujoco.mj_step)

    def _push_history(self) -> None:
        if self.render_enabled:
            self._history.append((self.data.time, self.data.qpos.copy()))

    def advance(self, seconds: float) -> None:
        """Run the controllers and physics for ``seconds`` (whole controller periods)."""
        for _ in range(int(round(seconds / self.sim_dt))):
            self._substep()

    @property
    def time(self) -> float:
        return float(self.data.time)

    # ---------------------------------------------------------------- RobotIO

    def finger_width(self) -> float:
        return float(self.data.qpos[self._qf[0]] + self.data.qpos[self._qf[1]])

    def read(self) -> Measurement:
        d = self.data
        q = d.qpos[self._qa] + self.rng.normal(0.0, self.params.joint_noise_std, 7)
        qd = d.qvel[self._va].copy()
        from actionbench.tasks.panda.kinematics import forward_kinematics

        ee_pos, ee_rot = forward_kinematics(q)
        width = self.finger_width()
        grasped = self._grasped and (-GRASP_EPSILON_INNER < width < GRASP_EPSILON_OUTER)
        fields = dict(q=q, qd=qd, ee_pos=np.asarray(ee_pos, dtype=float), ee_rot=np.asarray(ee_rot, dtype=float),
                      finger_width=width, grasped=bool(grasped), t_state=float(d.time), collided=self._robot_collision())
        if not self.render_enabled:
            return Measurement(image=None, t_image=float("nan"), **fields)
        t_image, qpos = self._frame_state()
        return TwinMeasurement(image=_PENDING, t_image=t_image, _io=self, _qpos=qpos, **fields)

    def _robot_collision(self) -> bool:
        """What the robot's collision detection would flag: contact of the arm or hand
        with the floor or the cuboid (a two-pad grasp excepted) or with itself."""
        from actionbench.tasks.metrics import cube_collision

        s = self.scene_state()
        self._scene_cache = (self._version, s)  # handed once to the scene_state() call that follows a read
        cube = cube_collision(s.hand_box, s.left_pad_box, s.right_pad_box, s.arm_box)
        return bool(s.floor_contact or cube or s.self_contact)

    def send_joint_position(self, q_target: np.ndarray) -> None:
        self._queue("position", q_target)

    def send_joint_velocity(self, qd_target: np.ndarray) -> None:
        self._queue("velocity", qd_target)

    def send_torque_goal(self, space, goal) -> None:
        """A torque action space's goal (its ``command``); ``space.torque`` turns it into
        joint torques at every 1 kHz step until the next goal."""
        if getattr(space, "actuator", None) != "torque":
            raise ValueError(f"twin: send_torque_goal needs a torque action space, got {getattr(space, 'name', space)!r}")
        self._queue_torque(space, goal)

    def stop(self) -> None:
        self._hold_here()

    def wait_for_next_cycle(self) -> None:
        for _ in range(self.n_sub):
            self._substep()

    def _gripper_run(self, goal_per_finger: float, max_s: float, stall: bool) -> None:
        """Move the finger target to ``goal`` at the gripper speed and step physics until
        the fingers arrive (or, with ``stall``, stop on an object)."""
        self._grip_goal = float(goal_per_finger)
        self._grip_rate = GRASP_SPEED / 2
        still = 0
        n_max = int(round(max_s / self.sim_dt))
        for i in range(n_max):
            self._substep()
            v = abs(float(self.data.qvel[self.model.jnt_dofadr[self.model.actuator_trnid[self._grip_act, 0]]]))
            ramp_done = abs(self._grip_ctrl - self._grip_goal) < 1e-9
            pos = float(self.data.qpos[self._qf[0]])
            blocked = stall and (pos - self._grip_ctrl) > 0.002  # target ran ahead of the finger: held by an object
            still = still + 1 if v < 2e-3 and i > 20 else 0
            if (ramp_done or blocked) and still >= 20:
                break

    def gripper_grasp(self) -> bool:
        if self._grip_act < 0:
            return False
        self.model.actuator_forcerange[self._grip_act] = (-GRASP_FORCE, GRASP_FORCE)
        self._gripper_run(0.0, max_s=1.5, stall=True)
        self.advance(GRASP_SETTLE_S)
        width = self.finger_width()
        self._grasped = (0.0 - GRASP_EPSILON_INNER) < width < (0.0 + GRASP_EPSILON_OUTER)
        return bool(self._grasped)

    def gripper_open(self) -> None:
        self._grasped = False
        if self._grip_act < 0:
            return
        self.model.actuator_forcerange[self._grip_act] = self._grip_forcerange
        if abs(self.finger_width() - OPEN_WIDTH) < 1e-3 and abs(self._grip_goal - OPEN_WIDTH / 2) < 1e-9:
            return
        self._gripper_run(OPEN_WIDTH / 2, max_s=1.5, stall=False)

    def move_to_joints(self, q: np.ndarray, duration: float = 3.0) -> None:
        """Minimum-jerk joint move through the impedance controller, then 0.3 s settle."""
        q = np.asarray(q, dtype=float).reshape(7)
        q0 = self.data.qpos[self._qa].copy()
        self._pending.clear()
        self._mode = "position"
        n = max(1, int(round(duration / self.sim_dt)))
        for i in range(1, n + 1):
            s = i / n
            self._target = q0 + (q - q0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
            self._t_cmd = self.data.time
            self._substep()
        self.advance(0.3)

    def close(self) -> None:
        for name in ("_renderer", "_crop_renderer"):
            r = getattr(self, name, None)
            if r is not None:
                r.close()
                setattr(self, name, None)

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    # ---------------------------------------------------------------- camera

    def _frame_state(self) -> tuple[float, np.ndarray]:
        """Time and qpos of the physics step ``camera_latency_s`` ago (the frame a read sees)."""
        want = self.data.time - self.params.camera_latency_s
        chosen = self._history[0]
        for entry in reversed(self._history):
            if entry[0] <= want + 1e-9:
                chosen = entry
                break
        return chosen

    def _frame(self) -> tuple[np.ndarray, float]:
        """The 640x480 RGB frame ``camera_latency_s`` old, and its time stamp."""
        t, qpos = self._frame_state()
        return self._render_full(t, qpos), t

    def _new_renderer(self, width: int):
        _gl_context_ready()
        r = mujoco.Renderer(self.model, height=self.params.camera_height, width=width)
        flags = r.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return r

    def _update_scene(self, renderer, qpos) -> None:
        rd = self._rdata
        rd.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, rd)
        mujoco.mj_camlight(self.model, rd)
        renderer.update_scene(rd, camera=self._cam)

    def _render_full(self, t: float, qpos) -> np.ndarray:
        cache = self._frame_cache
        if cache is not None and cache[0] == t and cache[1] == "full":
            return cache[2]
        if self._renderer is None:
            self._renderer = self._new_renderer(self.params.camera_width)
        self._update_scene(self._renderer, qpos)
        img = self._renderer.render().copy()
        self.frames_rendered["full"] += 1
        self._frame_cache = (t, "full", img)
        return img

    def _render_crop(self, t: float, qpos) -> np.ndarray:
        """The centred square crop of the frame at ``t`` (``image_pipeline.centre_crop_box``),
        pixel for pixel the crop of :meth:`_render_full`'s frame, from less work: the same
        640x480 viewport (so the same projection and window coordinates) on a framebuffer
        only as wide as the crop's right edge (the GL clips the columns right of it), and only
        the crop read back. Narrower buffers that would also drop the left columns (a shifted
        or a square viewport) change pixels (docs/measurements.md, 2026-12-22)."""
        cache = self._frame_cache
        if cache is not None and cache[0] == t:
            return cache[2] if cache[1] == "crop" else _crop_of(cache[2])
        w, h = self.params.camera_width, self.params.camera_height
        x0, y0, side = _crop_box(w, h)
        r = self._crop_renderer
        if r is None:
            r = self._crop_renderer = self._new_renderer(x0 + side)
        ctx, con = getattr(r, "_gl_context", None), getattr(r, "_mjr_context", None)
        if con is None or not hasattr(mujoco, "mjr_readPixels"):  # another Renderer layout: the plain way
            return _crop_of(self._render_full(t, qpos))
        self._update_scene(r, qpos)
        if ctx is not None:
            ctx.make_current()
        mujoco.mjr_render(mujoco.MjrRect(0, 0, w, h), r.scene, con)
        out = np.empty((side, side, 3), np.uint8)
        mujoco.mjr_readPixels(out, None, mujoco.MjrRect(x0, h - y0 - side, side, side), con)
        img = np.ascontiguousarray(out[::-1])
        self.frames_rendered["crop"] += 1
        self._frame_cache = (t, "crop", img)
        return img

    # ---------------------------------------------------------------- twin-only

    def reset_scene(self, episode, q_arm: np.ndarray | None = None, settle_s: float = 0.2) -> None:
        """Start an episode: the cuboid at ``episode.box_xy`` / ``box_yaw`` on the floor,
        the arm at ``q_arm`` (default: the reference home solved to the EE start pose),
        gripper open, controllers holding, noise reseeded with ``episode.seed``."""
        from .episode_loop import home_joints

        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        q = home_joints() if q_arm is None else np.asarray(q_arm, dtype=float)
        d.qpos[self._qa] = q
        d.qpos[self._qf] = OPEN_WIDTH / 2
        self._set_box(episode.box_xy, episode.box_yaw)
        d.qvel[:] = 0.0
        if self._grip_act >= 0:
            self.model.actuator_forcerange[self._grip_act] = self._grip_forcerange
        self._grip_goal = self._grip_ctrl = OPEN_WIDTH / 2
        self._grasped = False
        self.rng = np.random.default_rng(int(episode.seed))
        mujoco.mj_forward(m, d)
        self._version += 1
        self._history.clear()
        self._frame_cache = None
        self._hold_here()
        self._push_history()
        self.advance(settle_s)

    def _set_box(self, xy, yaw: float) -> None:
        d, b = self.data, self._box_q
        d.qpos[b:b + 3] = (float(xy[0]), float(xy[1]), float(self.box_half[2]))
        d.qpos[b + 3:b + 7] = _yaw_quat(float(yaw))
        d.qvel[self._box_v:self._box_v + 6] = 0.0

    def place_cube(self, episode, settle_s: float = 0.2) -> None:
        """Put the cuboid at an episode's start pose and leave the arm where it is: what
        the operator (or the reference's automatic re-placement) does on the robot."""
        self._set_box(episode.box_xy, episode.box_yaw)
        mujoco.mj_forward(self.model, self.data)
        self._version += 1
        self.advance(settle_s)

    def privileged(self) -> dict:
        """Ground truth a scripted baseline may read (never given to learned policies)."""
        d = self.data
        tcp = int(self.ids["tcp_site"])
        bq = d.qpos[self._box_q + 3:self._box_q + 7].copy()
        return {
            "box_pos": d.xpos[self._box_body].copy(),
            "box_rot": d.xmat[self._box_body].reshape(3, 3).copy(),
            "box_quat": bq,
            "box_half": self.box_half.copy(),
            "tcp_pos": d.site_xpos[tcp].copy(),
            "tcp_rot": d.site_xmat[tcp].reshape(3, 3).copy(),
            "finger_width": self.finger_width(),
            "q": d.qpos[self._qa].copy(),
        }

    def scene_state(self):
        """The scene now, as arrays of its own: NumPy indexing of ``MjData``'s buffers
        gives views, which the next physics step would overwrite, so the protocol loop's
        step-to-step differences (pushed distance, the push reward's displacement) would
        read 0 (they did, until 2026-12-13). The first call after :meth:`read` returns the
        scene ``read`` built for its collision flag (physics has not moved since), once."""
        from .env_spec import scene_state_from

        cached, self._scene_cache = self._scene_cache, None
        if cached is not None and cached[0] == self._version:  # the one read() just built for this state
            return cached[1]
        d = self.data
        arrays = [np.array(a) for a in (d.qpos, d.qvel, d.qacc, d.site_xpos, d.site_xmat, d.xpos, d.xmat, d.sensordata,
                                        d.geom_xpos, d.cam_xpos, d.cam_xmat)]
        return scene_state_from(*arrays, self.ids, np)

    def describe(self) -> dict:
        p = self.params
        return {
            "robot": "twin (MuJoCo C stand-in Panda)", "mujoco": mujoco.__version__, "sim_dt": self.sim_dt,
            "controller_hz": p.controller_hz, "command_latency_s": p.command_latency_s,
            "camera_latency_s": p.camera_latency_s, "joint_noise_std": p.joint_noise_std,
            "camera": f"{p.camera_width}x{p.camera_height}", "arm_passive_damping": self.arm_passive_damping,
        }
