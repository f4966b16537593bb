"""``actionbench report ID``: tables and figures from a results tree.

:func:`build_report` dispatches on the experiment's ``kind``:

- ``evaluation`` (table-real-pick, table-real-push): the real-protocol table, paper
  beside reproduced, its full statistics, the seed selection, and figures of success /
  distance and jerk per action space;
- ``training`` (fig-pick-sim, fig-push-sim): learning curves of the periodic
  deterministic evaluations and a table of final values across seeds (IQM);
- ``figure`` (fig-collision-jerk): floor collisions and jerk per step over training of
  every ``sources`` experiment;
- ``table`` (tab-action-scaling): the action scales of every ``sources`` config, and
  what a unit action means physically in sim and on the real robot (needs no results).

Results are read exactly as :mod:`actionbench.core.results` lays them out. A folder
without ``DONE``, a missing or unreadable ``episodes.csv`` / ``metrics.csv`` /
``manifest.json``, missing columns, unparsable values or an empty table raise
:class:`~actionbench.core.errors.ResultsError` naming the file. Everything is written
atomically; ``report/index.md`` lists what was written.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from actionbench.core.config import config_hash
from actionbench.core.errors import ResultsError
from actionbench.core.provenance import atomic_write_json, atomic_write_text, git_sha, package_versions
from actionbench.core.results import EPISODE_COLUMNS, LATER_EPISODE_COLUMNS, METRIC_COLUMNS, is_done, report_dir, trained_policy_name

from . import stats as S
from .tables import Cell, Column, Table, write_table, to_markdown

# -- labels ---------------------------------------------------------------------------

ROW_NAMES = {
    "ee_pose_increment": "Pose inc.",
    "ee_pose_velocity": "Pose vel.",
    "joint_position_increment": "Joint pos. inc.",
    "joint_velocity": "Joint vel.",
    "scripted_pick": "Pick script",
}
SYMBOL_TEXT = {"dx": "δx", "xdot": "ẋ", "dq": "δq", "v": "v"}
SYMBOL_LATEX = {"dx": r"$\delta \mathbf{x}$", "xdot": r"$\dot{\mathbf{x}}$", "dq": r"$\delta \mathbf{q}$", "v": r"$\mathbf{v}$"}


def _symbol(name: str) -> str | None:
    from actionbench.core.registry import get_registry

    reg = get_registry()
    if name in reg.entries["action_space"]:
        return getattr(reg.get("action_space", name), "symbol", None)
    return None


def row_label(name: str, latex: bool = False) -> str:
    sym = _symbol(name)
    base = ROW_NAMES.get(name, name)
    if sym is None:
        return base if not latex else base.replace("_", r"\_")
    if latex:
        return f"{base} ({SYMBOL_LATEX.get(sym, sym)})"
    return f"{base} ({SYMBOL_TEXT.get(sym, sym)})"


def short_label(name: str) -> str:
    sym = _symbol(name)
    return SYMBOL_TEXT.get(sym, sym) if sym else ROW_NAMES.get(name, name)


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

# -- reading results ------------------------------------------------------------------

_TEXT_COLUMNS = {"experiment", "task", "backend", "policy", "action_space", "termination"}
_MISSING = {"", "nan", "none", "null", "na"}
_TRUE = {"1", "1.0", "true", "yes"}
_FALSE = {"0", "0.0", "false", "no"}


def _read_csv(path: Path, required: tuple[str, ...], what: str) -> tuple[list[str], list[list[str]]]:
    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"{path}: missing: the {what} is not there")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ResultsError(f"{path}: not a text CSV file") from None
    rows = list(csv.reader(text.splitlines()))
    rows = [r for r in rows if r]  # blank lines
    if not rows:
        raise ResultsError(f"{path}: empty file (no header, no rows)")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        raise ResultsError(f"{path}: missing column(s) {', '.join(missing)}")
    body = rows[1:]
    if not body:
        raise ResultsError(f"{path}: no rows: the {what} is empty")
    for i, r in enumerate(body, start=2):
        if len(r) != len(header):
            raise ResultsError(f"{path}: line {i}: {len(r)} fields, the header has {len(header)}")
    return header, body


def _parse_float(path: Path, line: int, column: str, raw: str) -> float:
    s = raw.strip()
    if s.lower() in _MISSING:
        return math.nan
    try:
        return float(s)
    except ValueError:
        raise ResultsError(f"{path}: line {line}: column {column}: cannot read {raw!r} as a number") from None


def read_episodes(path: Path) -> dict[str, Any]:
    """episodes.csv -> {column: array} (text columns as lists, ``success`` as 0/1 floats)."""
    path = Path(path)
    required = tuple(c for c in EPISODE_COLUMNS if c not in LATER_EPISODE_COLUMNS)
    header, body = _read_csv(path, required, "episode table")
    idx = {c: header.index(c) for c in header}
    # a column added later that this (older) table lacks reads as "not measured"
    out: dict[str, Any] = {c: np.full(len(body), math.nan) for c in LATER_EPISODE_COLUMNS if c not in header}
    for c in header:
        col = [r[idx[c]] for r in body]
        if c in _TEXT_COLUMNS:
            out[c] = col
        elif c == "success":
            vals = []
            for i, raw in enumerate(col, start=2):
                s = raw.strip().lower()
                if s in _TRUE:
                    vals.append(1.0)
                elif s in _FALSE:
                    vals.append(0.0)
                else:
                    raise ResultsError(f"{path}: line {i}: column success: cannot read {raw!r} as 0/1 or true/false")
            out[c] = np.asarray(vals)
        elif c in EPISODE_COLUMNS:
            out[c] = np.asarray([_parse_float(path, i, c, raw) for i, raw in enumerate(col, start=2)])
        else:  # extra columns are kept but not checked
            out[c] = col
    return out


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """A training run's metrics.csv -> {column: float array}, sorted by step."""
    path = Path(path)
    header, body = _read_csv(path, METRIC_COLUMNS, "training metrics table")
    out = {}
    for j, c in enumerate(header):
        if c in METRIC_COLUMNS:
            out[c] = np.asarray([_parse_float(path, i, c, r[j]) for i, r in enumerate(body, start=2)])
    if np.isnan(out["step"]).any():
        raise ResultsError(f"{path}: column step: every row needs a step")
    order = np.argsort(out["step"], kind="stable")
    return {c: v[order] for c, v in out.items()}


def read_manifest(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"{path}: missing: every finished run has a manifest")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResultsError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ResultsError(f"{path}: not a JSON object")
    return data


def require_done(folder: Path, experiment: str) -> None:
    if not is_done(folder):
        raise ResultsError(
            f"{Path(folder) / 'DONE'}: missing: the run in {folder} is unfinished or was interrupted; "
            f"rerun `actionbench reproduce {experiment}` to finish it (or remove the folder)"
        )


_SEED_DIR = re.compile(r"^seed(\d+)$")
_POLICY_DIR = re.compile(r"^(?P<space>.+)-seed(?P<seed>\d+)$")


def _subdirs(folder: Path) -> list[Path]:
    return sorted(p for p in Path(folder).iterdir() if p.is_dir() and not p.name.startswith("."))


def _rel(path: Path) -> str:
    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


# -- the report context ---------------------------------------------------------------


@dataclass
class Report:
    cfg: Any
    cfg_path: str | None
    results_root: Path
    out_dir: Path
    written: dict[str, Path] = field(default_factory=dict)
    descriptions: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: include unfinished training runs in learning curves (marked in the notes)
    allow_partial: bool = False
    sources: list[dict] = field(default_factory=list)
    printed: list[str] = field(default_factory=list)
    extra_manifest: dict = field(default_factory=dict)
    #: where the training runs behind an evaluation live (default: results_root); the
    #: final returns for the top-k check and the seeds table are read from there
    training_root: Path | None = None

    @property
    def hash(self) -> str:
        return config_hash(self.cfg)

    @property
    def manifest_path(self) -> Path:
        return self.out_dir / "manifest.json"

    @property
    def manifest_text(self) -> str:
        return _rel(self.manifest_path)

    def stamp(self) -> str:
        return f"{self.cfg.id} · config {self.hash} · manifest {self.manifest_text}"

    def add(self, paths: dict[str, Path], description: str) -> None:
        for k, p in paths.items():
            self.written[k] = p
            self.descriptions[k] = description

    def source(self, manifest_path: Path, manifest: dict, **info) -> None:
        entry = {"manifest": _rel(manifest_path), "config_hash": manifest.get("config_hash"), **info}
        self.sources.append(entry)


def _source_hash_note(rep: Report, manifest: dict, manifest_path: Path, expected_hash: str) -> str | None:
    h = manifest.get("config_hash")
    if h is not None and h != expected_hash:
        return f"⚠ {_rel(manifest_path)} was written under config hash {h}, not {expected_hash}"
    return None


# -- evaluation: the real-protocol tables ---------------------------------------------


@dataclass
class PolicyRun:
    key: str  # row key: action space or policy name
    seed: int | None
    folder: Path
    episodes: dict[str, Any]
    manifest_path: Path
    manifest: dict


@dataclass
class RowResult:
    key: str
    candidates: list[PolicyRun]
    chosen: PolicyRun | None
    summaries: dict[str, S.Summary]
    per_seed: dict[int, dict[str, S.Summary]]
    final_return: dict[int, float]
    topk: list[int] | None
    reason: str


def metric_values(episodes: dict[str, Any], metric: str) -> np.ndarray:
    """The per-trial sample of ``metric`` as the paper takes it (time: successful trials only)."""
    v = np.asarray(episodes[metric], dtype=float)
    if metric_spec(metric).successful_only:
        v = v[np.asarray(episodes["success"]) > 0.5]
    return S.clean(v)


def summarize_metric(episodes: dict[str, Any], metric: str) -> S.Summary:
    spec = metric_spec(metric)
    return S.summarize(metric_values(episodes, metric), spec.statistic, scale=spec.scale)


def primary_metrics(cfg) -> list[str]:
    """What decides between evaluated seeds, in order of preference: success (pick), else
    the higher-is-better metrics (push: the block distance, then its EE proxy, which is
    all the real robot measures)."""
    metrics = list(cfg.evaluation.metrics) or ["success"]
    if "success" in metrics:
        return ["success"]
    better = [m for m in metrics if metric_spec(m).higher_is_better]
    return better or metrics[:1]


def primary_metric(cfg) -> str:
    return primary_metrics(cfg)[0]


def training_final_returns(results_root: Path, training_id: str | None, space: str, rep: Report) -> dict[int, float]:
    """Final ``eval/episode_reward`` of each finished training run of ``space`` (for the
    top-k check and as tie-break); {} where no training results are in this tree."""
    if not training_id:
        return {}
    base = Path(results_root) / training_id / "train" / space
    if not base.is_dir():
        return {}
    out = {}
    for d in _subdirs(base):
        m = _SEED_DIR.match(d.name)
        if not m:
            continue
        if not is_done(d):
            rep.notes.append(f"training run {_rel(d)} is unfinished (no DONE); not used for the top-k check")
            continue
        metrics = read_metrics(d / "metrics.csv")
        r = metrics["eval/episode_reward"]
        r = r[~np.isnan(r)]
        out[int(m.group(1))] = float(r[-1]) if r.size else math.nan
    return out


def select_seed(primary: dict[int, float], final_return: dict[int, float]) -> int:
    """The seed with the best primary metric (higher is better); ties go to the higher final
    training return, then to the lower seed."""
    return S.rank_desc(primary, final_return)[0]


def _pick_backend(cfg, eval_base: Path, backend: str | None) -> str:
    present = [d.name for d in _subdirs(eval_base)]
    want = backend or cfg.evaluation.backend.kind
    if want in present:
        return want
    if backend is None and len(present) == 1:
        return present[0]
    raise ResultsError(
        f"{eval_base / want}: missing: no {want} evaluation of {cfg.id}"
        + (f" (present: {', '.join(present)})" if present else "")
        + f"; run `actionbench reproduce {cfg.id}` first"
    )


def load_evaluation(cfg, results_root: Path, rep: Report, backend: str | None = None) -> tuple[str, list[RowResult]]:
    eval_base = Path(results_root) / cfg.id / "eval"
    if not eval_base.is_dir():
        raise ResultsError(f"{eval_base}: missing: no evaluation results of {cfg.id}; run `actionbench reproduce {cfg.id}` first")
    be = _pick_backend(cfg, eval_base, backend)
    base = eval_base / be
    spaces = [a.kind for a in cfg.action_spaces]
    extra = [p.kind for p in cfg.evaluation.policies]
    found: dict[str, list[tuple[int | None, Path]]] = {k: [] for k in spaces + extra}
    for d in _subdirs(base):
        m = _POLICY_DIR.match(d.name)
        if m and m.group("space") in spaces:
            found[m.group("space")].append((int(m.group("seed")), d))
        elif d.name in extra:
            found[d.name].append((None, d))
        else:
            rep.notes.append(f"{_rel(d)}: not a policy of {cfg.id}; ignored")
    rows = []
    for key in spaces + extra:
        runs = []
        for seed, d in sorted(found[key], key=lambda t: (t[0] is None, t[0])):
            require_done(d, cfg.id)
            mpath = d / "manifest.json"
            manifest = read_manifest(mpath)
            eps = read_episodes(d / "episodes.csv")
            runs.append(PolicyRun(key, seed, d, eps, mpath, manifest))
        if not runs:
            what = trained_policy_name(key, 0).replace("seed0", "seed<k>") if key in spaces else key
            rep.notes.append(f"{row_label(key)}: not evaluated (no {what} folder under {_rel(base)})")
            rows.append(RowResult(key, [], None, {}, {}, {}, None, "not evaluated"))
            continue
        metrics = list(cfg.evaluation.metrics) or ["success"]
        per_seed = {r.seed: {m: summarize_metric(r.episodes, m) for m in metrics} for r in runs if r.seed is not None}
        final_ret: dict[int, float] = {}
        topk = None
        if key in spaces:
            final_ret = training_final_returns(rep.training_root or results_root, cfg.training, key, rep)
            if final_ret:
                topk = S.rank_desc(final_ret)[: cfg.evaluation.top_k_seeds]
                evaluated = sorted(r.seed for r in runs)
                if sorted(topk) != evaluated:
                    rep.notes.append(
                        f"{row_label(key)}: evaluated seeds {evaluated} are not the top {cfg.evaluation.top_k_seeds} "
                        f"by final training return {sorted(topk)}"
                    )
            if len(runs) > 1:
                prims = primary_metrics(cfg)
                # the first decider with a value for some seed (the real robot has no true block distance)
                prim = next((m for m in prims if any(per_seed[r.seed][m].n for r in runs)), prims[0])
                primary = {r.seed: per_seed[r.seed][prim].value for r in runs}
                seed = select_seed(primary, final_ret)
                chosen = next(r for r in runs if r.seed == seed)
                tied = [s for s, v in primary.items() if v == primary[seed]]
                reason = f"best {metric_spec(prim).header.lower()} of seeds {sorted(primary)}"
                if len(tied) > 1:
                    reason += " (tie broken by final training return)" if final_ret else " (tie broken by the lower seed)"
            else:
                chosen = runs[0]
                reason = "the only evaluated seed"
        else:
            chosen = runs[0]
            reason = "scripted policy"
        summaries = {m: summarize_metric(chosen.episodes, m) for m in metrics}
        rows.append(RowResult(key, runs, chosen, summaries, per_seed, final_ret, topk, reason))
        for r in runs:
            note = _source_hash_note(rep, r.manifest, r.manifest_path, rep.hash)
            if note:
                rep.notes.append(note)
            rep.source(r.manifest_path, r.manifest, policy=r.folder.name, seed=r.seed, chosen=r is chosen,
                       episodes=_rel(r.folder / "episodes.csv"), n_episodes=len(r.episodes["episode"]))
        for m in metrics:
            if summaries[m].n == 0 and not (m == "time_to_success_s" and summaries.get("success") and summaries["success"].value == 0):
                rep.notes.append(f"{row_label(key)}: no value of {m} in {_rel(chosen.folder / 'episodes.csv')}"
                                 + (" (the real robot does not measure it)" if be == "real" else ""))
        n = len(chosen.episodes["episode"])
        if n != cfg.evaluation.trials:
            rep.notes.append(f"{row_label(key)}: {n} trials in {_rel(chosen.folder / 'episodes.csv')}, the protocol has {cfg.evaluation.trials}")
    return be, rows


def _paper(cfg, key: str, metric: str) -> tuple[float, float, str]:
    raw = cfg.reported.get(key, {}).get(metric)
    if raw is None:
        return math.nan, math.nan, "–"
    try:
        v, s = S.parse_reported(raw)
    except ValueError as exc:
        raise ResultsError(f"reported.{key}.{metric} of {cfg.id}: {exc}") from None
    return v, s, str(raw)


def _summary_cell(summ: S.Summary | None, digits: int) -> Cell:
    if summ is None:
        return Cell("–", {"value": math.nan, "spread": math.nan})
    return Cell(S.fmt_pm(summ.value, summ.spread, digits), {"value": summ.value, "spread": summ.spread, "n": summ.n})


def real_tables(rep: Report, backend: str, rows: list[RowResult]) -> list[Table]:
    cfg = rep.cfg
    metrics = list(cfg.evaluation.metrics) or ["success"]
    stat_word = {S.MEAN_BINOMIAL: "mean ± s.e.", S.MEDIAN_IQR: "median ± IQR"}
    # main: paper beside reproduced
    cols = [Column("key", "key", csv_only=True), Column("row", "Action space", "Action space", align="l"), Column("seed", "Seed", numbers=("value",)),
            Column("n", "Trials", numbers=("value",))]
    for m in metrics:
        spec = metric_spec(m)
        cols.append(Column(f"{m}_paper", f"{spec.header} paper", numbers=("value", "spread")))
        cols.append(Column(m, f"{spec.header} reproduced", numbers=("value", "spread", "n")))
    trows = []
    for r in rows:
        row: dict[str, Any] = {"key": r.key, "row": Cell(row_label(r.key), latex=row_label(r.key, latex=True))}
        seed = r.chosen.seed if r.chosen else None
        row["seed"] = Cell("–" if seed is None else str(seed), {"value": math.nan if seed is None else seed})
        n = len(r.chosen.episodes["episode"]) if r.chosen else 0
        row["n"] = Cell(str(n), {"value": n})
        for m in metrics:
            pv, ps, raw = _paper(cfg, r.key, m)
            row[f"{m}_paper"] = Cell(raw, {"value": pv, "spread": ps})
            row[m] = _summary_cell(r.summaries.get(m), metric_spec(m).digits)
        row["_manifest"] = _rel(r.chosen.manifest_path) if r.chosen else rep.manifest_text
        trows.append(row)
    task = cfg.task.kind
    notes = [
        f"Backend: {backend}. Statistics as in the paper: "
        + "; ".join(f"{metric_spec(m).header}: {stat_word[metric_spec(m).statistic]}"
                    + (" over the successful trials only" if metric_spec(m).successful_only else "") for m in metrics) + ".",
        f"Per action space the evaluated training seed with the best {metric_spec(primary_metric(cfg)).header.lower()} "
        f"is reported (see {cfg.id}-seeds).",
    ]
    if any(m.startswith("jerk") for m in metrics):
        notes.append("Jerk is joint-space, rad/s³ (the paper's header says m/s³; the reference code computes it over the 7 arm joints).")
    if "pushed_distance_m" in metrics:
        notes.append("The paper's real-robot distance is the end-effector displacement proxy (reference-code-facts §8.4); "
                     "the twin reports the true block distance and the proxy side by side.")
    if "net_displacement_m" in metrics:
        notes.append("Distance is the cuboid's path length (the paper's aggregate displacement: shaking adds to it); "
                     "net displacement is how far it ends from where it started (not in the paper; not measured on the real robot).")
    notes += list(dict.fromkeys(rep.notes))  # what loading found: rows not evaluated, other config hashes, ...
    main = Table(cfg.id, f"{cfg.title} ({task}, {backend}) — paper vs reproduced", cols, trows, rep.hash, rep.manifest_text, notes)

    # stats: every statistic of every metric of the reported rows
    scols = [Column("key", "key", csv_only=True), Column("metric_key", "metric_key", csv_only=True), Column("row", "Action space", align="l"), Column("seed", "Seed", numbers=("value",)), Column("metric", "Metric", align="l"),
             Column("statistic", "Statistic", align="l"), Column("n", "n", numbers=("value",)),
             Column("headline", "Value", numbers=("value", "spread")), Column("mean_se", "Mean ± s.e.", numbers=("mean", "se")),
             Column("ci", "Bootstrap 95% CI", numbers=("low", "high")),
             Column("quartiles", "Median [q25, q75]", numbers=("median", "q25", "q75"))]
    srows = []
    for r in rows:
        if r.chosen is None:
            continue
        for m in metrics:
            s, d = r.summaries[m], metric_spec(m).digits
            srows.append({
                "key": r.key, "metric_key": m,
                "row": Cell(row_label(r.key), latex=row_label(r.key, latex=True)),
                "seed": Cell("–" if r.chosen.seed is None else str(r.chosen.seed), {"value": math.nan if r.chosen.seed is None else r.chosen.seed}),
                "metric": metric_spec(m).header, "statistic": stat_word[s.statistic],
                "n": Cell(str(s.n), {"value": s.n}),
                "headline": Cell(S.fmt_pm(s.value, s.spread, d), {"value": s.value, "spread": s.spread}),
                "mean_se": Cell(S.fmt_pm(s.mean, s.se, d), {"mean": s.mean, "se": s.se}),
                "ci": Cell(S.fmt_ci(s.ci_low, s.ci_high, d), {"low": s.ci_low, "high": s.ci_high}),
                "quartiles": Cell("–" if math.isnan(s.median) else f"{S.fmt(s.median, d)} [{S.fmt(s.q25, d)}, {S.fmt(s.q75, d)}]",
                                  {"median": s.median, "q25": s.q25, "q75": s.q75}),
                "_manifest": _rel(r.chosen.manifest_path),
            })
    stats_t = Table(f"{cfg.id}-stats", f"{cfg.title}: all statistics of the reported policies", scols, srows, rep.hash, rep.manifest_text, [
        f"Bootstrap: scipy.stats.bootstrap, percentile method, {S.BOOTSTRAP_RESAMPLES} resamples, seed {S.BOOTSTRAP_SEED}, "
        "CI of the headline statistic (mean for success, median otherwise).",
        "s.e. of success is binomial, sqrt(p(1-p)/n); of the others std(ddof=1)/sqrt(n).",
    ])

    # seeds: the selection and the IQM across evaluated seeds
    kcols = [Column("key", "key", csv_only=True), Column("row", "Action space", align="l"), Column("seed", "Seed", numbers=("value",)),
             Column("train_return", "Final training return", numbers=("value",)), Column("train_rank", "Training rank", numbers=("value",)),
             Column("n", "Trials", numbers=("value",))]
    for m in metrics:
        kcols.append(Column(m, metric_spec(m).header, numbers=("value",)))
    kcols.append(Column("chosen", "Reported", align="l"))
    krows = []
    for r in rows:
        if r.chosen is None:
            continue
        ranking = S.rank_desc(r.final_return) if r.final_return else []
        for run in r.candidates:
            fr = r.final_return.get(run.seed, math.nan) if run.seed is not None else math.nan
            rank = ranking.index(run.seed) + 1 if run.seed in ranking else math.nan
            row = {"key": r.key, "row": Cell(row_label(r.key), latex=row_label(r.key, latex=True)),
                   "seed": Cell("–" if run.seed is None else str(run.seed), {"value": math.nan if run.seed is None else run.seed}),
                   "train_return": Cell(S.fmt(fr, 2), {"value": fr}),
                   "train_rank": Cell("–" if math.isnan(rank) else str(rank), {"value": rank}),
                   "n": Cell(str(len(run.episodes["episode"])), {"value": len(run.episodes["episode"])}),
                   "chosen": Cell(("✓ " + r.reason) if run is r.chosen else ""), "_manifest": _rel(run.manifest_path)}
            sums = r.per_seed.get(run.seed) if run.seed is not None else r.summaries
            for m in metrics:
                v = sums[m].value
                row[m] = Cell(S.fmt(v, metric_spec(m).digits), {"value": v})
            krows.append(row)
        if len(r.per_seed) > 1:
            row = {"key": r.key, "row": Cell(row_label(r.key), latex=row_label(r.key, latex=True)), "seed": Cell("IQM", {"value": math.nan}),
                   "train_return": Cell("", {"value": math.nan}), "train_rank": Cell("", {"value": math.nan}),
                   "n": Cell(f"{len(r.per_seed)} seeds", {"value": len(r.per_seed)}), "chosen": Cell("IQM across seeds")}
            for m in metrics:
                v = S.iqm([s[m].value for s in r.per_seed.values()])
                row[m] = Cell(S.fmt(v, metric_spec(m).digits), {"value": v})
            krows.append(row)
    seeds_t = Table(f"{cfg.id}-seeds", f"{cfg.title}: evaluated training seeds and the selection", kcols, krows, rep.hash, rep.manifest_text, [
        f"Rule: the top {cfg.evaluation.top_k_seeds} training seed(s) by final eval/episode_reward are evaluated; the one with the "
        f"best {metric_spec(primary_metric(cfg)).header.lower()} is reported; ties go to the higher final training return, then to the lower seed.",
        "IQM: scipy.stats.trim_mean(x, 0.25) over the per-seed headline values (with two seeds it equals their mean).",
    ])
    return [main, stats_t, seeds_t]


def build_evaluation(rep: Report, backend: str | None = None) -> None:
    from .figures import MetricSeries, real_metric_figure

    cfg = rep.cfg
    be, rows = load_evaluation(cfg, rep.results_root, rep, backend)
    if all(r.chosen is None for r in rows):
        raise ResultsError(f"{Path(rep.results_root) / cfg.id / 'eval' / be}: no evaluated policy of {cfg.id} found")
    tables = real_tables(rep, be, rows)
    descr = {cfg.id: "paper vs reproduced, the paper's statistics", f"{cfg.id}-stats": "every statistic (mean ± s.e., bootstrap 95% CI, quartiles)",
             f"{cfg.id}-seeds": "evaluated training seeds, selection, IQM across seeds"}
    for t in tables:
        rep.add(write_table(t, rep.out_dir), descr[t.name])
    rep.printed.append(to_markdown(tables[0]))
    rep.extra_manifest["backend"] = be
    rep.extra_manifest["selection"] = {r.key: {"seed": r.chosen.seed if r.chosen else None, "reason": r.reason,
                                               "evaluated": [c.seed for c in r.candidates],
                                               "top_k_by_training_return": r.topk} for r in rows}
    metrics = list(cfg.evaluation.metrics) or ["success"]
    figs = []
    if "success" in metrics:
        figs.append(("success", "Success rate (%)", True))
    figs += [(m, metric_spec(m).header, False) for m in metrics if metric_spec(m).higher_is_better and m != "success"][:1]
    figs += [(m, metric_spec(m).header, False) for m in metrics if m.startswith("jerk")][:1]
    for metric, ylabel, bar in figs:
        series = []
        for r in rows:
            if r.chosen is None:
                continue
            s = r.summaries[metric]
            pv, ps, _ = _paper(cfg, r.key, metric)
            series.append(MetricSeries(r.key, short_label(r.key), metric_values(r.chosen.episodes, metric) * metric_spec(metric).scale,
                                       s.value, s.spread, pv, ps))
        title = f"{cfg.title}: {ylabel} ({'mean ± s.e.' if bar else 'median, IQR'}; {be})"
        paths = real_metric_figure(series, ylabel=ylabel, title=title, bar=bar, stamp_text=rep.stamp(),
                                   out_dir=rep.out_dir, stem=f"{cfg.id}-{metric.replace('_', '-')}")
        rep.add(paths, f"{ylabel} per action space, paper value as a diamond")


# -- training: learning curves --------------------------------------------------------


def load_training(cfg, results_root: Path, rep: Report):
    from .figures import Run

    base = Path(results_root) / cfg.id / "train"
    if not base.is_dir():
        raise ResultsError(f"{base}: missing: no training runs of {cfg.id}; run `actionbench train {cfg.id}` first")
    runs: dict[str, list[Run]] = {}
    for a in cfg.action_spaces:
        d = base / a.kind
        seeds = []
        if d.is_dir():
            for s in _subdirs(d):
                m = _SEED_DIR.match(s.name)
                if m:
                    seeds.append((int(m.group(1)), s))
        if not seeds:
            rep.notes.append(f"{cfg.id}: no training runs of {a.kind} under {_rel(d)}")
            continue
        runs[a.kind] = []
        for seed, s in sorted(seeds):
            if rep.allow_partial and not is_done(s):
                rep.notes.append(f"{_rel(s)}: unfinished run (no DONE); its curve ends at its last evaluation")
            else:
                require_done(s, cfg.id)
            mpath = s / "manifest.json"
            manifest = read_manifest(mpath)
            metrics = read_metrics(s / "metrics.csv")
            runs[a.kind].append(Run(a.kind, seed, metrics["step"], metrics))
            note = _source_hash_note(rep, manifest, mpath, config_hash(cfg))
            if note:
                rep.notes.append(note)
            rep.source(mpath, manifest, experiment=cfg.id, action_space=a.kind, seed=seed, metrics=_rel(s / "metrics.csv"))
        extra = sorted(set(r.seed for r in runs[a.kind]) - set(cfg.seeds))
        if extra:
            rep.notes.append(f"{cfg.id}/{a.kind}: seeds {extra} are not in the config's seeds; included")
    if not runs:
        raise ResultsError(f"{base}: no training runs of any action space of {cfg.id} ({', '.join(a.kind for a in cfg.action_spaces)})")
    return runs


def _key(metric: str) -> str:
    return metric.split("/")[-1]


def final_table(rep: Report, name: str, title: str, groups: list[tuple[str, Any, dict]], metrics: list[str]) -> Table:
    """Final value of each metric across seeds: IQM [bootstrap CI], median ± IQR, mean ± s.e., median-run seed."""
    from .figures import _final, median_runs

    cols = [Column("key", "key", csv_only=True), Column("row", "Action space", align="l")]
    if len(groups) > 1:
        cols.insert(0, Column("source", "Experiment", align="l"))
    cols.append(Column("seeds", "Seeds", numbers=("value",)))
    for m in metrics:
        h, k = CURVES.get(m, (m,))[0], _key(m)
        cols += [Column(f"{k}_iqm", f"{h}: IQM [95% CI]", numbers=("value", "ci_low", "ci_high")),
                 Column(f"{k}_median", f"{h}: median ± IQR", numbers=("value", "spread")),
                 Column(f"{k}_mean", f"{h}: mean ± s.e.", numbers=("value", "se")),
                 Column(f"{k}_median_run", f"{h}: median-run seed", numbers=("value",))]
    rows = []
    for src_id, src_cfg, runs in groups:
        for space, rs in runs.items():
            row: dict[str, Any] = {"key": space, "source": src_id, "row": Cell(row_label(space), latex=row_label(space, latex=True)),
                                   "seeds": Cell(str(len(rs)), {"value": len(rs)})}
            for m in metrics:
                finals = np.asarray([_final(r, m) for r in rs])
                iq = S.summarize(finals, S.IQM)
                med = S.summarize(finals, S.MEDIAN_IQR)
                d = 3 if "success" in m else 2
                usable = [r for r in rs if np.any(~np.isnan(r.metrics[m]))]
                mr = median_runs(usable, m).seed if usable else math.nan
                k = _key(m)
                row[f"{k}_iqm"] = Cell("–" if math.isnan(iq.value) else f"{S.fmt(iq.value, d)} {S.fmt_ci(iq.ci_low, iq.ci_high, d)}",
                                       {"value": iq.value, "ci_low": iq.ci_low, "ci_high": iq.ci_high})
                row[f"{k}_median"] = Cell(S.fmt_pm(med.value, med.spread, d), {"value": med.value, "spread": med.spread})
                row[f"{k}_mean"] = Cell(S.fmt_pm(iq.mean, iq.se, d), {"value": iq.mean, "se": iq.se})
                row[f"{k}_median_run"] = Cell("–" if isinstance(mr, float) else str(mr), {"value": mr})
            rows.append(row)
    notes = ["Final value = the last deterministic evaluation of each run. IQM = scipy.stats.trim_mean(x, 0.25) across seeds; "
             f"CI: percentile bootstrap over seeds ({S.BOOTSTRAP_RESAMPLES} resamples, seed {S.BOOTSTRAP_SEED}). "
             "Median run = the seed whose final value is closest to the median final value (drawn thick in the figure)."]
    return Table(name, title, cols, rows, rep.hash, rep.manifest_text, notes)


def _curve_metrics(cfg, runs, rep: Report) -> list[str]:
    """Return, success rate and episode length; a metric with no finite value in any run is
    left out, and so are an episode length that is the same everywhere (no early
    termination) and a success rate that is zero everywhere (PandaPushCuboid has no
    success flag; the paper's push figure shows the return only). A task without a success
    flag gets the pushed distance instead, its measure in the paper's tables (an addition
    to the paper's push figure: the return alone does not say whether the cuboid moved)."""
    out = []
    no_success = False
    for m in ("eval/episode_reward", "eval/episode_success", "eval/episode_length", "eval/pushed_distance"):
        if m == "eval/pushed_distance" and not no_success:
            continue
        vals = np.concatenate([r.metrics[m] for rs in runs.values() for r in rs])
        finite = vals[~np.isnan(vals)]
        if not finite.size:
            rep.notes.append(f"{CURVES[m][0]}: no finite value of {m} in any run; panel left out")
        elif m == "eval/episode_success" and not np.any(finite):
            no_success = True
            rep.notes.append(f"{CURVES[m][0]}: {m} is 0 in every evaluation of every run (no success flag?); panel left out")
        elif m == "eval/episode_length" and finite.size > 1 and np.all(finite == finite[0]):
            # a task without early termination (push: every episode runs its 200 steps)
            # would draw a flat line and fill a table column with one number; the note says it
            rep.notes.append(f"{CURVES[m][0]}: {m} is {finite[0]:g} in every evaluation of every run "
                             "(no episode ends early); panel left out")
        else:
            out.append(m)
    return out


def build_training(rep: Report) -> None:
    from .figures import Panel, curves_figure

    cfg = rep.cfg
    runs = load_training(cfg, rep.results_root, rep)
    labels = {k: row_label(k) for k in runs}
    metrics = _curve_metrics(cfg, runs, rep)
    panels = [Panel(f"{cfg.task.kind}: {CURVES[m][0]}", m, CURVES[m][1], runs, labels) for m in metrics]
    paths = curves_figure(panels, suptitle=cfg.title, stamp_text=rep.stamp(), out_dir=rep.out_dir, stem=f"{cfg.id}-curves")
    rep.add(paths, "learning curves (" + ", ".join(CURVES[m][0] for m in metrics) + ") vs environment steps")
    t = final_table(rep, f"{cfg.id}-final", f"{cfg.title}: final deterministic evaluation across seeds", [(cfg.id, cfg, runs)], metrics)
    rep.add(write_table(t, rep.out_dir), "final values across seeds (IQM, median, mean, median-run seed)")
    rep.printed.append(to_markdown(t))


# -- figure: collisions and jerk over training of the source experiments -------------


def _load_source(source: str):
    from actionbench.core.errors import ConfigError
    from actionbench.core.experiments import load_experiment

    try:
        return load_experiment(source)
    except ConfigError as exc:
        raise ResultsError(f"source experiment {source!r}: {exc}") from None


def build_figure(rep: Report) -> None:
    from .figures import Panel, curves_figure

    cfg = rep.cfg
    if not cfg.sources:
        raise ResultsError(f"{cfg.id}: a figure experiment needs `sources` (the training experiments it draws)")
    groups = []
    for src in cfg.sources:
        scfg, _ = _load_source(src)
        if scfg.kind != "training":
            raise ResultsError(f"{cfg.id}: source {src!r} is a {scfg.kind} experiment; this figure draws training runs")
        groups.append((src, scfg, load_training(scfg, rep.results_root, rep)))
    metrics = ["eval/floor_collision", "eval/jerk_per_step"]
    panels = []
    for m in metrics:
        for src, scfg, runs in groups:
            panels.append(Panel(f"{scfg.task.kind}: {CURVES[m][0]}", m, CURVES[m][1], runs, {k: row_label(k) for k in runs}))
    paths = curves_figure(panels, suptitle=cfg.title, stamp_text=rep.stamp(), out_dir=rep.out_dir, stem=cfg.id, ncols=len(groups))
    rep.add(paths, "floor collisions and jerk per step of the deterministic evaluations vs environment steps, per task")
    t = final_table(rep, f"{cfg.id}-final", f"{cfg.title}: final values across seeds", groups, metrics)
    rep.add(write_table(t, rep.out_dir), "final floor collisions and jerk per step across seeds")
    rep.printed.append(to_markdown(t))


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
    if joint_step is not None:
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
            params = space_params(scfg, space, setting)
            dt = scfg.robot.ctrl_dt
            mu = unit_meaning(space, params, dt)
            parts = []
            for group, s, unit, other in mu["groups"]:
                parts.append(f"{group}: {s:g} {unit}" + (f" = {other}" if other else ""))
            if space == "ee_pose_velocity":
                parts.append("sent as joint velocity (q' − q)/ctrl_dt")
            if setting == "real" and scfg.evaluation is not None and space in scfg.evaluation.ee_x_min:
                parts.append(f"EE x ≥ {scfg.evaluation.ee_x_min[space]:g} m")
            ee = mu["ee_step_m"]
            urows.append({"key": space, "setting_key": k, "row": Cell(row_label(space), latex=row_label(space, latex=True)), "setting": title_of(k),
                          "scale": Cell(f"{params.scale:g}", {"value": params.scale}), "actuator": mu["actuator"],
                          "meaning": "; ".join(parts), "ee_step": Cell(S.fmt(ee, 4), {"value": ee}),
                          "ee_speed": Cell(S.fmt(ee / dt, 3), {"value": ee / dt}), "ee_note": mu["ee_note"]})
    ctrl_dts = sorted({scfg.robot.ctrl_dt for _, scfg, _ in settings})
    notes.append(f"Control period ctrl_dt = {', '.join(f'{d:g}' for d in ctrl_dts)} s: rad/step = rad/s × ctrl_dt, m/s = m/step ÷ ctrl_dt.")
    notes.append("Joint spaces: every joint gets the scale; the EE figure is the largest end-effector translation over the 7 "
                 "joints from one unit component at the reference home pose (forward kinematics; the commanded motion, "
                 "not what the actuator achieves). Cartesian spaces: the translation per axis.")
    units = Table(f"{cfg.id}-units", "What a unit action means physically, in sim and on the real robot", ucols, urows,
                  rep.hash, rep.manifest_text, notes)
    for t, d in ((scales, "the action scales, paper vs config"), (units, "what a unit action means physically per action space and setting")):
        rep.add(write_table(t, rep.out_dir), d)
    rep.printed += [to_markdown(scales), to_markdown(units)]
    rep.extra_manifest["scale_sources"] = {k: scfg.id for k, scfg, _ in settings}


# -- entry points ---------------------------------------------------------------------


def _write_index(rep: Report) -> Path:
    cfg = rep.cfg
    lines = [f"# Report: {cfg.id}", "", f"{cfg.title} ({cfg.paper_ref})", "",
             f"- config hash: `{rep.hash}`", f"- config: `{_rel(rep.cfg_path) if rep.cfg_path else rep.cfg_path}`", f"- results: `{_rel(rep.results_root)}`",
             f"- manifest: `{rep.manifest_text}`", "", "## Files", ""]
    for name, path in rep.written.items():
        lines.append(f"- [{name}]({Path(path).name}) — {rep.descriptions.get(name, '')}")
    lines.append("- [index.md](index.md) — this list")
    if rep.notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in dict.fromkeys(rep.notes)]
    path = rep.out_dir / "index.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _write_manifest(rep: Report) -> Path:
    cfg = rep.cfg
    data = {
        "experiment": cfg.id,
        "config_hash": rep.hash,
        "config_path": rep.cfg_path,
        "results_root": str(rep.results_root),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "git_sha": git_sha(),
        "packages": package_versions(),
        "statistics": {"bootstrap": {"method": "percentile", "n_resamples": S.BOOTSTRAP_RESAMPLES, "random_state": S.BOOTSTRAP_SEED,
                                     "confidence": S.CONFIDENCE}},
        "sources": rep.sources,
        "files": {k: Path(p).name for k, p in rep.written.items()},
        "notes": list(dict.fromkeys(rep.notes)),
        **rep.extra_manifest,
    }
    atomic_write_json(rep.manifest_path, data)
    return rep.manifest_path


def build_report(cfg, results_root, out_dir, *, cfg_path=None, backend: str | None = None,
                 training_root=None) -> dict[str, Path]:
    """Write the report of ``cfg`` from ``results_root`` into ``out_dir``; an evaluation's
    training runs are read from ``training_root`` when given (``reproduce --checkpoints DIR``).

    Returns {file name: path} of everything written, including ``manifest.json`` and
    ``index.md``. Raises ResultsError (naming the file) on missing or broken results.
    """
    rep = _new_report(cfg, results_root, out_dir, cfg_path)
    rep.training_root = Path(training_root) if training_root is not None else None
    _dispatch(rep, backend)
    return _finish(rep)


def _new_report(cfg, results_root, out_dir, cfg_path) -> Report:
    results_root = Path(results_root)
    out_dir = Path(out_dir) if out_dir is not None else report_dir(results_root, cfg.id)
    return Report(cfg, str(cfg_path) if cfg_path else None, results_root, out_dir)


def _dispatch(rep: Report, backend: str | None) -> None:
    kind = rep.cfg.kind
    if kind == "evaluation":
        if rep.cfg.evaluation is None:
            raise ResultsError(f"{rep.cfg.id}: an evaluation experiment without an [evaluation] section")
        build_evaluation(rep, backend)
    elif kind == "training":
        build_training(rep)
    elif kind == "figure":
        build_figure(rep)
    elif kind == "table":
        build_scaling(rep)
    else:  # pragma: no cover - the config schema allows no other kind
        raise ResultsError(f"{rep.cfg.id}: no report for experiments of kind {kind!r}")


def _finish(rep: Report) -> dict[str, Path]:
    rep.out_dir.mkdir(parents=True, exist_ok=True)
    m = _write_manifest(rep)
    rep.written["manifest.json"] = m
    rep.descriptions["manifest.json"] = "provenance: config hash, source manifests, selection, package versions"
    idx = _write_index(rep)
    rep.written["index.md"] = idx
    return dict(rep.written)


def report_command(experiment_id: str, results_root, out_dir=None, backend: str | None = None, partial: bool = False) -> dict[str, Path]:
    """``actionbench report ID --results DIR --out DIR``: build the report and print its
    main table(s) and the files written."""
    import click

    from actionbench.core.experiments import load_experiment

    cfg, path = load_experiment(experiment_id)
    rep = _new_report(cfg, results_root, out_dir, path)
    rep.allow_partial = partial
    _dispatch(rep, backend)
    written = _finish(rep)
    for text in rep.printed:
        click.echo(text)
    click.echo(f"wrote {len(written)} files to {_rel(rep.out_dir)} (index: {_rel(written['index.md'])})")
    for name in written:
        click.echo(f"  {_rel(written[name])}")
    return written
