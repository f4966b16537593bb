"""Everything a backend needs to run one (task, action space) pairing, without jax.

``make_env_spec`` resolves the config's plugin names through the registry, builds the
scene MJCF with the right actuator, compiles it with MuJoCo C, and looks up the ids the
backends read (sensor addresses, sites, bodies, camera).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from actionbench.core import RobotSpec
from actionbench.core.errors import ConfigError
from actionbench.core.registry import get_registry


@dataclass
class EnvSpec:
    cfg: Any
    task: Any
    action_space: Any
    actuator: Any
    randomizers: list
    xml: str
    mj_model: Any
    robot: RobotSpec
    ids: dict = field(default_factory=dict)

    @property
    def n_substeps(self) -> int:
        return int(round(self.cfg.robot.ctrl_dt / self.cfg.robot.sim_dt))

    @property
    def action_dim(self) -> int:
        return self.task.action_dim

    @property
    def episode_steps(self) -> int:
        return self.task.episode_steps(self.cfg.robot.ctrl_dt)

    def for_evaluation(self) -> "EnvSpec":
        """This spec with the task's evaluation start distribution (``Task.for_evaluation``:
        pick draws no guided starts by default); the compiled model is shared."""
        from dataclasses import replace

        task = self.task.for_evaluation()
        return self if task is self.task else replace(self, task=task)

    @property
    def close_threshold(self) -> float:
        g = self.cfg.robot.gripper
        return g.close_threshold_by_action_space.get(self.action_space.name, g.close_threshold)


def find_action_space_params(cfg, name: str):
    for a in cfg.action_spaces:
        if a.kind == name:
            return a
    raise ConfigError(f"action space {name!r} is not in experiment {cfg.id!r} (has: {[a.kind for a in cfg.action_spaces]})")


def make_env_spec(cfg, action_space: str, *, scale: float | None = None, ee_x_min: float | None = None, param_updates: dict | None = None) -> EnvSpec:
    import mujoco

    from actionbench.plugins.actuators import gripper_element
    from actionbench.tasks.scene import Q_MAX, Q_MIN, QD_MAX, build_scene_xml

    reg = get_registry()
    task_cls = reg.get("task", cfg.task.kind)
    task = task_cls(cfg.task)
    as_params = find_action_space_params(cfg, action_space)
    updates = dict(param_updates or {})
    if scale is not None:
        updates["scale"] = scale
    if ee_x_min is not None and "workspace_x" in type(as_params).model_fields:
        updates["workspace_x"] = (ee_x_min, as_params.workspace_x[1])
    if updates:
        as_params = type(as_params).model_validate({**as_params.model_dump(), **updates})
    robot = RobotSpec(tuple(Q_MIN), tuple(Q_MAX), tuple(QD_MAX), cfg.robot.ctrl_dt)
    space = reg.get("action_space", action_space)(as_params, robot)
    act_params = getattr(cfg.robot, f"{space.actuator}_actuator", None)
    if act_params is None:
        raise ConfigError(f"action space {action_space!r}: actuator kind {space.actuator!r} has no robot.{space.actuator}_actuator "
                          "(known: position, velocity, torque)")
    actuator = reg.get("actuator", act_params.kind)(act_params)
    if actuator.kind != space.actuator:
        raise ConfigError(f"robot.{space.actuator}_actuator: {act_params.kind!r} is a {actuator.kind} actuator")
    randomizers = [reg.get("randomizer", r.kind)(r) for r in cfg.randomizers if getattr(r, "enabled", True)]
    xml = build_scene_xml(task, cfg.robot, actuator, gripper_element())
    try:
        m = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        raise ConfigError(f"robot.model: the scene for {cfg.robot.model!r} does not compile: {exc}") from None
    m.opt.timestep = cfg.robot.sim_dt
    spec = EnvSpec(cfg, task, space, actuator, randomizers, xml, m, robot)
    spec.ids = model_ids(m, cfg.robot.camera)
    return spec


def model_ids(m, camera: str) -> dict:
    import mujoco

    def jid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

    arm = [jid(f"joint{i}") for i in range(1, 8)]
    ids = {
        "qpos_arm": np.array([m.jnt_qposadr[j] for j in arm]),
        "qvel_arm": np.array([m.jnt_dofadr[j] for j in arm]),
        "qpos_fingers": np.array([m.jnt_qposadr[jid("finger_joint1")], m.jnt_qposadr[jid("finger_joint2")]]),
        "qpos_box": int(m.jnt_qposadr[jid("box_joint")]),
        "qvel_box": int(m.jnt_dofadr[jid("box_joint")]),
        "box_body": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "box"),
        "tcp_site": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp"),
        "gripper_site": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "gripper"),
        "camera": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera),
        "base_geom": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "white_base"),
        "fovy": float(m.cam_fovy[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)]),
    }
    sens = {}
    for i in range(m.nsensor):
        sens[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i)] = int(m.sensor_adr[i])
    ids["sensors"] = sens
    return ids


def scene_state_from(qpos, qvel, qacc, site_xpos, site_xmat, xpos, xmat, sensordata, geom_xpos, cam_xpos, cam_xmat, ids, xp):
    """A :class:`~actionbench.core.SceneState` from MuJoCo data arrays (MJX or C; leading batch dims allowed)."""
    from actionbench.core import SceneState

    s = ids["sensors"]

    def found(name):
        return sensordata[..., s[name]] > 0

    def count(name):
        return sensordata[..., s[name]]

    batch = qpos.shape[:-1]
    box = ids["box_body"]
    box_rot = frame_rot(xmat, box, xp)
    cam = ids["camera"]
    cam_rot = frame_rot(cam_xmat, cam, xp)
    floor = found("floor_hand") | found("floor_left") | found("floor_right")
    hand_like = count("hand_box") + count("left_pad_box") + count("right_pad_box")
    arm_box = (count("robot_box") - hand_like) > 0
    self_contact = (count("robot_self") - count("fingers_self")) > 0
    base = geom_xpos[..., ids["base_geom"], :] if ids["base_geom"] >= 0 else xp.zeros(batch + (3,), dtype=qpos.dtype)
    fingers = ids["qpos_fingers"]
    return SceneState(
        q=qpos[..., ids["qpos_arm"]], qd=qvel[..., ids["qvel_arm"]], qacc=qacc[..., ids["qvel_arm"]],
        finger_width=qpos[..., fingers[0]] + qpos[..., fingers[1]],
        tcp_pos=site_xpos[..., ids["tcp_site"], :], gripper_pos=site_xpos[..., ids["gripper_site"], :],
        box_pos=xpos[..., box, :], box_rot=box_rot,
        floor_contact=floor, left_pad_box=found("left_pad_box"), right_pad_box=found("right_pad_box"),
        hand_box=found("hand_box"), arm_box=arm_box, self_contact=self_contact, base_pos=base,
        cam_pos=cam_xpos[..., cam, :], cam_rot=cam_rot,
    )


def frame_rot(xmat, index: int, xp):
    """Rotation matrix (..., 3, 3) of one body/site/camera frame from a MuJoCo C array
    (n, 9) or an MJX one (..., n, 3, 3)."""
    if xmat.shape[-1] == 9:
        m = xmat[..., index, :]
        return xp.reshape(m, m.shape[:-1] + (3, 3))
    return xmat[..., index, :, :]
