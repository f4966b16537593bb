"""The paper's four action spaces, and two torque spaces beyond the paper, registered as
plugins like any third-party one."""

from actionbench.core import hookimpl

from .cartesian import EEPoseIncrement, EEPoseVelocity
from .joint import JointPositionIncrement, JointVelocity
from .torque import EEPoseOSC, JointTorque


@hookimpl
def register_action_spaces(register):
    for cls in (EEPoseIncrement, EEPoseVelocity, JointPositionIncrement, JointVelocity, EEPoseOSC, JointTorque):
        register(cls)
