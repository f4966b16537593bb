"""The Actuator interface: emits MJCF actuator elements from gains.

Switching actuator never needs hand-edited XML: the scene builder asks the actuator for
its ``<actuator>`` children and splices them in.
"""

from __future__ import annotations

import abc
from typing import ClassVar
from xml.etree import ElementTree as ET

from .params import PluginParams


class ActuatorParams(PluginParams):
    pass


class Actuator(abc.ABC):
    """A joint-level controller realised as MuJoCo actuators.

    ``kind`` is ``"position"`` (PD: tau = Kp (q' - q) - Kv qdot, ctrl q' in rad),
    ``"velocity"`` (P: tau = Kv (qdot' - qdot), ctrl qdot' in rad/s) or ``"torque"``
    (a motor: tau = ctrl, in N m, written by the backend at every physics step from
    ``ActionSpace.torque``), matching ``ActionSpace.actuator``. ``elements`` returns one element per arm joint, in joint
    order, named ``actuator1``..``actuator7``.
    """

    name: ClassVar[str]
    kind: ClassVar[str]
    Params: ClassVar[type[ActuatorParams]]

    def __init__(self, params: ActuatorParams):
        self.params = params

    @abc.abstractmethod
    def elements(self, joints: list[str], q_min: list[float], q_max: list[float], qd_max: list[float]) -> list[ET.Element]:
        """MJCF ``<general>``/``<position>``/``<velocity>``/``<motor>`` elements for these joints."""

    def gain_summary(self) -> dict[str, list[float]]:
        return {k: list(v) for k, v in self.params.model_dump().items() if isinstance(v, (list, tuple))}
