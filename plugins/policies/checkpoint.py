"""A trained PPO policy loaded from a checkpoint (shipped or from a training run)."""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import Field

from actionbench.core import Policy, PolicyParams


class CheckpointParams(PolicyParams):
    kind: Literal["checkpoint"] = "checkpoint"
    path: Optional[str] = Field(None, description="Checkpoint file or folder (default: the shipped policy).")
    deterministic: bool = True


class CheckpointPolicy(Policy):
    name = "checkpoint"
    Params = CheckpointParams

    def __init__(self, params, *, task, action_space):
        super().__init__(params, task=task, action_space=action_space)
        from actionbench.core.errors import ActionbenchError
        from actionbench.plugins.training.checkpoints import load_inference_fn, shipped_policy_path

        path = params.path or shipped_policy_path(task.name, action_space.name)
        try:
            self._fn = load_inference_fn(path, deterministic=params.deterministic)
        except (FileNotFoundError, ValueError) as exc:
            raise ActionbenchError(f"policy checkpoint {path}: {exc}") from None
        self.meta = getattr(self._fn, "meta", {})

    def act(self, obs, privileged):
        return self._fn(obs)

    def act_batch(self, obs):
        """(N, A) actions for N observations at once (one jitted call; the sim backend)."""
        return self._fn.batch(obs)
