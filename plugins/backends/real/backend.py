"""The real backend: a Franka Panda through franky, a RealSense wrist camera, a safety layer."""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import Field

from actionbench.core import Backend, BackendParams


class RealParams(BackendParams):
    kind: Literal["real"] = "real"
    robot_ip: str = Field("172.16.0.2", description="FCI address of the robot (the lab's own network).")
    camera_serial: Optional[str] = Field(None, description="RealSense serial (default: the first camera).")
    dry_run: bool = Field(False, description="Run camera and policy but send nothing to the robot.")
    speed_factor: float = Field(0.5, gt=0, le=1, description="Reduced-speed mode: scales velocity caps and franky's dynamics factor.")
    watchdog_s: float = Field(0.1, gt=0, description="Stop the arm when no command arrived for this long [s].")


#: why torque action spaces do not run on the robot (docs/real-robot.md, "Torque action spaces")
TORQUE_REFUSAL = (
    "the real backend does not send torque commands: a torque command bypasses libfranka's motion generator, and "
    "the motion generator's targets are what the safety layer checks (joint position, velocity, acceleration and "
    "jerk limits, workspace, watchdog), so nothing of it would guard the arm. franky 2 has torque motions "
    "(SimpleTorqueMotion, impedance motions), but they run franky's law or hold a torque sent at the policy's "
    "25 Hz, not this space's controller recomputed at 1 kHz (docs/real-robot.md, 'Torque action spaces'). "
    "Evaluate it on the twin (evaluation.backend kind = \"twin\")")


def refuse_torque_space(env_spec) -> None:
    """Raise a clear error if ``env_spec``'s action space drives a torque actuator."""
    space = env_spec.action_space
    if getattr(space, "actuator", None) == "torque":
        from actionbench.core.errors import ActionbenchError

        raise ActionbenchError(f"action space {space.name!r} drives a torque actuator; {TORQUE_REFUSAL}")


class RealBackend(Backend):
    name = "real"
    Params = RealParams

    def run_episodes(self, env_spec, policy, episodes, on_episode):
        refuse_torque_space(env_spec)  # before anything connects to the robot or camera
        from ..episode_loop import run_protocol_episodes
        from .franky_io import FrankyRobotIO
        from .operator import Operator
        from .safety import SafetyLayer

        operator = Operator()
        # the operator's abort key also reaches the safety layer, so an abort stops the arm
        # at once rather than at the loop's next control step
        io = SafetyLayer(FrankyRobotIO(self.params, env_spec), abort=operator.abort_key.event, dry_run=self.params.dry_run,
                         speed_factor=self.params.speed_factor, watchdog_s=self.params.watchdog_s)
        try:
            run_protocol_episodes(env_spec, io, policy, episodes, on_episode, backend=self.name, operator=operator)
        finally:
            io.close()
