"""Where results live and what their tables hold.

Layout (one tree per results root; many machines can write disjoint runs into copies
of it and the copies merge by plain file copy)::

    <root>/<experiment-id>/train/<action_space>/seed<k>/   metrics.csv, manifest.json,
                                                           checkpoints/, events.*, DONE
    <root>/<experiment-id>/eval/<backend>/<policy>/        episodes.csv, manifest.json, DONE
    <root>/<experiment-id>/report/                         tables (md, tex, csv), figures (png, pdf)

``<policy>`` is ``<action_space>-seed<k>`` for a trained policy and the policy plugin's
name (e.g. ``scripted_pick``) otherwise. ``DONE`` is written last, atomically: a folder
without it is unfinished and is resumed, never reported.
"""

from __future__ import annotations

from pathlib import Path

#: columns of episodes.csv, in order; units in the names.
EPISODE_COLUMNS: tuple[str, ...] = (
    "experiment", "task", "backend", "policy", "action_space", "seed", "episode",
    "start_x", "start_y", "start_yaw",
    "success", "time_to_success_s", "duration_s", "steps", "termination",
    "floor_collision_steps", "cube_collision_steps", "self_collision_steps", "robot_collisions",
    "jerk_mean", "jerk_max", "pushed_distance_m", "pushed_distance_proxy_m", "net_displacement_m",
    "failed_grasps", "ik_failures", "nan_actions", "return",
)

#: episode columns added after episode tables existed: a table without one still reads (the
#: column as NaN, "not measured"), so results written by an older actionbench stay readable.
#: ``net_displacement_m`` (since 2026-12-13): the cuboid's planar distance from its start to
#: where the episode ends, beside ``pushed_distance_m``, its path length, which shaking fills.
LATER_EPISODE_COLUMNS: tuple[str, ...] = ("net_displacement_m",)

#: columns of a training run's metrics.csv (one row per deterministic evaluation).
METRIC_COLUMNS: tuple[str, ...] = (
    "step", "wall_s", "sps",
    "eval/episode_reward", "eval/episode_success", "eval/episode_length",
    "eval/floor_collision", "eval/cube_collision", "eval/jerk_per_step", "eval/pushed_distance",
    "eval/ik_failures",
)

TERMINATIONS = ("success", "timeout", "workspace", "failed_grasps", "out_of_bounds", "abort")


def train_dir(root: Path, experiment: str, action_space: str, seed: int) -> Path:
    return Path(root) / experiment / "train" / action_space / f"seed{seed}"


def eval_dir(root: Path, experiment: str, backend: str, policy: str) -> Path:
    return Path(root) / experiment / "eval" / backend / policy


def report_dir(root: Path, experiment: str) -> Path:
    return Path(root) / experiment / "report"


def trained_policy_name(action_space: str, seed: int) -> str:
    return f"{action_space}-seed{seed}"


def is_done(folder: Path) -> bool:
    return (Path(folder) / "DONE").exists()
