"""The paper's scripted pick baseline ("Pick Script" row): approach, descend, grasp, lift."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from actionbench.core import Policy, PolicyParams


class ScriptedPickParams(PolicyParams):
    kind: Literal["scripted_pick"] = "scripted_pick"
    hover_height: float = Field(0.30, gt=0, description="Height above the cube for localization [m].")
    grasp_height: float = Field(
        0.045,
        gt=0,
        description="TCP height at which to grasp [m]. The reference robot used 0.065 in its own EE frame; in this "
        "project's Panda the TCP is at the pad centres, so 0.045 puts the pads on the cuboid's upper half and a lift to "
        "lift_height brings the cuboid centre above the 0.17 m success height.",
    )
    lift_height: float = Field(0.2, gt=0, description="TCP height to lift to [m].")


class ScriptedPick(Policy):
    name = "scripted_pick"
    Params = ScriptedPickParams

    def act(self, obs, privileged):  # filled in by scripted_pick_impl
        from .scripted_pick_impl import scripted_action

        return scripted_action(self, obs, privileged)

    def reset(self, episode):
        from .scripted_pick_impl import reset_state

        reset_state(self, episode)
