"""The twin backend's parameters, apart from the backend (twin.py) and its robot (twin_io.py),
which both read them: a module of its own keeps their imports one way (twin -> twin_io ->
twin_params) and lets a config be validated without importing mujoco."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from actionbench.core import BackendParams
from actionbench.core.params import JointVector


class TwinParams(BackendParams):
    kind: Literal["twin"] = "twin"
    controller_hz: float = Field(1000.0, gt=0, description="Rate of the emulated joint controller [Hz].")
    command_latency_s: float = Field(0.004, ge=0, description="Delay from sending a command to the controller using it [s].")
    camera_latency_s: float = Field(0.033, ge=0, description="Age of the camera frame the policy sees [s].")
    joint_noise_std: float = Field(0.0001, ge=0, description="Std of the joint position reading noise [rad] (Panda encoders are far below 1e-4 rad; larger values go straight into measured-base targets and inflate jerk).")
    camera_width: int = Field(640, gt=0)
    camera_height: int = Field(480, gt=0)
    impedance_k: JointVector = Field((600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0), description="Emulated joint impedance stiffness [N m/rad] (libfranka example defaults; 7 values >= 0).")
    impedance_d: JointVector = Field((50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0), description="Emulated joint impedance damping [N m s/rad] (7 values >= 0).")
    velocity_kv: JointVector = Field((20.0, 20.0, 20.0, 20.0, 10.0, 10.0, 5.0), description="Emulated joint velocity controller gain [N m s/rad] (7 values >= 0).")
