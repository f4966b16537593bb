"""The ActionSpace interface: a policy action in [-1, 1]^7 -> an actuator target."""

from __future__ import annotations

import abc
from typing import ClassVar, Literal

from pydantic import Field

from .params import PluginParams
from .types import Array, ArmCommand, ArmState, RobotSpec

ActuatorKind = Literal["position", "velocity"]


class ActionSpaceParams(PluginParams):
    scale: float = Field(gt=0, description="Multiplier c applied to the raw action (paper Table: action scaling).")


class ActionSpace(abc.ABC):
    """Maps the 7 arm components of a policy action to a joint target.

    Subclasses set ``name`` (the registry key), ``Params`` (a pydantic model whose
    ``kind`` literal equals ``name``), ``actuator`` (``"position"`` drives the PD position
    actuator, ``"velocity"`` the P velocity actuator) and implement :meth:`command`.

    ``command`` must be pure and written against the array API: it is traced by
    ``jax.jit``/``jax.vmap`` in the sim backend and called on NumPy arrays by the twin and
    real backends. No Python branching on array values, no in-place writes.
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
        """action: (..., 7) in [-1, 1] (already cleaned of NaN by the env); state: see ArmState."""

    def unit_action_meaning(self) -> dict[str, str]:
        """What a unit action does physically, for ``report tab-action-scaling``."""
        return {group: f"{self.params.scale:g} {unit}" for group, unit in self.units.items()}
