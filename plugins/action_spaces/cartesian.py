"""Cartesian action spaces through analytical Panda IK: pose increment (dx) and pose
velocity (xdot).

Both compute the same joint target q' = IK(x (+) c * a, q7'); dx sends it to the PD
position actuator, xdot sends (q' - q) / ctrl_dt to the P velocity actuator (paper,
"Cartesian Space"). Action layout: a[0:3] translation, a[3:6] rotation (so(3) vector in
the base frame), a[6] the increment of q7, the redundancy parameter of the IK.

IK failure rule: where IK has no solution inside the joint limits, the last valid joint
target is kept (position actuator) / the arm is held (velocity actuator: zero velocity
toward the last valid target), and ``ik_failed`` is set so the env counts it.
"""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import Field

from actionbench.core import ActionSpace, ActionSpaceParams, ArmCommand
from actionbench.core.arrays import namespace
from actionbench.core.params import Bounds

from .joint import clip_joint_positions, clip_joint_velocities


def clip_rotation_vector(omega, max_norm, xp):
    norm = xp.sqrt(xp.sum(omega * omega, axis=-1, keepdims=True))
    factor = xp.where(norm > max_norm, max_norm / xp.maximum(norm, 1e-12), xp.ones_like(norm))
    return omega * factor


def clamp_tilt(rot, max_tilt, xp):
    """Rotate ``rot`` so its tool z axis is within ``max_tilt`` rad of straight down."""
    from actionbench.tasks.panda.kinematics import so3_exp

    z = rot[..., :, 2]
    down = xp.asarray([0.0, 0.0, -1.0], dtype=rot.dtype)
    cos = xp.clip(xp.sum(z * down, axis=-1), -1.0, 1.0)
    angle = xp.acos(cos)
    axis = xp.linalg.cross(z, xp.broadcast_to(down, z.shape))
    axis_n = xp.sqrt(xp.sum(axis * axis, axis=-1, keepdims=True))
    axis = axis / xp.maximum(axis_n, 1e-12)
    excess = xp.maximum(angle - max_tilt, 0.0)
    correction = so3_exp(axis * excess[..., None])
    return correction @ rot


class _CartesianParams(ActionSpaceParams):
    scale: float = Field(0.05, gt=0, description="m per unit action per step (translation).")
    rot_scale: Optional[float] = Field(None, gt=0, description="rad per unit action per step for rotation (default: scale).")
    q7_scale: Optional[float] = Field(None, gt=0, description="rad per unit action per step for q7 (default: scale).")
    max_rot_step: float = Field(0.1, gt=0, description="Cap on the rotation increment per step [rad].")
    max_tilt: float = Field(0.35, gt=0, description="Max angle of the tool z axis from straight down [rad].")
    q7_limit: float = Field(2.9, gt=0, description="|q7| bound of the redundancy parameter [rad].")
    workspace_x: Bounds = Field((0.25, 0.77), description="Bounds of the end-effector target x [m] (low < high).")
    workspace_y: Bounds = Field((-0.32, 0.32), description="Bounds of the target y [m] (low < high).")
    workspace_z: Bounds = Field((0.02, 0.5), description="Bounds of the target z [m] (low < high).")
    base: Literal["previous_target", "measured"] = Field(
        "previous_target",
        description="Translation base: the integrated Cartesian target (reference sim) or the measured EE (real robot).",
    )


class _CartesianBase(ActionSpace):
    units = {"translation": "m/step", "rotation": "rad/step (capped by max_rot_step)", "q7": "rad/step"}

    def pose_goal(self, action, state):
        """The Cartesian goal x (+) c a: position (..., 3) in the workspace box, rotation
        (..., 3, 3) within ``max_tilt`` of straight down, and q7 (...,) within ``q7_limit``
        (the goal ee_pose_osc tracks by torque control, too)."""
        from actionbench.tasks.panda.kinematics import so3_exp

        xp = namespace(action, state.q)
        p = self.params
        rot_scale = p.rot_scale or p.scale
        q7_scale = p.q7_scale or p.scale
        base_pos = state.prev_ee_pos if p.base == "previous_target" else state.ee_pos
        pos = base_pos + p.scale * action[..., 0:3]
        lo = xp.asarray([p.workspace_x[0], p.workspace_y[0], p.workspace_z[0]], dtype=pos.dtype)
        hi = xp.asarray([p.workspace_x[1], p.workspace_y[1], p.workspace_z[1]], dtype=pos.dtype)
        pos = xp.clip(pos, lo, hi)
        omega = clip_rotation_vector(rot_scale * action[..., 3:6], p.max_rot_step, xp)
        rot = so3_exp(omega) @ state.ee_rot  # increment about base-frame axes
        rot = clamp_tilt(rot, p.max_tilt, xp)
        q7 = xp.clip(state.q[..., 6] + q7_scale * action[..., 6], -p.q7_limit, p.q7_limit)
        return pos, rot, q7

    def ik_target(self, action, state):
        from actionbench.tasks.panda.kinematics import inverse_kinematics

        xp = namespace(action, state.q)
        pos, rot, q7 = self.pose_goal(action, state)
        q_ik, ok = inverse_kinematics(pos, rot, q7, state.q)
        q_t = xp.where(ok[..., None], q_ik, state.prev_joint_target)
        q_t = clip_joint_positions(q_t, self.robot, xp)
        ee_pos = xp.where(ok[..., None], pos, state.prev_ee_pos)
        ee_rot = xp.where(ok[..., None, None], rot, state.prev_ee_rot)
        return q_t, ee_pos, ee_rot, xp.logical_not(ok)


class EEPoseIncrementParams(_CartesianParams):
    kind: Literal["ee_pose_increment"] = "ee_pose_increment"


class EEPoseIncrement(_CartesianBase):
    """dx: x' = x (+) c a -> IK -> q' for the PD position actuator."""

    name = "ee_pose_increment"
    symbol = "dx"
    Params = EEPoseIncrementParams
    actuator = "position"

    def command(self, action, state):
        q_t, ee_pos, ee_rot, failed = self.ik_target(action, state)
        return ArmCommand(q_t, q_t, ee_pos, ee_rot, failed)


class EEPoseVelocityParams(_CartesianParams):
    kind: Literal["ee_pose_velocity"] = "ee_pose_velocity"


class EEPoseVelocity(_CartesianBase):
    """xdot: the same IK target, sent as qdot' = (q' - q) / ctrl_dt to the P velocity actuator."""

    name = "ee_pose_velocity"
    symbol = "xdot"
    Params = EEPoseVelocityParams
    actuator = "velocity"

    def command(self, action, state):
        q_t, ee_pos, ee_rot, failed = self.ik_target(action, state)
        xp = namespace(action, state.q)
        qd = clip_joint_velocities((q_t - state.q) / self.robot.ctrl_dt, self.robot, xp)
        return ArmCommand(qd, q_t, ee_pos, ee_rot, failed)
