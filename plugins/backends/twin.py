"""The twin backend: a MuJoCo C stand-in of the real robot (see twin_io.py; its parameters:
twin_params.py, importable from here as ``TwinParams``)."""

from __future__ import annotations

from actionbench.core import Backend

from .twin_params import TwinParams


class TwinBackend(Backend):
    name = "twin"
    Params = TwinParams

    def run_episodes(self, env_spec, policy, episodes, on_episode):
        from .episode_loop import run_protocol_episodes
        from .twin_io import TwinRobotIO

        io = TwinRobotIO(env_spec, self.params)
        try:
            run_protocol_episodes(env_spec, io, policy, episodes, on_episode, backend=self.name)
        finally:
            io.close()
