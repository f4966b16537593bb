"""Row labels (names and symbols of the action spaces) and how each metric is shown and compared."""

from __future__ import annotations

from dataclasses import dataclass


from . import stats as S

# -- labels ---------------------------------------------------------------------------

ROW_NAMES = {
    "ee_pose_increment": "Pose inc.",
    "ee_pose_velocity": "Pose vel.",
    "joint_position_increment": "Joint pos. inc.",
    "joint_velocity": "Joint vel.",
    "scripted_pick": "Pick script",
    "ee_pose_osc": "Pose inc. OSC",
    "joint_torque": "Joint torque",
}
SYMBOL_TEXT = {"dx": "δx", "xdot": "ẋ", "dq": "δq", "v": "v", "osc": "δx→τ", "tau": "τ"}
SYMBOL_LATEX = {"dx": r"$\delta \mathbf{x}$", "xdot": r"$\dot{\mathbf{x}}$", "dq": r"$\delta \mathbf{q}$", "v": r"$\mathbf{v}$",
                "osc": r"$\delta \mathbf{x} \rightarrow \boldsymbol{\tau}$", "tau": r"$\boldsymbol{\tau}$"}
#: the paper's four action spaces; a row of any other registered action space is marked
#: "beyond the paper" (BEYOND) in every table and figure
PAPER_SPACES = ("ee_pose_increment", "ee_pose_velocity", "joint_position_increment", "joint_velocity")
BEYOND = "beyond the paper"


def beyond_paper(name: str) -> bool:
    """True for a registered action space that is not one of the paper's four."""
    from actionbench.core.registry import get_registry

    return name not in PAPER_SPACES and name in get_registry().entries["action_space"]


def _symbol(name: str) -> str | None:
    from actionbench.core.registry import get_registry

    reg = get_registry()
    if name in reg.entries["action_space"]:
        return getattr(reg.get("action_space", name), "symbol", None)
    return None


def row_label(name: str, latex: bool = False) -> str:
    sym = _symbol(name)
    base = ROW_NAMES.get(name, name)
    mark = f", {BEYOND}" if beyond_paper(name) else ""
    if sym is None:
        return (base if not latex else base.replace("_", r"\_")) + mark
    if latex:
        return f"{base} ({SYMBOL_LATEX.get(sym, sym)}){mark}"
    return f"{base} ({SYMBOL_TEXT.get(sym, sym)}){mark}"


def short_label(name: str) -> str:
    sym = _symbol(name)
    text = SYMBOL_TEXT.get(sym, sym) if sym else ROW_NAMES.get(name, name)
    return f"{text} (beyond)" if beyond_paper(name) else text


@dataclass(frozen=True)
class MetricSpec:
    header: str
    statistic: str = S.MEDIAN_IQR
    digits: int = 2
    scale: float = 1.0
    higher_is_better: bool = False
    successful_only: bool = False  # computed over the successful trials only


#: how each episodes.csv column is reported (the paper's statistic per metric)
METRICS: dict[str, MetricSpec] = {
    "success": MetricSpec("Success (%)", S.MEAN_BINOMIAL, 2, 100.0, True),
    "time_to_success_s": MetricSpec("Time (s)", S.MEDIAN_IQR, 2, successful_only=True),
    "cube_collision_steps": MetricSpec("Collision (steps)", S.MEDIAN_IQR, 1),
    "floor_collision_steps": MetricSpec("Floor collision (steps)", S.MEDIAN_IQR, 1),
    "self_collision_steps": MetricSpec("Self collision (steps)", S.MEDIAN_IQR, 1),
    "robot_collisions": MetricSpec("Robot collisions", S.MEDIAN_IQR, 1),
    "jerk_mean": MetricSpec("Jerk (rad/s³)", S.MEDIAN_IQR, 2),
    "jerk_max": MetricSpec("Max jerk (rad/s³)", S.MEDIAN_IQR, 2),
    "pushed_distance_m": MetricSpec("Distance (m)", S.MEDIAN_IQR, 3, higher_is_better=True),
    "pushed_distance_proxy_m": MetricSpec("Distance, EE proxy (m)", S.MEDIAN_IQR, 3, higher_is_better=True),
    "net_displacement_m": MetricSpec("Net displacement (m)", S.MEDIAN_IQR, 3, higher_is_better=True),
    "failed_grasps": MetricSpec("Failed grasps", S.MEDIAN_IQR, 1),
    "ik_failures": MetricSpec("IK failures", S.MEDIAN_IQR, 1),
    "nan_actions": MetricSpec("NaN actions", S.MEDIAN_IQR, 1),
    "duration_s": MetricSpec("Duration (s)", S.MEDIAN_IQR, 2),
    "steps": MetricSpec("Steps", S.MEDIAN_IQR, 0),
    "return": MetricSpec("Return", S.MEDIAN_IQR, 2, higher_is_better=True),
}


def metric_spec(name: str) -> MetricSpec:
    return METRICS.get(name, MetricSpec(name, S.MEDIAN_IQR, 3))


#: learning-curve metrics of metrics.csv
CURVES = {
    "eval/episode_reward": ("episodic return", "return"),
    "eval/episode_success": ("success rate", "success rate"),
    "eval/episode_length": ("episode length", "steps"),
    "eval/floor_collision": ("floor collisions", "floor-collision steps / episode"),
    "eval/jerk_per_step": ("jerk per step", "jerk per step (rad/s³)"),
    "eval/pushed_distance": ("pushed distance", "cuboid moved / episode (m)"),
}
