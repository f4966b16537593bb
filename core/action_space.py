"""The ActionSpace interface: a policy action in [-1, 1]^7 -> an actuator target.

Position and velocity spaces are evaluated once per control step and their target is
held by the actuator over the physics steps between. A torque space is evaluated in two
stages, as a torque controller runs on a robot: :meth:`ActionSpace.command` once per
control step turns the action into a goal, and :meth:`ActionSpace.torque` turns that goal
into joint torques at every physics step, from the arm's dynamics at that instant
(:class:`~actionbench.core.types.DynamicsState`), which the backend extracts from its physics.
"""

from __future__ import annotations

import abc
from typing import ClassVar, Literal

from pydantic import Field

from .params import PluginParams
from .types import Array, ArmCommand, ArmState, DynamicsState, RobotSpec

ActuatorKind = Literal["position", "velocity", "torque"]


class ActionSpaceParams(PluginParams):
    scale: float = Field(gt=0, description="Multiplier c applied to the raw action (paper Table: action scaling).")


class ActionSpace(abc.ABC):
    """Maps the 7 arm components of a policy action to a joint target.

    Subclasses set ``name`` (the registry key), ``Params`` (a pydantic model whose
    ``kind`` literal equals ``name``), ``actuator`` (``"position"`` drives the PD position
    actuator, ``"velocity"`` the P velocity actuator, ``"torque"`` the torque (motor)
    actuator) and implement :meth:`command`; a torque space implements :meth:`torque` too.

    ``command`` and ``torque`` must be pure and written against the array API: they are
    traced by ``jax.jit``/``jax.vmap`` in the sim backend and called on NumPy arrays by the
    twin and real backends. No Python branching on array values, no in-place writes.
    """

    name: ClassVar[str]
    Params: ClassVar[type[ActionSpaceParams]]
    actuator: ClassVar[ActuatorKind]
    #: unit of one action component times scale, per component group, for the fairness
    #: report: e.g. {"joint": "rad/step"}.
    units: ClassVar[dict[str, str]] = {}

    arm_dim: ClassVar[int] = 7
    #: True for a space whose action *is* the target (an absolute joint or Cartesian pose
    #: mapped from [-1, 1]), False for increments and velocities (the paper's four). The
    #: contract tests demand "a zero action holds still" only of spaces that are not absolute
    #: (``tests/test_plugin_contract.py``, docs/writing-a-plugin.md).
    absolute: ClassVar[bool] = False

    def __init__(self, params: ActionSpaceParams, robot: RobotSpec):
        self.params = params
        self.robot = robot

    @abc.abstractmethod
    def command(self, action: Array, state: ArmState) -> ArmCommand:
        """action: (..., 7) in [-1, 1] (already cleaned of NaN by the env); state: see ArmState.

        Torque spaces: the goal :meth:`torque` tracks until the next control step."""

    def torque(self, goal: ArmCommand, dyn: DynamicsState) -> Array:
        """Torque spaces: the joint torques (..., 7) [N m] the torque actuator applies for one
        physics step, from ``goal`` (this space's :meth:`command` of the current control
        step) and the arm's dynamics now. Called at every physics step (sim: every
        ``robot.sim_dt``; twin: at the robot controller's 1 kHz). Every torque must be finite
        and within ``robot.tau_max``."""
        raise NotImplementedError(f"action space {self.name!r} drives a {self.actuator} actuator; only torque spaces compute torques")

    def unit_action_meaning(self) -> dict[str, str]:
        """What a unit action does physically, for ``report tab-action-scaling``."""
        return {group: f"{self.params.scale:g} {unit}" for group, unit in self.units.items()}
