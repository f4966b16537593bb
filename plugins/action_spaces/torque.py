"""Torque action spaces, beyond the paper: a pose increment tracked by operational-space
control (ee_pose_osc) and joint torques on top of gravity compensation (joint_torque).

Both drive the torque (motor) actuator and work in two stages (core/action_space.py):
:meth:`command` turns the action into a goal once per control step, :meth:`torque` turns
the goal into joint torques at every physics step from the arm's dynamics then
(:class:`~actionbench.core.DynamicsState`: mass matrix, TCP Jacobian, bias forces, which
the sim backend takes from MJX and the twin from MuJoCo C), as a robot's 1 kHz torque
controller does.

Gravity: this project's Panda has ``gravcomp=1`` on every link, so MuJoCo applies the arm's
gravity compensation itself, as the real Panda's controller adds it to every commanded
torque under libfranka torque control. ``DynamicsState.bias`` is what is left to cancel
(Coriolis and centrifugal forces, and the gravity of any link without gravcomp); both
spaces add it. Every torque is clipped to the robot's torque limits (``RobotSpec.tau_max``,
the Panda's 87 N m on joints 1-4 and 12 N m on joints 5-7), and a non-finite one (a
diverged state) is replaced by 0.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from actionbench.core import ActionSpace, ActionSpaceParams, ArmCommand
from actionbench.core.arrays import namespace

from .cartesian import _CartesianBase, _CartesianParams
from .joint import clip_joint_positions


def clip_torques(tau, robot, xp):
    """``tau`` within +-``robot.tau_max``; a non-finite entry (a diverged state) becomes 0."""
    lim = xp.asarray(robot.tau_max, dtype=tau.dtype)
    return xp.where(xp.isfinite(tau), xp.clip(tau, -lim, lim), xp.zeros_like(tau))


def orientation_error(goal_rot, rot, xp):
    """(..., 3) rotation error from ``rot`` toward ``goal_rot`` in the base frame:
    0.5 * sum_i r_i x g_i over the frames' axes = sin(angle) * axis of ``goal_rot rot^T``
    (the operational-space controllers' usual error; robosuite's orientation_error). The
    goals here are at most a few tenths of a rad away, where it is the rotation vector."""
    return 0.5 * xp.sum(xp.linalg.cross(rot, goal_rot, axis=-2), axis=-1)


def spd_pinv(a, rtol: float, xp):
    """Pseudo-inverse (..., n, n) of the symmetric positive semi-definite ``a``, dropping the
    directions whose eigenvalue is below ``rtol`` times the largest: near a singular pose
    the task-space inertia stays bounded instead of exploding along the lost direction."""
    a = 0.5 * (a + xp.matrix_transpose(a))
    w, v = xp.linalg.eigh(a)
    keep = w > rtol * xp.max(w, axis=-1, keepdims=True)
    w_inv = xp.where(keep, 1.0 / xp.where(keep, w, xp.ones_like(w)), xp.zeros_like(w))
    return (v * w_inv[..., None, :]) @ xp.matrix_transpose(v)


# -- ee_pose_osc -------------------------------------------------------------------------


class EEPoseOSCParams(_CartesianParams):
    kind: Literal["ee_pose_osc"] = "ee_pose_osc"
    kp_translation: float = Field(
        400.0, gt=0, description="Task-space stiffness of the position [1/s^2]: commanded TCP acceleration per metre of "
        "error (times the task-space inertia = force). 400 gives a natural frequency of 20 rad/s.")
    kp_rotation: float = Field(
        400.0, gt=0, description="Task-space stiffness of the orientation [1/s^2]: angular acceleration per rad of error.")
    damping_ratio: float = Field(
        1.0, ge=0, description="Task-space damping ratio: damping kd = 2 * damping_ratio * sqrt(kp) [1/s] (1 = critical).")
    kp_nullspace: float = Field(
        10.0, ge=0, description="Stiffness of the null-space pull toward the posture [1/s^2] (times the joint-space "
        "inertia; damping 2 sqrt(kp_nullspace) [1/s]); robosuite's OSC default.")
    inertia_rtol: float = Field(
        1e-4, gt=0, lt=1, description="Task-space inertia: directions whose inverse-inertia eigenvalue is below this "
        "fraction of the largest are dropped (bounded forces near singular poses).")


class EEPoseOSC(_CartesianBase):
    """Pose increment by operational-space control: the goal x (+) c a exactly as dx makes it
    (``pose_goal``: the same base, workspace box, rotation cap, tilt clamp and q7), tracked at
    every physics step by

        tau = J^T Lambda (Kp e - Kd J qd) + N^T M (kp_n (q_p - q) - kd_n qd) + bias,

    with Lambda = (J M^-1 J^T)^+ the task-space inertia, N = I - M^-1 J^T Lambda J the
    dynamically consistent null-space projector, e = (position error, orientation error),
    and q_p the posture: the previous command's posture (at the start of an episode the
    start configuration, as robosuite's OSC pulls toward the initial joints) with joint 7
    replaced by dx's q7 goal, so a[6] steers the redundancy as in dx. No IK: ``ik_failed``
    is never set. ``target`` and ``joint_target`` are the posture q_p.
    """

    name = "ee_pose_osc"
    symbol = "osc"
    Params = EEPoseOSCParams
    actuator = "torque"

    def command(self, action, state):
        xp = namespace(action, state.q)
        pos, rot, q7 = self.pose_goal(action, state)
        posture = xp.concat([state.prev_joint_target[..., :6], q7[..., None]], axis=-1)
        posture = clip_joint_positions(posture, self.robot, xp)
        failed = xp.zeros(action.shape[:-1], dtype=xp.bool)
        return ArmCommand(posture, posture, pos, rot, failed)

    def torque(self, goal, dyn):
        xp = namespace(dyn.q, dyn.mass)
        p = self.params
        jac, mass = dyn.jac, dyn.mass
        jac_t = xp.matrix_transpose(jac)
        minv_jt = xp.linalg.solve(mass, jac_t)  # (..., 7, 6)
        lam = spd_pinv(jac @ minv_jt, p.inertia_rtol, xp)  # task-space inertia (..., 6, 6)
        kp = xp.asarray([p.kp_translation] * 3 + [p.kp_rotation] * 3, dtype=dyn.q.dtype)
        kd = 2.0 * p.damping_ratio * xp.sqrt(kp)
        err = xp.concat([goal.ee_pos - dyn.ee_pos, orientation_error(goal.ee_rot, dyn.ee_rot, xp)], axis=-1)
        vel = (jac @ dyn.qd[..., None])[..., 0]
        force = lam @ (kp * err - kd * vel)[..., None]
        tau_task = (jac_t @ force)[..., 0]
        null = xp.eye(7, dtype=dyn.q.dtype) - (minv_jt @ lam) @ jac
        kdn = 2.0 * p.kp_nullspace ** 0.5
        posture_acc = p.kp_nullspace * (goal.joint_target - dyn.q) - kdn * dyn.qd
        tau_null = (xp.matrix_transpose(null) @ (mass @ posture_acc[..., None]))[..., 0]
        return clip_torques(tau_task + tau_null + dyn.bias, self.robot, xp)

    def unit_action_meaning(self):
        p = self.params
        kd = lambda kp: 2.0 * p.damping_ratio * kp ** 0.5  # noqa: E731
        out = super().unit_action_meaning()
        out["tracking"] = (f"pose goal tracked by operational-space control at every physics step: kp {p.kp_translation:g} 1/s² "
                           f"(translation), {p.kp_rotation:g} 1/s² (rotation), kd {kd(p.kp_translation):g} / "
                           f"{kd(p.kp_rotation):g} 1/s; a unit translation step asks for "
                           f"{p.kp_translation * p.scale:g} m/s² at first")
        return out


# -- joint_torque ------------------------------------------------------------------------


class JointTorqueParams(ActionSpaceParams):
    kind: Literal["joint_torque"] = "joint_torque"
    scale: float = Field(
        0.1, gt=0, le=1, description="Joint torque per unit action as a fraction of each joint's torque limit "
        "(0.1: 8.7 N m on joints 1-4, 1.2 N m on joints 5-7), on top of gravity and Coriolis compensation.")


class JointTorque(ActionSpace):
    """Joint torque: tau = clip(scale * tau_max * a + bias, +-tau_max), recomputed at every
    physics step (the bias changes with the state; the policy's part is held over the
    control step). ``target`` is the policy's torque scale * tau_max * a [N m];
    ``joint_target`` the measured q (a torque aims at no position)."""

    name = "joint_torque"
    symbol = "tau"
    Params = JointTorqueParams
    actuator = "torque"
    units = {"joint": "× torque limit"}

    def command(self, action, state):
        xp = namespace(action, state.q)
        tau = self.params.scale * xp.asarray(self.robot.tau_max, dtype=action.dtype) * action
        failed = xp.zeros(action.shape[:-1], dtype=xp.bool)
        q = clip_joint_positions(state.q, self.robot, xp)
        return ArmCommand(tau, q, state.ee_pos, state.ee_rot, failed)

    def torque(self, goal, dyn):
        xp = namespace(dyn.q, goal.target)
        return clip_torques(goal.target + dyn.bias, self.robot, xp)

    def unit_action_meaning(self):
        s, lim = self.params.scale, self.robot.tau_max
        per_joint = ", ".join(f"{s * t:g}" for t in lim)
        return {"joint": f"{s:g} × torque limit = ({per_joint}) N m on joints 1-7, on top of gravity and Coriolis compensation"}
