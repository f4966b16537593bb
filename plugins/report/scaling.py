"""``table`` experiments (tab-action-scaling): the action scales of every source config and
what a unit action means physically in sim and on the real robot (needs no results)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


from . import stats as S
from .tables import Cell, Column, Table, write_table, to_markdown
from .labels import row_label
from .context import Report
from .curves import _load_source

# -- table: action scaling and what a unit action means -------------------------------


def _task_short(task_kind: str) -> str:
    return task_kind.removeprefix("Panda").removesuffix("Cuboid").lower() or task_kind.lower()


def scale_settings(cfg) -> list[tuple[str, Any, str]]:
    """(column key e.g. 'pick_real', source cfg, 'sim' | 'real') for each source config."""
    out = []
    for src in cfg.sources:
        scfg, _ = _load_source(src)
        setting = "real" if scfg.kind == "evaluation" else "sim"
        out.append((f"{_task_short(scfg.task.kind)}_{setting}", scfg, setting))
    if not out:  # a table without sources: the config's own action spaces (sim)
        out.append((f"{_task_short(cfg.task.kind)}_sim", cfg, "sim"))
    return out


def space_params(scfg, space: str, setting: str):
    """The action-space params a setting runs with: the config's, with the evaluation's
    action scale where it sets one."""
    params = next(a for a in scfg.action_spaces if a.kind == space)
    if setting == "real" and scfg.evaluation is not None and space in scfg.evaluation.action_scales:
        params = params.model_copy(update={"scale": scfg.evaluation.action_scales[space]})
    return params


_GROUP_SCALE = {"rotation": "rot_scale", "q7": "q7_scale"}


def unit_meaning(space: str, params, ctrl_dt: float) -> dict[str, Any]:
    """What a unit action (one component at 1) means physically, per component group.

    Returns {"groups": [(group, value, unit, per_step_or_per_s_text)], "ee_step_m": float,
    "ee_note": str, "plugin": str}. Rates are per control step (ctrl_dt) and per second.
    ``ee_step_m``: translation of the end effector per step from one unit component, the
    number that makes the spaces comparable (joint spaces: the largest over the 7 joints
    at the reference home pose, from forward kinematics; commanded, not achieved).
    """
    from actionbench.core import RobotSpec
    from actionbench.core.registry import get_registry
    from actionbench.tasks.panda import kinematics as kin

    cls = get_registry().get("action_space", space)
    robot = RobotSpec(tuple(kin.Q_MIN), tuple(kin.Q_MAX), tuple(kin.QD_MAX), ctrl_dt)
    plugin_text = "; ".join(f"{g}: {v}" for g, v in cls(params, robot).unit_action_meaning().items())
    groups = []
    joint_step = None
    ee_step = math.nan
    for group, unit in cls.units.items():
        s = getattr(params, _GROUP_SCALE.get(group, "scale"), None) or params.scale
        u = unit.split()[0]
        if u.endswith("/step"):
            base = u.removesuffix("/step")
            other = f"{S.fmt(s / ctrl_dt, 4).rstrip('0').rstrip('.')} {base}/s"
            per_step = s
        elif u.endswith("/s"):
            base = u.removesuffix("/s")
            other = f"{S.fmt(s * ctrl_dt, 5).rstrip('0').rstrip('.')} {base}/step"
            per_step = s * ctrl_dt
        else:
            base, other, per_step = u, "", s
        extra = ""
        if group == "rotation" and hasattr(params, "max_rot_step"):
            extra = f" (step capped at {params.max_rot_step:g} rad)"
        groups.append((group, s, unit.split()[0] + extra, other))
        if group == "joint" and base == "rad":
            joint_step = per_step
        if group == "translation" and base == "m":
            ee_step = per_step
    note = "per Cartesian axis"
    if cls.actuator == "torque" and "translation" not in cls.units:
        ee_step, note = _torque_ee_step(space, params, robot)
    elif joint_step is not None:
        from actionbench.tasks.scene import LOW_HOME

        q0 = np.asarray(LOW_HOME, dtype=float)
        p0 = kin.forward_kinematics(q0)[0]
        disp = []
        for i in range(7):
            q = q0.copy()
            q[i] += joint_step
            disp.append(float(np.linalg.norm(kin.forward_kinematics(q)[0] - p0)))
        j = int(np.argmax(disp))
        ee_step = disp[j]
        note = f"largest over joints (joint {j + 1}) at the home pose"
    return {"groups": groups, "ee_step_m": ee_step, "ee_note": note, "plugin": plugin_text, "actuator": cls.actuator}


def _torque_ee_step(space: str, params, robot) -> tuple[float, str]:
    """A joint-torque space's end-effector figure: from rest at the reference home pose, the
    largest over the 7 joints of the EE translation in one control step under a unit
    action on that joint alone, 1/2 |J M^-1 tau| ctrl_dt^2 (the arm's inertia and TCP
    Jacobian from MuJoCo C on this project's Panda; no damping, friction or contact)."""
    import mujoco

    from actionbench.core import ArmState
    from actionbench.core.registry import get_registry
    from actionbench.plugins.backends.twin_io import mujoco_arm_dynamics
    from actionbench.tasks.panda.kinematics import forward_kinematics
    from actionbench.tasks.scene import LOW_HOME

    spec = _panda_spec()
    m, ids = spec.mj_model, spec.ids
    d = mujoco.MjData(m)
    q0 = np.asarray(LOW_HOME, dtype=float)
    d.qpos[ids["qpos_arm"]] = q0
    mujoco.mj_forward(m, d)
    dyn = mujoco_arm_dynamics(m, d, ids["qpos_arm"], ids["qvel_arm"], int(ids["tcp_site"]))
    space_obj = get_registry().get("action_space", space)(params, robot)
    pos, rot = forward_kinematics(q0)
    state = ArmState(q0, np.zeros(7), pos, rot, q0, pos, rot)
    disp = []
    for i in range(7):
        a = np.zeros(7)
        a[i] = 1.0
        tau = np.asarray(space_obj.command(a, state).target, dtype=float)  # the policy's torque (bias 0 at rest)
        disp.append(0.5 * float(np.linalg.norm(dyn.jac[:3] @ np.linalg.solve(dyn.mass, tau))) * robot.ctrl_dt ** 2)
    j = int(np.argmax(disp))
    return disp[j], (f"from rest in one step, 0.5 |J M^-1 tau| ctrl_dt², largest over joints (joint {j + 1}) at the home pose "
                     "(MuJoCo inertia; no damping)")


_PANDA_SPEC: list = []


def _panda_spec():
    """This project's Panda scene (the pick task's env spec, its own actuators irrelevant here), built once."""
    if not _PANDA_SPEC:
        from actionbench.core.experiments import load_experiment
        from actionbench.plugins.backends.env_spec import make_env_spec

        cfg, _ = load_experiment("fig-pick-sim")
        _PANDA_SPEC.append(make_env_spec(cfg, "joint_position_increment"))
    return _PANDA_SPEC[0]


def _unit_row(space: str, k: str, scfg, setting: str, title: str) -> dict[str, Any]:
    """One row of the units tables: what a unit action of ``space`` means in setting ``k``."""
    params = space_params(scfg, space, setting)
    dt = scfg.robot.ctrl_dt
    mu = unit_meaning(space, params, dt)
    parts = []
    if mu["actuator"] == "torque":  # the space says what its unit action is (N m, gains): its own words
        parts.append(mu["plugin"])
    else:
        for group, s, unit, other in mu["groups"]:
            parts.append(f"{group}: {s:g} {unit}" + (f" = {other}" if other else ""))
    if space == "ee_pose_velocity":
        parts.append("sent as joint velocity (q' − q)/ctrl_dt")
    if setting == "real" and scfg.evaluation is not None and space in scfg.evaluation.ee_x_min:
        parts.append(f"EE x ≥ {scfg.evaluation.ee_x_min[space]:g} m")
    ee = mu["ee_step_m"]
    return {"key": space, "setting_key": k, "row": Cell(row_label(space), latex=row_label(space, latex=True)), "setting": title,
            "scale": Cell(f"{params.scale:g}", {"value": params.scale}), "actuator": mu["actuator"],
            "meaning": "; ".join(parts), "ee_step": Cell(S.fmt(ee, 4), {"value": ee}),
            "ee_speed": Cell(S.fmt(ee / dt, 3), {"value": ee / dt}), "ee_note": mu["ee_note"]}


def build_scaling(rep: Report) -> None:
    cfg = rep.cfg
    settings = scale_settings(cfg)
    spaces = [a.kind for a in cfg.action_spaces]
    for _, scfg, _ in settings:
        for s in (a.kind for a in scfg.action_spaces):
            if s not in spaces:
                spaces.append(s)
    keys = [k for k, _, _ in settings]
    title_of = lambda k: k.replace("_", " ").title()  # noqa: E731 - "pick_real" -> "Pick Real"

    # 1. the scales, paper beside config
    cols = [Column("key", "key", csv_only=True), Column("row", "Action", align="l")]
    for k in keys:
        cols += [Column(f"{k}_paper", f"{title_of(k)} paper", numbers=("value",)), Column(k, f"{title_of(k)} config", numbers=("value",))]
    cols.append(Column("match", "Match", align="l"))
    rows = []
    mismatches = []
    for space in spaces:
        row: dict[str, Any] = {"key": space, "row": Cell(row_label(space), latex=row_label(space, latex=True))}
        ok = True
        for k, scfg, setting in settings:
            if space not in [a.kind for a in scfg.action_spaces]:
                row[k] = Cell("–", {"value": math.nan})
            else:
                v = space_params(scfg, space, setting).scale
                row[k] = Cell(f"{v:g}", {"value": v})
            raw = cfg.reported.get(space, {}).get(k)
            pv = S.parse_reported(raw)[0] if raw is not None else math.nan
            row[f"{k}_paper"] = Cell("–" if raw is None else f"{pv:g}", {"value": pv})
            cv = row[k].numbers["value"]
            if not math.isnan(pv) and not (not math.isnan(cv) and abs(pv - cv) <= 1e-9):
                ok = False
                mismatches.append(f"{space} {k}: paper {pv:g}, config {cv:g}")
        row["match"] = "✓" if ok else "✗"
        rows.append(row)
    src_note = "Config values: " + "; ".join(f"{k} from {scfg.id}" + (" (evaluation.action_scales)" if s == "real" else " (action_spaces.scale)")
                                              for k, scfg, s in settings) + "."
    scales = Table(cfg.id, f"{cfg.title} — paper vs config", cols, rows, rep.hash, rep.manifest_text,
                   [src_note] + ([f"⚠ mismatch: {m}" for m in mismatches] if mismatches else []))

    # 2. what a unit action means physically
    ucols = [Column("key", "key", csv_only=True), Column("setting_key", "setting_key", csv_only=True),
             Column("row", "Action", align="l"), Column("setting", "Setting", align="l"), Column("scale", "Scale c", numbers=("value",)),
             Column("actuator", "Actuator", align="l"), Column("meaning", "Unit action (one component = 1)", align="l"),
             Column("ee_step", "EE translation per step (m)", numbers=("value",)), Column("ee_speed", "EE speed (m/s)", numbers=("value",)),
             Column("ee_note", "EE figure is", align="l")]
    urows = []
    notes = []
    for space in spaces:
        for k, scfg, setting in settings:
            if space not in [a.kind for a in scfg.action_spaces]:
                continue
            urows.append(_unit_row(space, k, scfg, setting, title_of(k)))
    ctrl_dts = sorted({scfg.robot.ctrl_dt for _, scfg, _ in settings})
    notes.append(f"Control period ctrl_dt = {', '.join(f'{d:g}' for d in ctrl_dts)} s: rad/step = rad/s × ctrl_dt, m/s = m/step ÷ ctrl_dt.")
    notes.append("Joint spaces: every joint gets the scale; the EE figure is the largest end-effector translation over the 7 "
                 "joints from one unit component at the reference home pose (forward kinematics; the commanded motion, "
                 "not what the actuator achieves). Cartesian spaces: the translation per axis.")
    units = Table(f"{cfg.id}-units", "What a unit action means physically, in sim and on the real robot", ucols, urows,
                  rep.hash, rep.manifest_text, notes)
    tables = [(scales, "the action scales, paper vs config"), (units, "what a unit action means physically per action space and setting")]
    beyond = _beyond_table(rep, settings, ucols, title_of)
    if beyond is not None:
        tables.append((beyond, "what a unit action means physically for the action spaces beyond the paper"))
    for t, d in tables:
        rep.add(write_table(t, rep.out_dir), d)
    rep.printed += [to_markdown(t) for t, _ in tables]
    rep.extra_manifest["scale_sources"] = {k: scfg.id for k, scfg, _ in settings}


def _beyond_table(rep: Report, settings, ucols, title_of) -> Table | None:
    """The units table of the action spaces beyond the paper: those of each source's
    companion experiments (``beyond.companions``: fig-pick-sim-beyond beside fig-pick-sim,
    ...), per setting, with each companion's own params and scales. None without any."""
    from .beyond import companions

    rows, seen = [], set()
    for k, scfg, setting in settings:
        for comp in companions(scfg):
            for space in (a.kind for a in comp.action_spaces):
                if (space, k) not in seen:
                    seen.add((space, k))
                    row = _unit_row(space, k, comp, setting, title_of(k))
                    row["source"] = comp.id
                    rows.append(row)
    if not rows:
        return None
    cols = ucols[:3] + [Column("source", "Experiment", align="l")] + ucols[3:]
    notes = ["Beyond the paper: action spaces the paper does not have, from the experiments that extend its sources "
             f"({', '.join(sorted({r['source'] for r in rows}))}), with the params and scales those experiments run with.",
             "Torque spaces: the unit action changes the goal (ee_pose_osc: the pose goal, as δx) or the torque (joint_torque) "
             "held for the control step; the torque is recomputed at every physics step on top of gravity and Coriolis "
             "compensation and clipped to the Panda's torque limits (87 N m joints 1-4, 12 N m joints 5-7)."]
    return Table(f"{rep.cfg.id}-beyond", "What a unit action means physically, action spaces beyond the paper", cols, rows,
                 rep.hash, rep.manifest_text, notes)
