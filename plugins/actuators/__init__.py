"""Built-in actuators: PD position and P velocity joint actuators (reference gains), and a
torque (motor) actuator for the torque action spaces."""

from __future__ import annotations

from typing import Literal
from xml.etree import ElementTree as ET

from pydantic import Field

from actionbench.core import Actuator, ActuatorParams, hookimpl
from actionbench.core.params import JointVector
from actionbench.core.types import PANDA_TAU_MAX

KP = (1000.0, 1000.0, 750.0, 750.0, 300.0, 300.0, 300.0)
KV = (20.0, 20.0, 4.0, 4.0, 2.0, 2.0, 2.0)


class PDPositionParams(ActuatorParams):
    kind: Literal["pd_position"] = "pd_position"
    kp: JointVector = Field(KP, description="Stiffness per joint [N m/rad] (7 values >= 0).")
    kv: JointVector = Field(KV, description="Damping per joint [N m s/rad] (7 values >= 0).")
    force_limit: JointVector = Field((100.0,) * 4 + (12.0,) * 3, description="Torque limit per joint [N m] (7 values >= 0).")


class PDPosition(Actuator):
    """tau = Kp (q' - q) - Kv qdot with ctrl q' in the joint range (MuJoCo ``general``)."""

    name = "pd_position"
    kind = "position"
    Params = PDPositionParams

    def elements(self, joints, q_min, q_max, qd_max):
        p = self.params
        out = []
        for i, j in enumerate(joints):
            out.append(ET.Element("general", {
                "name": f"actuator{i + 1}", "joint": j, "gainprm": f"{p.kp[i]:g}",
                "biasprm": f"0 {-p.kp[i]:g} {-p.kv[i]:g}", "biastype": "affine",
                "ctrlrange": f"{q_min[i]:g} {q_max[i]:g}", "forcerange": f"{-p.force_limit[i]:g} {p.force_limit[i]:g}",
            }))
        return out


class PVelocityParams(ActuatorParams):
    kind: Literal["p_velocity"] = "p_velocity"
    kv: JointVector = Field(KV, description="Velocity gain per joint [N m s/rad] (7 values >= 0).")
    force_limit: JointVector = Field(PANDA_TAU_MAX, description="Torque limit per joint [N m] (7 values >= 0).")


class PVelocity(Actuator):
    """tau = Kv (qdot' - qdot) with ctrl qdot' within the joint velocity limits."""

    name = "p_velocity"
    kind = "velocity"
    Params = PVelocityParams

    def elements(self, joints, q_min, q_max, qd_max):
        p = self.params
        return [
            ET.Element("general", {
                "name": f"actuator{i + 1}", "joint": j, "gainprm": f"{p.kv[i]:g}", "biasprm": f"0 0 {-p.kv[i]:g}",
                "biastype": "affine", "ctrlrange": f"{-qd_max[i]:g} {qd_max[i]:g}",
                "forcerange": f"{-p.force_limit[i]:g} {p.force_limit[i]:g}",
            })
            for i, j in enumerate(joints)
        ]


class MotorTorqueParams(ActuatorParams):
    kind: Literal["motor_torque"] = "motor_torque"
    # the Panda's limits (the reference's unused torque actuators have the same forcerange)
    force_limit: JointVector = Field(PANDA_TAU_MAX, description="Torque limit per joint [N m] (7 values >= 0); ctrl and force are clipped to it.")


class MotorTorque(Actuator):
    """tau = ctrl [N m] (MuJoCo ``motor``, gear 1): the backend writes the torque action
    space's torque into ctrl at every physics step. No gain of its own, so nothing is
    hidden between the space's torque and the joint; ``actuator_gains`` domain
    randomization scales its unit gain like the other actuators' (a torque-constant error)."""

    name = "motor_torque"
    kind = "torque"
    Params = MotorTorqueParams

    def elements(self, joints, q_min, q_max, qd_max):
        p = self.params
        return [
            ET.Element("motor", {
                "name": f"actuator{i + 1}", "joint": j, "gear": "1",
                "ctrlrange": f"{-p.force_limit[i]:g} {p.force_limit[i]:g}",
                "forcerange": f"{-p.force_limit[i]:g} {p.force_limit[i]:g}",
            })
            for i, j in enumerate(joints)
        ]


def gripper_element() -> ET.Element:
    """The reference gripper: position-like ``general`` actuator on finger_joint1 (ctrl 0..0.04 m)."""
    return ET.Element("general", {
        "name": "gripper", "joint": "finger_joint1", "gainprm": "350", "biasprm": "0 -350 -10",
        "biastype": "affine", "ctrlrange": "0 0.04", "forcerange": "-200 200",
    })


@hookimpl
def register_actuators(register):
    register(PDPosition)
    register(PVelocity)
    register(MotorTorque)
