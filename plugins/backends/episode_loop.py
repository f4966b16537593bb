"""The real-world evaluation protocol, shared by the twin and the real backend.

:func:`run_protocol_episodes` runs a policy on a :class:`~.robot_io.RobotIO` (the twin,
or franky behind the safety layer) with the paper's real-robot protocol (reference
facts §4, §6, §8.4, §9):

* **Reset.** Twin: ``io.reset_scene(episode)`` places the cuboid at the episode's start
  pose and puts the arm at the reference home. Real: the gripper opens, the arm moves to
  the reference home joints and then to the IK solution of the EE start pose
  (0.57, 0, 0.2) m with the home orientation (:func:`home_joints`), and the operator
  places the cuboid (``operator.place_cube(episode)``, blocking until confirmed).
* **Loop at 25 Hz.** Read a measurement; the observation is
  ``{"pixels/view_0": image_pipeline.preprocess(frame), "_prop": task.proprio(...)}``
  with *no* noise (as on the robot), the last raw action and the loop's grasp flag;
  ``privileged`` is the twin's ground truth (``io.privileged()``) or None. The action
  (NaN actions are counted and replaced by zeros; others clipped to [-1, 1]) goes
  through ``env_spec.action_space.command`` with an :class:`~actionbench.core.ArmState`
  built from the measurement (the action space's ``base`` param decides what an
  increment is added to; the real configs use ``"measured"``), and the joint position
  or velocity target is sent as the action space's actuator requires (a torque space's
  goal goes to ``io.send_torque_goal``, which only the twin has).
* **Gripper (pick).** Close (``io.gripper_grasp()``, blocking) when the gripper action is
  below the action space's close threshold, nothing is held and the EE is below
  0.19 m; open when holding and the action is >= the open threshold (0.9). A grasp that
  reports nothing held, or leaves the fingers narrower than 0.035 m (checked every
  step while holding), is a failed attempt: the gripper reopens; the trial ends after
  ``max_failed_grasps`` of them.
* **Termination.** Pick success: holding and the cuboid centre at or above
  ``success_height`` on the twin (it sees the cuboid), the EE above it on the robot
  (the reference's rule); a workspace violation of the EE (``evaluation.workspace``);
  too many failed grasps; the time limit (robot clock: wall clock on the robot,
  simulated time on the twin, including blocking gripper calls); on the twin also a
  cuboid out of bounds.
* **Metrics per step.** Jerk from the measured joint velocities by finite differences
  at the nominal 0.04 s (rad/s^3, previous values 0 at reset, as the reference);
  collisions (twin: the scene's contact sensors; real: the robot's collision flag);
  pushed distance (twin: true planar cuboid displacement; both: the real robot's EE
  proxy, with the cuboid-in-lower-image test done on the camera frame by HSV, as the
  reference); IK failures; NaN actions. Time to success is steps x ctrl_dt.

``on_episode(record)`` gets one dict per finished episode with exactly
``core.results.EPISODE_COLUMNS``.

Operator protocol (real backend; all optional except ``place_cube``):
``place_cube(episode)`` blocks until the cuboid is at the start pose;
``abort_requested() -> bool`` is polled every step (ends the trial as ``"abort"``);
``episode_done(record)`` is told each record.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Callable

import numpy as np

from actionbench.core import ArmState, EpisodeSpec
from actionbench.core.results import EPISODE_COLUMNS, TERMINATIONS

log = logging.getLogger(__name__)

__all__ = [
    "REAL_HOME_Q", "HOME_EE_POS", "CLOSE_MAX_EE_Z", "MIN_GRASP_WIDTH", "home_joints", "start_poses",
    "run_protocol_episodes", "cube_in_lower_half", "ProtocolLimits",
]

#: the reference robot's home joints (reference facts §9.6) [rad]
REAL_HOME_Q = (-0.01267, 0.23113, 0.01397, -2.11848, -0.00838, 2.33091, 0.80890)
#: the EE start position the reference solves IK to from home [m]
HOME_EE_POS = (0.57, 0.0, 0.2)
#: the gripper may only close with the EE below this height [m] (reference §4)
CLOSE_MAX_EE_Z = 0.19
#: a grasp leaving the fingers narrower than this held nothing (reference §4) [m]
MIN_GRASP_WIDTH = 0.035
#: the real push protocol's defaults where an experiment has no evaluation section
_DEFAULT_TIME_LIMIT = {True: 30.0, False: 12.0}  # keyed by task.has_gripper

_HOME_CACHE: dict = {}


def home_joints() -> np.ndarray:
    """Joint configuration of the episode start: IK from the reference home joints to
    the EE at :data:`HOME_EE_POS` with the home orientation and q7 (reference §9.6)."""
    if "q" not in _HOME_CACHE:
        from actionbench.tasks.panda.kinematics import forward_kinematics, inverse_kinematics

        home = np.asarray(REAL_HOME_Q, dtype=np.float64)
        _, rot = forward_kinematics(home)
        q, ok = inverse_kinematics(np.asarray(HOME_EE_POS, dtype=np.float64), rot, home[6], home)
        if not bool(ok):
            raise RuntimeError("IK to the home EE pose failed")
        _HOME_CACHE["q"] = np.asarray(q, dtype=np.float64)
    return _HOME_CACHE["q"].copy()


def start_poses(cfg) -> list[EpisodeSpec]:
    """The experiment's fixed, seeded list of cuboid start poses (the same list for
    every action space and backend): ``evaluation.trials`` draws of x, y, yaw uniform in
    ``evaluation.start_poses`` ranges from ``numpy.random.default_rng(seed)``; each
    episode gets its own noise seed from the same stream."""
    ev = cfg.evaluation
    if ev is None:
        raise ValueError(f"experiment {cfg.id!r} has no [evaluation] section, so no start poses")
    sp = ev.start_poses
    n = int(ev.trials)
    rng = np.random.default_rng(int(sp.seed))
    xs = rng.uniform(sp.x_range[0], sp.x_range[1], n)
    ys = rng.uniform(sp.y_range[0], sp.y_range[1], n)
    yaws = rng.uniform(sp.yaw_range[0], sp.yaw_range[1], n)
    seeds = rng.integers(0, 2**31 - 1, n)
    return [EpisodeSpec(i, int(seeds[i]), (float(xs[i]), float(ys[i])), float(yaws[i])) for i in range(n)]


class ProtocolLimits:
    """The protocol numbers of one evaluation (from ``cfg.evaluation`` or defaults)."""

    def __init__(self, env_spec, cfg_eval=None):
        cfg = env_spec.cfg
        ev = cfg_eval if cfg_eval is not None else getattr(cfg, "evaluation", None)
        pick = bool(env_spec.task.has_gripper)
        self.time_limit_s = float(ev.time_limit_s) if ev is not None else _DEFAULT_TIME_LIMIT[pick]
        self.max_failed_grasps = int(ev.max_failed_grasps) if ev is not None else 10
        self.success_height = float(ev.success_height) if ev is not None else 0.17
        ws = ev.workspace if ev is not None else None
        self.ws_lo = np.array([ws.x[0], ws.y[0], ws.z[0]] if ws is not None else [0.27, -0.35, -np.inf])
        self.ws_hi = np.array([ws.x[1], ws.y[1], ws.z[1]] if ws is not None else [0.8, 0.35, 0.5])
        g = cfg.robot.gripper
        self.close_threshold = float(env_spec.close_threshold)
        self.open_threshold = float(g.open_threshold)

    def outside_workspace(self, ee_pos) -> bool:
        p = np.asarray(ee_pos, dtype=float)
        return bool(np.any(p < self.ws_lo) or np.any(p > self.ws_hi))


def cube_in_lower_half(frame_rgb: np.ndarray | None) -> bool:
    """Whether the red cuboid's centroid lies in the bottom half of a camera frame: the
    real push proxy's image test (reference §8.4: hue 0-10 or 170-180, S, V >= 90,
    opening/closing, largest contour)."""
    if frame_rgb is None:
        return False
    import cv2

    hsv = cv2.cvtColor(np.ascontiguousarray(frame_rgb), cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, (0, 90, 90), (10, 255, 255)) | cv2.inRange(hsv, (170, 90, 90), (180, 255, 255))
    kernel = np.ones((5, 5), np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return False
    c = max(contours, key=cv2.contourArea)
    mom = cv2.moments(c)
    if mom["m00"] <= 0:
        return False
    return bool(mom["m01"] / mom["m00"] > frame_rgb.shape[0] / 2)


def _measured_scene(m, true_scene=None):
    """A SceneState of what the robot measures (for ``task.proprio``); fields the robot
    cannot measure are zeros (or, on the twin, the truth, which proprio never reads)."""
    from actionbench.core import SceneState

    if true_scene is not None:
        return true_scene._replace(q=m.q, qd=m.qd, tcp_pos=m.ee_pos, finger_width=m.finger_width)
    z3, z33, f = np.zeros(3), np.eye(3), False
    return SceneState(
        q=m.q, qd=m.qd, qacc=np.zeros(7), finger_width=np.asarray(m.finger_width), tcp_pos=m.ee_pos,
        gripper_pos=m.ee_pos, box_pos=z3, box_rot=z33, floor_contact=f, left_pad_box=f, right_pad_box=f,
        hand_box=f, arm_box=f, self_contact=f, base_pos=z3, cam_pos=z3, cam_rot=z33,
    )


def _pixels_of(m, size: int) -> Callable[[], np.ndarray]:
    """The policy input of measurement ``m``, computed when called: ``preprocess(m.image,
    size)`` (zeros without a camera); a twin measurement renders only the crop it needs
    (``policy_pixels``)."""
    from actionbench.plugins.backends.image_pipeline import preprocess

    def pixels() -> np.ndarray:
        fast = getattr(m, "policy_pixels", None)
        if fast is not None:
            return fast(size)
        return preprocess(m.image, size) if m.image is not None else np.zeros((size, size, 3), np.float32)

    return pixels


class _Observation(dict):
    """The observation dict, its pixel entry computed on first read: a policy that never
    reads pixels (the scripted pick with the twin's ground truth) costs no render. Every
    way of reading it (``obs[k]``, ``get``, ``in``, iteration, ``items``, ``dict(obs)``,
    ``{**obs}``, ``copy``) sees all its keys and values; code that reads the dict's storage
    below Python (a C extension) gets the values only after one of those."""

    __slots__ = ("_lazy_key", "_make")

    def __init__(self, data: dict, lazy_key: str, make: Callable[[], Any]):
        super().__init__(data)
        self._lazy_key, self._make = lazy_key, make

    def _fill(self) -> None:
        make = self._make
        if make is not None:
            self._make = None
            dict.__setitem__(self, self._lazy_key, make())

    def __missing__(self, key):
        if key == self._lazy_key and self._make is not None:
            self._fill()
            return dict.__getitem__(self, key)
        raise KeyError(key)

    def get(self, key, default=None):
        if key == self._lazy_key:
            self._fill()
        return dict.get(self, key, default)

    def __contains__(self, key):
        return (key == self._lazy_key and self._make is not None) or dict.__contains__(self, key)

    def __iter__(self):
        self._fill()
        return dict.__iter__(self)

    def __len__(self):
        self._fill()
        return dict.__len__(self)

    def keys(self):
        self._fill()
        return dict.keys(self)

    def values(self):
        self._fill()
        return dict.values(self)

    def items(self):
        self._fill()
        return dict.items(self)

    def copy(self):
        self._fill()
        return dict(self)

    def __repr__(self):
        self._fill()
        return dict.__repr__(self)

    def __eq__(self, other):
        self._fill()
        return dict.__eq__(self, other)

    __hash__ = None  # type: ignore[assignment]

    def __reduce__(self):
        self._fill()
        return (dict, (dict(self),))


def _is_operator_abort(exc: BaseException) -> bool:
    return type(exc).__name__ == "OperatorAbort"


def _reset_sample(task, ep: EpisodeSpec, box_z: float):
    from actionbench.core import ResetSample

    base = ResetSample(np.asarray(HOME_EE_POS, dtype=float), np.array([0.0, 0.0, box_z]), np.array([1.0, 0.0, 0.0, 0.0]),
                       np.zeros(3), np.asarray(False))
    return task.place_box(base, np.asarray(ep.box_xy, dtype=float), np.asarray(ep.box_yaw, dtype=float))


def _reset_real(io, operator, ep: EpisodeSpec, pick: bool) -> None:
    try:
        io.recover()
    except NotImplementedError:
        pass
    io.gripper_open()
    io.move_to_joints(np.asarray(REAL_HOME_Q, dtype=float))
    io.move_to_joints(home_joints())
    if operator is not None:
        operator.place_cube(ep)


def run_protocol_episodes(
    env_spec,
    io,
    policy,
    episodes: list[EpisodeSpec],
    on_episode: Callable[[dict], None],
    *,
    backend: str,
    operator: Any = None,
    cfg_eval: Any = None,
) -> list[dict]:
    """Run ``episodes`` with the real-robot protocol; see the module docstring.

    Returns the records (also passed to ``on_episode`` one by one as episodes end).
    The ``policy`` and ``seed`` columns take ``policy.label`` / ``policy.seed`` when the
    policy has them (a trained policy's ``<action_space>-seed<k>`` and training seed),
    else the plugin name and -1.
    """
    limits = ProtocolLimits(env_spec, cfg_eval)
    base = getattr(env_spec.action_space.params, "base", "measured")
    if base != "measured":
        log.warning("%s: action space %s adds its increments to the %s, not the measurement as on the real "
                    "robot (set base = \"measured\" in the experiment's action space)", backend,
                    env_spec.action_space.name, base.replace("_", " "))
    records = []
    for ep in episodes:
        rec, abort = _run_one(env_spec, io, policy, ep, limits, backend=backend, operator=operator)
        records.append(rec)
        on_episode(rec)
        if operator is not None and hasattr(operator, "episode_done"):
            operator.episode_done(rec)
        if abort is not None:  # the aborted trial is on file; the evaluation stops
            raise abort
    return records


def _run_one(env_spec, io, policy, ep: EpisodeSpec, limits: ProtocolLimits, *, backend: str, operator):
    """One trial: ``(record, abort)``, ``abort`` the operator-abort exception or None."""
    from actionbench.tasks import metrics as M

    cfg = env_spec.cfg
    task = env_spec.task
    space = env_spec.action_space
    pick = bool(task.has_gripper)
    ctrl_dt = float(cfg.robot.ctrl_dt)
    size = int(cfg.robot.image_size)
    adim = int(task.action_dim)
    twin = hasattr(io, "reset_scene")

    # ---- reset
    if twin:
        io.reset_scene(ep)
    else:
        _reset_real(io, operator, ep, pick)
    policy.reset(ep.index)
    begin = getattr(io, "begin_episode", None)
    if begin is not None:
        begin()
    pop_iv = getattr(io, "pop_interventions", None)
    if pop_iv is not None:
        pop_iv()

    scene_fn = getattr(io, "scene_state", None)
    priv_fn = getattr(io, "privileged", None)
    m = io.read()
    scene = scene_fn() if scene_fn is not None else None
    reset_sample = None
    task_info = None
    if scene is not None:
        reset_sample = _reset_sample(task, ep, float(scene.box_pos[2]))
        task_info = task.init_info(scene)
    box_start = None if scene is None else np.array(scene.box_pos, dtype=float)

    noise = np.zeros(15)
    last_action = np.zeros(adim, dtype=np.float32)
    grasped = False
    failed_grasps = nan_actions = ik_failures = steps = 0
    floor_steps = cube_steps = self_steps = robot_coll = 0
    pushed = pushed_proxy = ret = 0.0
    jerks: list[float] = []
    prev_qd = np.zeros(7)
    prev_acc = np.zeros(7)
    prev_joint_target = np.asarray(m.q, dtype=float).copy()
    prev_ee_pos = np.asarray(m.ee_pos, dtype=float).copy()
    prev_ee_rot = np.asarray(m.ee_rot, dtype=float).copy()
    t0 = m.t_state
    termination = None
    reraise = None

    def fail_grasp():
        nonlocal failed_grasps, grasped
        failed_grasps += 1
        grasped = False
        io.gripper_open()

    try:
        while True:
            # ---- termination on the current state
            if pick and grasped:
                held_high = (scene.box_pos[2] >= limits.success_height) if scene is not None else (m.ee_pos[2] > limits.success_height)
                if held_high:
                    termination = "success"
                    break
            if limits.outside_workspace(m.ee_pos):
                termination = "workspace"
                break
            if pick and failed_grasps >= limits.max_failed_grasps:
                termination = "failed_grasps"
                break
            if scene is not None and bool(task.failed(scene)):
                termination = "out_of_bounds"
                break
            if m.t_state - t0 >= limits.time_limit_s - 1e-9:
                termination = "timeout"
                break
            if operator is not None and getattr(operator, "abort_requested", None) is not None and operator.abort_requested():
                termination = "abort"
                break

            # ---- observation and action
            prop = task.proprio(_measured_scene(m, scene), last_action.astype(np.float64), np.asarray(grasped), noise)
            obs = _Observation({"_prop": np.asarray(prop, dtype=np.float32)}, "pixels/view_0", _pixels_of(m, size))
            privileged = priv_fn() if priv_fn is not None else None
            raw = np.asarray(policy.act(obs, privileged), dtype=np.float64).reshape(-1)
            if raw.shape != (adim,):
                from actionbench.core.errors import ActionbenchError

                raise ActionbenchError(f"policy {policy.name!r} returned an action of shape {raw.shape} for action space "
                                       f"{env_spec.action_space.name!r}, expected ({adim},)")
            if not np.all(np.isfinite(raw)):
                nan_actions += 1
                action = np.zeros(adim)
            else:
                action = np.clip(raw, -1.0, 1.0)
            last_action = action.astype(np.float32)

            # ---- arm command
            arm = ArmState(np.asarray(m.q, float), np.asarray(m.qd, float), np.asarray(m.ee_pos, float),
                           np.asarray(m.ee_rot, float), prev_joint_target, prev_ee_pos, prev_ee_rot)
            cmd = space.command(action[:7], arm)
            target = np.asarray(cmd.target, dtype=float)
            if not np.all(np.isfinite(target)):  # never pass a non-finite command on
                target = np.asarray(m.q, float) if space.actuator == "position" else np.zeros(7)
            ik_failures += int(bool(np.asarray(cmd.ik_failed)))
            if space.actuator == "torque":  # the goal; the robot's 1 kHz loop runs space.torque on it
                send_torque = getattr(io, "send_torque_goal", None)
                if send_torque is None:
                    from actionbench.core.errors import ActionbenchError

                    raise ActionbenchError(f"action space {space.name!r} drives a torque actuator; {type(io).__name__} has no "
                                           "torque path (send_torque_goal): evaluate it on the twin")
                send_torque(space, cmd)
            elif space.actuator == "position":
                io.send_joint_position(target)
            else:
                io.send_joint_velocity(target)
            prev_joint_target = np.asarray(cmd.joint_target, dtype=float)
            prev_ee_pos = np.asarray(cmd.ee_pos, dtype=float)
            prev_ee_rot = np.asarray(cmd.ee_rot, dtype=float)

            # ---- gripper (real rule, reference §4)
            if pick:
                a_g = float(action[7])
                if not grasped and a_g < limits.close_threshold and m.ee_pos[2] < CLOSE_MAX_EE_Z:
                    ok = bool(io.gripper_grasp())
                    width = float(io.read().finger_width)
                    if ok and width >= MIN_GRASP_WIDTH:
                        grasped = True
                    else:
                        fail_grasp()
                elif grasped and a_g >= limits.open_threshold:
                    grasped = False
                    io.gripper_open()

            # ---- advance one control period
            io.wait_for_next_cycle()
            steps += 1
            m_prev = m
            m = io.read()
            scene_prev = scene
            scene = scene_fn() if scene_fn is not None else None
            if pick and grasped and float(m.finger_width) < MIN_GRASP_WIDTH:
                fail_grasp()

            # ---- per-step metrics
            qd = np.asarray(m.qd, dtype=float)
            acc = (qd - prev_qd) / ctrl_dt
            jerks.append(float(np.linalg.norm((acc - prev_acc) / ctrl_dt)))
            prev_qd, prev_acc = qd, acc
            robot_coll += int(bool(m.collided))
            if scene is not None:
                floor_steps += int(bool(scene.floor_contact))
                cube_steps += int(bool(M.cube_collision(scene.hand_box, scene.left_pad_box, scene.right_pad_box, scene.arm_box)))
                self_steps += int(bool(scene.self_contact))
                pushed += float(M.planar_step(scene.box_pos, scene_prev.box_pos))
                r, task_info, _ = task.step(scene, task_info, reset_sample)
                ret += float(r) if np.isfinite(r) else 0.0
            low = float(m.ee_pos[2]) < 0.0557
            in_lower = np.asarray(cube_in_lower_half(m.image) if low else False)
            pushed_proxy += float(M.pushed_distance_proxy_step(np.asarray(m.ee_pos, float), np.asarray(m_prev.ee_pos, float), in_lower))
    except BaseException as exc:
        if not _is_operator_abort(exc):
            raise
        termination, reraise = "abort", exc
    finally:
        try:
            io.stop()
        finally:
            end = getattr(io, "end_episode", None)
            if end is not None:
                end()

    assert termination in TERMINATIONS, termination
    success = termination == "success"
    real = scene_fn is None
    nan = math.nan
    record = {
        "experiment": cfg.id,
        "task": task.name,
        "backend": backend,
        "policy": getattr(policy, "label", None) or policy.name,
        "action_space": space.name,
        "seed": int(getattr(policy, "seed", -1) if getattr(policy, "seed", None) is not None else -1),
        "episode": int(ep.index),
        "start_x": float(ep.box_xy[0]),
        "start_y": float(ep.box_xy[1]),
        "start_yaw": float(ep.box_yaw),
        "success": bool(success),
        "time_to_success_s": M.time_to_success(steps - 1 if success else None, ctrl_dt),
        "duration_s": float(m.t_state - t0),
        "steps": int(steps),
        "termination": termination,
        "floor_collision_steps": nan if real else int(floor_steps),
        "cube_collision_steps": nan if real else int(cube_steps),
        "self_collision_steps": nan if real else int(self_steps),
        "robot_collisions": int(robot_coll),
        "jerk_mean": float(np.mean(jerks)) if jerks else 0.0,
        "jerk_max": float(np.max(jerks)) if jerks else 0.0,
        "pushed_distance_m": nan if real else float(pushed),
        "pushed_distance_proxy_m": float(pushed_proxy),
        "net_displacement_m": nan if real else float(M.planar_step(np.asarray(scene.box_pos, float), box_start)),
        "failed_grasps": int(failed_grasps),
        "ik_failures": int(ik_failures),
        "nan_actions": int(nan_actions),
        "return": nan if real else float(ret),
    }
    assert tuple(record) == EPISODE_COLUMNS, set(record) ^ set(EPISODE_COLUMNS)
    log.info("episode %d (%s, %s): %s after %d steps", ep.index, space.name, backend, termination, steps)
    return record, reraise
