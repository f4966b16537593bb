"""The twin backend: a MuJoCo C stand-in of the real robot (see twin_io.py; its parameters:
twin_params.py, importable from here as ``TwinParams``)."""

from __future__ import annotations

from actionbench.core import Backend

from .twin_params import TwinParams


class TwinBackend(Backend):
    name = "twin"
    Params = TwinParams
    #: trials may run side by side in worker processes (``reproduce/eval --jobs``): each is
    #: a simulation of its own, reset per trial
    parallel_trials = True

    def __init__(self, params):
        super().__init__(params)
        self._keep = False
        self._robots: dict = {}

    def keep_robot(self, keep: bool = True) -> None:
        """Keep one robot per env spec across ``run_episodes`` calls (a worker running one
        trial per call); ``False`` closes them. Every trial starts with ``reset_scene``, so
        a kept robot gives the records a fresh one does."""
        self._keep = bool(keep)
        if not keep:
            for io in self._robots.values():
                io.close()
            self._robots.clear()

    def run_episodes(self, env_spec, policy, episodes, on_episode):
        from .episode_loop import run_protocol_episodes
        from .twin_io import TwinRobotIO

        io = self._robots.get(id(env_spec)) if self._keep else None
        if io is None:
            io = TwinRobotIO(env_spec, self.params)
            if self._keep:
                self._robots[id(env_spec)] = io
        try:
            run_protocol_episodes(env_spec, io, policy, episodes, on_episode, backend=self.name)
        finally:
            if not self._keep:
                io.close()
