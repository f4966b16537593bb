"""The Franka Emika Panda of every backend: joint limits, kinematics, MJCF.

For plugin authors, the robot facts an action space is built with, without building an
env: :data:`ROBOT_SPEC` (the control period of the paper's configs, 0.04 s) and
:func:`panda_robot_spec` (another ``robot.ctrl_dt``). The backends pass the same values to
``ActionSpace(params, robot)`` (``plugins/backends/env_spec.py``), so a space built here
behaves as in training::

    from actionbench.tasks.panda import ROBOT_SPEC
    space = MySpace(MySpace.Params(), ROBOT_SPEC)
"""

from __future__ import annotations

from actionbench.core.types import RobotSpec

from .kinematics import Q_MAX, Q_MIN, QD_MAX


def panda_robot_spec(ctrl_dt: float = 0.04) -> RobotSpec:
    """The Panda's :class:`~actionbench.core.RobotSpec`: joint position limits ``q_min``/``q_max``
    [rad], velocity limits ``qd_max`` [rad/s], ``ctrl_dt`` [s] (a config's ``robot.ctrl_dt``)
    and ``joint_margin`` (0.01 rad kept between any joint target and its limit)."""
    return RobotSpec(tuple(Q_MIN), tuple(Q_MAX), tuple(QD_MAX), float(ctrl_dt))


#: the Panda at the paper's 25 Hz control (``robot.ctrl_dt = 0.04``)
ROBOT_SPEC: RobotSpec = panda_robot_spec()

__all__ = ["ROBOT_SPEC", "panda_robot_spec", "Q_MIN", "Q_MAX", "QD_MAX"]
