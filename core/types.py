"""Plain data that crosses the plugin boundaries.

Every array field has leading batch dimensions ``...`` (none on the twin and real
backends, ``(num_worlds,)`` in the sim backend). NamedTuples are JAX pytrees for free and
need no JAX import, so the same types serve NumPy and jitted code.
Units: metres, radians, seconds.
"""

from __future__ import annotations

from typing import Any, NamedTuple

Array = Any  # a NumPy or JAX array


class ArmState(NamedTuple):
    """What an action space may read to turn an action into an actuator target.

    q: (..., 7) measured joint positions [rad].
    qd: (..., 7) measured joint velocities [rad/s].
    ee_pos: (..., 3) measured tool-centre-point position in the robot base frame [m].
    ee_rot: (..., 3, 3) measured tool-frame rotation matrix in the base frame.
    prev_joint_target: (..., 7) the joint-position target sent last step [rad]
        (for velocity actuators: the position the last command was integrated to).
    prev_ee_pos: (..., 3) the Cartesian target position sent last step [m].
    prev_ee_rot: (..., 3, 3) the Cartesian target rotation sent last step.
    """

    q: Array
    qd: Array
    ee_pos: Array
    ee_rot: Array
    prev_joint_target: Array
    prev_ee_pos: Array
    prev_ee_rot: Array


class ArmCommand(NamedTuple):
    """An action space's output for the arm.

    target: (..., 7) joint target; positions [rad] for a position actuator, velocities
        [rad/s] for a velocity actuator (see ``ActionSpace.actuator``); for a torque
        actuator whatever the space's :meth:`~actionbench.core.ActionSpace.torque` reads
        from it at every physics step (its docstring says what).
    joint_target: (..., 7) the joint position the command aims at [rad] (equal to
        ``target`` for position actuators; ``q + target * ctrl_dt`` for velocity ones;
        torque spaces: the posture they hold or pull toward, see the space).
    ee_pos: (..., 3), ee_rot: (..., 3, 3) the Cartesian target (Cartesian spaces), or the
        measured pose passed through (joint spaces).
    ik_failed: (...,) bool, True where inverse kinematics had no valid solution and the
        last valid target was kept.
    """

    target: Array
    joint_target: Array
    ee_pos: Array
    ee_rot: Array
    ik_failed: Array


class DynamicsState(NamedTuple):
    """What a torque action space reads at every physics step (``ActionSpace.torque``):
    the arm's state and its rigid-body dynamics at that instant, from the backend's
    physics (MJX in the sim backend, MuJoCo C in the twin), in the robot base frame.

    q: (..., 7) joint positions [rad]; qd: (..., 7) joint velocities [rad/s].
    ee_pos: (..., 3) tool-centre-point position [m]; ee_rot: (..., 3, 3) its rotation.
    jac: (..., 6, 7) the tool-centre-point Jacobian over the arm joints: rows 0-2 linear
        velocity [m/s per rad/s], rows 3-5 angular velocity [rad/s per rad/s].
    mass: (..., 7, 7) the joint-space inertia of the arm [kg m^2] (joint armature included;
        the hand and fingers count as rigidly attached).
    bias: (..., 7) the joint torques a command must add to cancel the arm's Coriolis,
        centrifugal and gravity forces [N m], less the gravity the robot compensates on
        its own (MuJoCo: ``qfrc_bias - qfrc_gravcomp``; this project's Panda model has
        ``gravcomp=1`` on every link, as the real Panda's controller compensates gravity
        under torque control, so what is left is Coriolis and centrifugal).
    """

    q: Array
    qd: Array
    ee_pos: Array
    ee_rot: Array
    jac: Array
    mass: Array
    bias: Array


class GripperState(NamedTuple):
    """closed: (...,) bool latch of the hysteresis; width_target: (...,) finger target [m]."""

    closed: Array
    width_target: Array


#: the Panda's joint torque limits [N m] (87 N m joints 1-4, 12 N m joints 5-7)
PANDA_TAU_MAX: tuple[float, ...] = (87.0,) * 4 + (12.0,) * 3


class RobotSpec(NamedTuple):
    """Static facts about the robot an action space or safety layer needs."""

    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    qd_max: tuple[float, ...]
    ctrl_dt: float
    joint_margin: float = 0.01  # rad kept between any joint target and its limit
    #: joint torque limits [N m]; the Panda's (87 N m joints 1-4, 12 N m joints 5-7) unless given.
    #: Torque action spaces keep every torque they command within them.
    tau_max: tuple[float, ...] = PANDA_TAU_MAX
