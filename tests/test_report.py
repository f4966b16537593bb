"""``actionbench report``: tables (Markdown, LaTeX, CSV) and figures (PNG, PDF) from the
recorded results in tests/data/results-mini (written by tests/data/make_results_mini.py).

The numbers in the tables are checked against statistics recomputed here, independently,
from the episode files; the seed selection against the synthetic data's design; broken
results folders against the error they must give.
"""

from __future__ import annotations

import csv
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy import stats as st

from actionbench.core.cli import main as cli
from actionbench.core.config import config_hash
from actionbench.core.errors import ResultsError
from actionbench.core.experiments import load_experiment
from actionbench.plugins.report import stats as S
from actionbench.plugins.report.report import build_report

DATA = Path(__file__).resolve().parent / "data"
MINI = DATA / "results-mini"
IDS = ("table-real-pick", "table-real-push", "fig-pick-sim", "fig-push-sim", "fig-collision-jerk", "tab-action-scaling")


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    out = {}
    root = tmp_path_factory.mktemp("reports")
    for exp in IDS:
        cfg, path = load_experiment(exp)
        results = MINI if exp != "tab-action-scaling" else root / "no-results"  # needs no results at all
        out[exp] = (cfg, build_report(cfg, results, root / exp, cfg_path=path))
    return out


# -- formats ---------------------------------------------------------------------------


@pytest.mark.parametrize("exp", IDS)
def test_every_report_writes_tables_figures_and_index(reports, exp):
    cfg, written = reports[exp]
    h = config_hash(cfg)
    out = written["index.md"].parent
    assert set(p.name for p in out.iterdir()) == set(written), "index must list exactly what was written"
    index = written["index.md"].read_text()
    for name in written:
        assert name in index
    stems = {Path(n).stem for n in written if n.endswith((".md", ".tex", ".csv")) and n != "index.md"}
    assert stems, "every report has at least one table"
    for stem in stems:
        md, tex, csv_ = (written[f"{stem}.{e}"] for e in ("md", "tex", "csv"))
        manifest = str(written["manifest.json"])
        assert h in md.read_text() and manifest in md.read_text()
        assert "\\begin{tabular}" in tex.read_text() and h in tex.read_text().split("\\caption{")[1].split("\n")[0]
        assert tex.read_text().isascii(), f"{tex} must compile with a plain LaTeX (no Unicode left)"
        rows = read_csv(csv_)
        assert rows and all(r["config_hash"] == h and r["manifest"] for r in rows)
    figs = {Path(n).stem for n in written if n.endswith((".png", ".pdf"))}
    if exp != "tab-action-scaling":
        assert figs
    for stem in figs:
        assert written[f"{stem}.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert written[f"{stem}.pdf"].read_bytes()[:5] == b"%PDF-"


def test_real_tables_and_figures_present(reports):
    _, pick = reports["table-real-pick"]
    for name in ("table-real-pick", "table-real-pick-stats", "table-real-pick-seeds"):
        for ext in ("md", "tex", "csv"):
            assert f"{name}.{ext}" in pick
    for name in ("table-real-pick-success", "table-real-pick-jerk-mean"):
        assert f"{name}.png" in pick and f"{name}.pdf" in pick
    _, push = reports["table-real-push"]
    for name in ("table-real-push-pushed-distance-m", "table-real-push-jerk-mean"):
        assert f"{name}.png" in push and f"{name}.pdf" in push
    _, curves = reports["fig-pick-sim"]
    assert "fig-pick-sim-curves.png" in curves and "fig-pick-sim-curves.pdf" in curves
    _, cj = reports["fig-collision-jerk"]
    assert "fig-collision-jerk.png" in cj and "fig-collision-jerk.pdf" in cj


# -- numbers equal those computed from the episode files -----------------------------


def episodes_of(manifest: str) -> list[dict[str, str]]:
    return read_csv(Path(manifest).parent / "episodes.csv")


def col(rows, name, only_success=False):
    out = []
    for r in rows:
        if only_success and r["success"] not in ("1", "True", "true"):
            continue
        v = r[name].strip()
        if v.lower() in ("", "nan"):
            continue
        out.append(float(v))
    return np.array(out)


def med_iqr(x):
    q25, q50, q75 = np.percentile(x, [25, 50, 75])
    return q50, q75 - q25


def close(a, b):
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def test_pick_numbers_equal_the_episode_files(reports):
    cfg, written = reports["table-real-pick"]
    rows = read_csv(written["table-real-pick.csv"])
    md = written["table-real-pick.md"].read_text()
    assert [r["key"] for r in rows] == [a.kind for a in cfg.action_spaces] + ["scripted_pick"]
    for r in rows:
        eps = episodes_of(r["manifest"])
        succ = np.array([float(e["success"]) for e in eps])
        p = succ.mean()
        expect = {
            "success": (100 * p, 100 * math.sqrt(p * (1 - p) / len(succ))),
            "time_to_success_s": med_iqr(col(eps, "time_to_success_s", only_success=True)) if p > 0 else (math.nan, math.nan),
            "cube_collision_steps": med_iqr(col(eps, "cube_collision_steps")),
            "jerk_mean": med_iqr(col(eps, "jerk_mean")),
        }
        assert int(r["n"]) == len(eps) == 12
        for m, (v, s) in expect.items():
            assert close(float(r[f"{m}_value"]), v), (r["key"], m)
            assert close(float(r[f"{m}_spread"]), s), (r["key"], m)
        # the Markdown shows the same numbers, rounded
        line = next(l for l in md.splitlines() if l.startswith(f"| {r['row']} |"))
        assert f"{expect['success'][0]:.2f} ± {expect['success'][1]:.2f}" in line
        assert f"{expect['jerk_mean'][0]:.2f} ± {expect['jerk_mean'][1]:.2f}" in line
        # the paper's value beside it
        paper = cfg.reported[r["key"]]["success"]
        assert paper in line
    dx = next(r for r in rows if r["key"] == "ee_pose_increment")
    assert dx["success_value"].startswith("41.666") and dx["success_spread"].startswith("14.23")  # = the paper's 5/12


def test_push_numbers_equal_the_episode_files(reports):
    cfg, written = reports["table-real-push"]
    rows = read_csv(written["table-real-push.csv"])
    assert len(rows) == 4
    for r in rows:
        eps = episodes_of(r["manifest"])
        for m in ("pushed_distance_m", "pushed_distance_proxy_m", "net_displacement_m", "cube_collision_steps", "jerk_mean"):
            v, s = med_iqr(col(eps, m))
            assert close(float(r[f"{m}_value"]), v) and close(float(r[f"{m}_spread"]), s), (r["key"], m)
        assert r["pushed_distance_m_paper_value"] == str(S.parse_reported(cfg.reported[r["key"]]["pushed_distance_m"])[0])


def test_stats_table_mean_se_and_bootstrap(reports):
    _, written = reports["table-real-pick"]
    rows = read_csv(written["table-real-pick-stats.csv"])
    jv = next(r for r in rows if r["key"] == "joint_velocity" and r["metric_key"] == "jerk_mean")
    x = col(episodes_of(jv["manifest"]), "jerk_mean")
    assert close(float(jv["mean_se_mean"]), x.mean())
    assert close(float(jv["mean_se_se"]), x.std(ddof=1) / math.sqrt(x.size))
    res = st.bootstrap((x,), np.median, n_resamples=S.BOOTSTRAP_RESAMPLES, method="percentile",
                       random_state=np.random.default_rng(S.BOOTSTRAP_SEED))
    assert close(float(jv["ci_low"]), res.confidence_interval.low)
    assert close(float(jv["ci_high"]), res.confidence_interval.high)
    assert float(jv["ci_low"]) <= float(jv["headline_value"]) <= float(jv["ci_high"])
    for r in rows:  # every reported row has a CI for every metric with >= 2 values
        if int(r["n"]) >= 2:
            assert not math.isnan(float(r["ci_low"])), (r["key"], r["metric_key"])


def test_training_final_table_iqm(reports):
    _, written = reports["fig-pick-sim"]
    rows = {r["key"]: r for r in read_csv(written["fig-pick-sim-final.csv"])}
    for space in rows:
        finals = []
        for seed in (0, 1, 2):
            m = read_csv(MINI / "fig-pick-sim" / "train" / space / f"seed{seed}" / "metrics.csv")
            finals.append(float(m[-1]["eval/episode_reward"]))
        assert close(float(rows[space]["episode_reward_iqm_value"]), st.trim_mean(finals, 0.25))
        med = np.median(finals)
        expect_seed = int(np.argmin(np.abs(np.array(finals) - med)))
        assert int(rows[space]["episode_reward_median_run"]) == expect_seed


def test_push_training_curves_leave_out_the_zero_success_panel(reports):
    _, written = reports["fig-push-sim"]
    assert "success" in written["index.md"].read_text() and "left out" in written["index.md"].read_text()
    # ...and show the pushed distance instead (push's measure); pick, which has a success flag, does not
    assert "pushed distance" in written["index.md"].read_text()
    assert "pushed_distance" in written["fig-push-sim-final.csv"].read_text()
    assert "pushed distance" not in reports["fig-pick-sim"][1]["index.md"].read_text()


@pytest.mark.parametrize("exp", ["fig-pick-sim", "fig-push-sim", "fig-collision-jerk"])
def test_findings_table_rests_on_the_final_values(reports, exp):
    """One row per finding (and source), its values the final table's IQMs and CIs; an
    ordering's verdict ("does not hold" or not) recomputed here from the final table."""
    cfg, written = reports[exp]
    assert f"{exp}-findings.md" in written["index.md"].read_text()
    rows = read_csv(written[f"{exp}-findings.csv"])
    sources = cfg.sources or [exp]
    assert [(r["key"], r.get("source", exp)) for r in rows] == [(f"F{i + 1}", s) for i in range(len(cfg.findings)) for s in sources]
    final = {(r.get("source", exp), r["key"]): r for r in read_csv(written[f"{exp}-final.csv"])}
    spaces = [a.kind for a in cfg.action_spaces]
    for r in rows:
        f = cfg.findings[int(r["key"][1:]) - 1]
        k = f.metric.split("/")[-1]
        iqm = {}
        for s in spaces:
            fin = final[(r.get("source", exp), s)]
            for field in ("value", "ci_low", "ci_high"):
                assert close(float(r[f"{s}_{'iqm' if field == 'value' else field}"]), float(fin[f"{k}_iqm_{field}"])), (r["key"], s)
            assert r[f"{s}_seeds"] == fin["seeds"]
            iqm[s] = float(fin[f"{k}_iqm_value"])
        assert r["text"] == f.text and r["where"] == f.where and r["metric_column"] == f.metric
        if f.claim == "within":
            kept = all(f.range[0] <= iqm[s] <= f.range[1] for s in f.groups[0])
        else:
            named = [s for g in f.groups for s in g]
            order = [list(g) for g in f.groups] + [[s for s in spaces if s not in named]]
            sign = 1 if f.claim == "ascending" else -1
            kept = all(sign * iqm[a] < sign * iqm[b] for i, g in enumerate(order) for h in order[i + 1:] for a in g for b in h)
        assert r["verdict"].startswith("holds" if kept else "does not hold"), (r["key"], r["verdict"], iqm)


def test_the_printed_report_includes_the_findings(tmp_path, capsys):
    from actionbench.plugins.report.report import report_command

    report_command("fig-push-sim", MINI, tmp_path / "o")
    out = capsys.readouterr().out
    assert "the paper's findings checked on the final values" in out
    # push mini: dx's final returns (40, 55) against v's (50, 62): dq and dx are not both above v
    assert "| F1 | episodic return | {δq, δx} > {v, ẋ} |" in out and "does not hold | δx 47.50 ≤ v 56.00 |" in out


# -- seed selection -------------------------------------------------------------------


def test_seed_selection_picks_the_better_real_success(reports):
    _, written = reports["table-real-pick"]
    chosen = {r["key"]: r["seed"] for r in read_csv(written["table-real-pick.csv"])}
    # dx: the 2nd training seed (0) has 5/12 > 4/12; xdot: seed 2 has 1/12 > 0/12;
    # dq: 12/12 both, the tie goes to the better final training return (seed 1: 210 > 200);
    # v: seed 0 (12/12) over seed 2 (11/12)
    assert chosen == {"ee_pose_increment": "0", "ee_pose_velocity": "2", "joint_position_increment": "1",
                      "joint_velocity": "0", "scripted_pick": "nan"}
    seeds = read_csv(written["table-real-pick-seeds.csv"])
    dq = [r for r in seeds if r["key"] == "joint_position_increment"]
    assert [r["seed"] for r in dq] == ["0", "1", "nan"]  # two seeds then the IQM row
    assert dq[1]["chosen"].startswith("✓") and "tie" in dq[1]["chosen"] and not dq[0]["chosen"]
    assert [r["train_rank"] for r in dq[:2]] == ["2", "1"]
    iqm = dq[2]
    assert close(float(iqm["jerk_mean"]), st.trim_mean([float(dq[0]["jerk_mean"]), float(dq[1]["jerk_mean"])], 0.25))
    import json

    sel = json.loads(written["manifest.json"].read_text())["selection"]
    assert sel["ee_pose_increment"]["seed"] == 0 and sorted(sel["ee_pose_increment"]["top_k_by_training_return"]) == [0, 2]


def test_push_selection_is_the_best_training_seed(reports):
    _, written = reports["table-real-push"]
    chosen = {r["key"]: int(r["seed"]) for r in read_csv(written["table-real-push.csv"])}
    assert chosen == {"ee_pose_increment": 1, "ee_pose_velocity": 0, "joint_position_increment": 0, "joint_velocity": 1}


def test_selection_rule_unit():
    from actionbench.plugins.report.protocol_tables import select_seed

    assert select_seed({3: 50.0, 7: 75.0}, {3: 200.0, 7: 100.0}) == 7  # real success decides
    assert select_seed({3: 100.0, 7: 100.0}, {3: 100.0, 7: 200.0}) == 7  # tie: training return
    assert select_seed({3: 100.0, 7: 100.0}, {}) == 3  # tie, no training data: the lower seed
    assert select_seed({1: 0.104, 4: 0.405}, {}) == 4  # push: the larger median distance
    assert select_seed({1: math.nan, 4: 0.0}, {}) == 4  # NaN never wins


def test_episode_tables_from_before_net_displacement_still_read(tmp_path):
    """An episodes.csv written before ``net_displacement_m`` existed (a later column) reads,
    that column as NaN ("not measured"), in the report and when a reproduce resumes; a table
    without a column that was always there is still an error naming it."""
    from actionbench.plugins.report.reproduce import read_done_episodes
    from actionbench.plugins.report.results_io import read_episodes

    src = MINI / "table-real-push/eval/twin/joint_velocity-seed1/episodes.csv"
    rows = read_csv(src)
    old = tmp_path / "episodes.csv"

    def write_without(*cols):
        with open(old, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=[c for c in rows[0] if c not in cols], extrasaction="ignore", lineterminator="\n")
            w.writeheader()
            w.writerows(rows)

    write_without("net_displacement_m")
    eps = read_episodes(old)
    assert len(eps["net_displacement_m"]) == len(rows) and np.all(np.isnan(eps["net_displacement_m"]))
    assert np.allclose(eps["pushed_distance_m"], [float(r["pushed_distance_m"]) for r in rows])
    assert all(r["net_displacement_m"] == "nan" for r in read_done_episodes(old))
    write_without("pushed_distance_m")
    with pytest.raises(ResultsError, match="pushed_distance_m"):
        read_episodes(old)
    with pytest.raises(ResultsError, match="pushed_distance_m"):
        read_done_episodes(old)


def test_real_backend_push_selects_by_the_proxy_distance(tmp_path):
    """On the real robot only the EE-displacement proxy exists: it decides between seeds."""
    src = MINI / "table-real-push/eval/twin"
    real = tmp_path / "table-real-push/eval/real"
    shutil.copytree(src, real)
    shutil.copytree(real / "joint_velocity-seed1", real / "joint_velocity-seed0")
    for ep in real.glob("*/episodes.csv"):
        rows = read_csv(ep)
        for r in rows:
            r["pushed_distance_m"] = "nan"
            if ep.parent.name == "joint_velocity-seed0":
                r["pushed_distance_proxy_m"] = str(2 * float(r["pushed_distance_proxy_m"]))
        with open(ep, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
    cfg, _ = load_experiment("table-real-push")
    written = build_report(cfg, tmp_path, tmp_path / "out")  # the only backend present: real
    rows = {r["key"]: r for r in read_csv(written["table-real-push.csv"])}
    assert rows["joint_velocity"]["seed"] == "0" and rows["joint_velocity"]["pushed_distance_m_value"] == "nan"
    assert "real" in written["table-real-push.md"].read_text().splitlines()[0]
    seeds = read_csv(written["table-real-push-seeds.csv"])
    assert any("proxy" in r["chosen"] for r in seeds if r["key"] == "joint_velocity")


def test_training_runs_can_live_in_another_tree(tmp_path):
    """`reproduce --checkpoints DIR --out OTHER`: the seeds table reads the final training
    returns from DIR (training_root), not from the evaluation's tree."""
    shutil.copytree(MINI / "table-real-push", tmp_path / "table-real-push")
    cfg, _ = load_experiment("table-real-push")
    alone = read_csv(build_report(cfg, tmp_path, tmp_path / "a")["table-real-push-seeds.csv"])
    assert all(r["train_return"] in ("", "nan") for r in alone)
    linked = read_csv(build_report(cfg, tmp_path, tmp_path / "b", training_root=MINI)["table-real-push-seeds.csv"])
    assert all(r["train_return"] not in ("", "nan") for r in linked)
    from actionbench.plugins.report.seed_rank import last_periodic_return as final_return

    r = next(r for r in linked if r["key"] == "joint_velocity")
    run = MINI / "fig-push-sim" / "train" / "joint_velocity" / f"seed{r['seed']}"
    assert float(r["train_return"]) == pytest.approx(final_return(run), abs=1e-6)


def test_without_training_results_ties_go_to_the_lower_seed(tmp_path):
    shutil.copytree(MINI / "table-real-pick", tmp_path / "table-real-pick")
    cfg, path = load_experiment("table-real-pick")
    written = build_report(cfg, tmp_path, tmp_path / "out")
    chosen = {r["key"]: r["seed"] for r in read_csv(written["table-real-pick.csv"])}
    assert chosen["joint_position_increment"] == "0"
    assert "lower seed" in written["table-real-pick-seeds.md"].read_text()


# -- broken results -------------------------------------------------------------------


def _broken(tmp_path, exp="table-real-pick"):
    shutil.copytree(MINI / exp, tmp_path / exp)
    return tmp_path


PICK_RUN = Path("table-real-pick/eval/twin/joint_velocity-seed0")


def _drop_column(p: Path, name: str):
    rows = list(csv.reader(p.read_text().splitlines()))
    i = rows[0].index(name)
    p.write_text("\n".join(",".join(r[:i] + r[i + 1:]) for r in rows) + "\n")


def _set_value(p: Path, name: str, value: str):
    rows = list(csv.reader(p.read_text().splitlines()))
    rows[3][rows[0].index(name)] = value
    p.write_text("\n".join(",".join(r) for r in rows) + "\n")


CASES = {
    "no DONE": (lambda d: (d / PICK_RUN / "DONE").unlink(), PICK_RUN / "DONE", "unfinished"),
    "missing column": (lambda d: _drop_column(d / PICK_RUN / "episodes.csv", "jerk_mean"), PICK_RUN / "episodes.csv", "jerk_mean"),
    "unparsable value": (lambda d: _set_value(d / PICK_RUN / "episodes.csv", "jerk_mean", "fast"), PICK_RUN / "episodes.csv", "line 4"),
    "bad success": (lambda d: _set_value(d / PICK_RUN / "episodes.csv", "success", "maybe"), PICK_RUN / "episodes.csv", "success"),
    "empty table": (lambda d: (d / PICK_RUN / "episodes.csv").write_text((d / PICK_RUN / "episodes.csv").read_text().splitlines()[0] + "\n"),
                    PICK_RUN / "episodes.csv", "empty"),
    "no episodes file": (lambda d: (d / PICK_RUN / "episodes.csv").unlink(), PICK_RUN / "episodes.csv", "missing"),
    "ragged row": (lambda d: (d / PICK_RUN / "episodes.csv").open("a").write("1,2,3\n"), PICK_RUN / "episodes.csv", "fields"),
    "bad manifest": (lambda d: (d / PICK_RUN / "manifest.json").write_text("{not json"), PICK_RUN / "manifest.json", "JSON"),
    "no results": (lambda d: shutil.rmtree(d / "table-real-pick"), Path("table-real-pick/eval"), "reproduce"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_broken_results_name_the_file(tmp_path, case):
    root = _broken(tmp_path)
    breaker, culprit, words = CASES[case]
    breaker(root)
    cfg, _ = load_experiment("table-real-pick")
    with pytest.raises(ResultsError) as exc:
        build_report(cfg, root, tmp_path / "out")
    assert str(root / culprit) in str(exc.value) and words in str(exc.value)


def test_broken_training_metrics_name_the_file(tmp_path):
    root = _broken(tmp_path, "fig-pick-sim")
    run = root / "fig-pick-sim/train/joint_velocity/seed1"
    _drop_column(run / "metrics.csv", "eval/episode_reward")
    cfg, _ = load_experiment("fig-pick-sim")
    with pytest.raises(ResultsError, match="eval/episode_reward") as exc:
        build_report(cfg, root, tmp_path / "out")
    assert str(run / "metrics.csv") in str(exc.value)
    (run / "DONE").unlink()
    with pytest.raises(ResultsError, match="DONE"):
        build_report(cfg, root, tmp_path / "out")


def test_missing_row_and_foreign_config_hash_are_noted(tmp_path):
    import json

    root = _broken(tmp_path)
    for d in (root / "table-real-pick/eval/twin").glob("ee_pose_velocity-seed*"):
        shutil.rmtree(d)
    m = root / PICK_RUN / "manifest.json"
    m.write_text(json.dumps({**json.loads(m.read_text()), "config_hash": "000000000000"}))
    cfg, _ = load_experiment("table-real-pick")
    written = build_report(cfg, root, tmp_path / "out")
    rows = {r["key"]: r for r in read_csv(written["table-real-pick.csv"])}
    assert rows["ee_pose_velocity"]["n"] == "0" and rows["ee_pose_velocity"]["success_value"] == "nan"
    for name in ("index.md", "table-real-pick.md"):
        text = written[name].read_text()
        assert "not evaluated" in text and "000000000000" in text


def test_cli_prints_the_error_without_a_traceback(tmp_path):
    root = _broken(tmp_path)
    (root / PICK_RUN / "DONE").unlink()
    res = CliRunner().invoke(cli, ["report", "table-real-pick", "--results", str(root), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "error:" in res.output and str(root / PICK_RUN / "DONE") in res.output and "Traceback" not in res.output


# -- tab-action-scaling: the fairness report -------------------------------------------


def test_action_scaling_has_the_paper_values_and_physical_meaning(reports):
    cfg, written = reports["tab-action-scaling"]
    rows = {r["key"]: r for r in read_csv(written["tab-action-scaling.csv"])}
    paper = {"ee_pose_increment": (0.05, 0.02, 0.05, 0.02), "ee_pose_velocity": (0.05, 0.01, 0.05, 0.01),
             "joint_position_increment": (0.05, 0.06, 0.05, 0.05), "joint_velocity": (1.0, 0.20, 1.0, 0.15)}
    for space, values in paper.items():
        for k, v in zip(("pick_sim", "pick_real", "push_sim", "push_real"), values):
            assert float(rows[space][f"{k}_paper"]) == v and float(rows[space][k]) == v, (space, k)
        assert rows[space]["match"] == "✓"
    units = {(r["key"], r["setting_key"]): r for r in read_csv(written["tab-action-scaling-units.csv"])}
    assert len(units) == 16
    assert "joint: 0.2 rad/s = 0.008 rad/step" in units[("joint_velocity", "pick_real")]["meaning"]
    assert "joint: 0.15 rad/s = 0.006 rad/step" in units[("joint_velocity", "push_real")]["meaning"]
    assert "joint: 1 rad/s = 0.04 rad/step" in units[("joint_velocity", "pick_sim")]["meaning"]
    assert "joint: 0.06 rad/step = 1.5 rad/s" in units[("joint_position_increment", "pick_real")]["meaning"]
    assert "translation: 0.02 m/step = 0.5 m/s" in units[("ee_pose_increment", "pick_real")]["meaning"]
    assert "EE x ≥ 0.45 m" in units[("ee_pose_increment", "pick_real")]["meaning"]
    assert "translation: 0.01 m/step = 0.25 m/s" in units[("ee_pose_velocity", "pick_real")]["meaning"]
    assert "translation: 0.05 m/step = 1.25 m/s" in units[("ee_pose_velocity", "push_sim")]["meaning"]
    assert math.isclose(float(units[("ee_pose_increment", "pick_sim")]["ee_step"]), 0.05)
    assert math.isclose(float(units[("ee_pose_velocity", "pick_real")]["ee_speed"]), 0.25)
    # joint spaces: EE translation from FK, smaller for the real scales
    assert 0 < float(units[("joint_velocity", "pick_real")]["ee_step"]) < float(units[("joint_velocity", "pick_sim")]["ee_step"])


def test_action_scaling_cli_prints_the_units_without_results(tmp_path):
    res = CliRunner().invoke(cli, ["report", "tab-action-scaling", "--results", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert "What a unit action means physically" in res.output and "0.2 rad/s = 0.008 rad/step" in res.output
    assert (tmp_path / "o" / "index.md").exists() and not (tmp_path / "nothing").exists()


# -- statistics -----------------------------------------------------------------------


def test_stats_functions():
    assert math.isclose(S.binomial_se([1] * 5 + [0] * 7) * 100, 14.2319, rel_tol=1e-4)  # the paper's 41.67 ± 14.23
    assert S.binomial_se([1] * 12) == 0.0
    assert S.median_iqr([1, 2, 3, 4, 100]) == (3.0, 2.0)
    assert S.iqm([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx(4.5)
    assert S.parse_reported("41.67 ± 14.23") == (41.67, 14.23)
    assert S.parse_reported("100 ± 0.00") == (100.0, 0.0)
    assert S.parse_reported(0.05)[0] == 0.05 and math.isnan(S.parse_reported("--")[0])
    with pytest.raises(ValueError):
        S.parse_reported("about 3")
    x = np.random.default_rng(0).normal(size=12)
    assert S.bootstrap_ci(x) == S.bootstrap_ci(x)  # seeded
    assert S.bootstrap_ci([2.0, 2.0, 2.0]) == (2.0, 2.0)
    assert all(math.isnan(v) for v in S.bootstrap_ci([1.0]))
    s = S.summarize([1, 0, 1, 1], S.MEAN_BINOMIAL, scale=100)
    assert s.value == 75.0 and math.isclose(s.spread, 100 * math.sqrt(0.75 * 0.25 / 4)) and s.n == 4
    s = S.summarize([3.0, math.nan, 1.0, 2.0])
    assert (s.n, s.value, s.spread) == (3, 2.0, 1.0)
    assert S.median_run([10.0, 50.0, 30.0, 31.0], ["a", "b", "c", "d"]) in ("c", "d")
    assert S.median_run([1.0, 2.0, 9.0]) == 1
    assert S.fmt_pm(-0.0001, 0.0, 2) == "0.00 ± 0.00" and S.fmt_pm(math.nan, 1.0, 2) == "–"


def test_seed_band_is_the_quartiles_across_seeds_at_the_shared_steps():
    from actionbench.plugins.report.figures import Run, seed_band

    steps = np.array([0.0, 1e6, 2e6, 3e6])
    runs = [Run("v", i, steps, {"m": np.array([0.0, 1.0, 2.0, 3.0]) * (i + 1)}) for i in range(4)]
    assert seed_band(runs[:2], "m") is None  # two seeds: no band
    at, q25, q50, q75 = seed_band(runs, "m")
    assert at.tolist() == steps.tolist()
    assert q50.tolist() == [0.0, 2.5, 5.0, 7.5] and q25[-1] == pytest.approx(5.25) and q75[-1] == pytest.approx(9.75)
    # a run cut short (or missing an evaluation) limits the band to the steps every run has
    runs[3] = Run("v", 3, steps[:3], {"m": np.array([0.0, 4.0, np.nan])})
    at, _, q50, _ = seed_band(runs, "m")
    assert at.tolist() == [0.0, 1e6] and q50.tolist() == [0.0, 2.5]


def test_recorded_results_match_the_generator(tmp_path):
    """tests/data/results-mini is what make_results_mini.py writes (episode and metric files)."""
    subprocess.run([sys.executable, str(DATA / "make_results_mini.py"), str(tmp_path / "mini")], check=True, capture_output=True)
    for p in sorted(MINI.rglob("*.csv")):
        q = tmp_path / "mini" / p.relative_to(MINI)
        assert q.read_bytes() == p.read_bytes(), p
    assert sum(p.stat().st_size for p in MINI.rglob("*") if p.is_file()) < 200_000


def test_a_flat_episode_length_is_left_out_and_a_varying_one_kept():
    """push never ends early: its length panel would be a flat line at 200 (noted, left out);
    pick's episodes end at success, so its length is a curve worth drawing."""
    from types import SimpleNamespace

    from actionbench.plugins.report.curves import _curve_metrics

    def runs(lengths):
        m = {"eval/episode_reward": np.array([1.0, 2.0]), "eval/episode_success": np.array([0.0, 0.5]),
             "eval/episode_length": np.array(lengths), "eval/pushed_distance": np.array([0.0, 0.1])}
        return {"joint_velocity": [SimpleNamespace(metrics=m)]}

    rep = SimpleNamespace(notes=[])
    assert "eval/episode_length" not in _curve_metrics(None, runs([200.0, 200.0]), rep)
    assert any("200 in every evaluation" in n for n in rep.notes)
    rep = SimpleNamespace(notes=[])
    assert "eval/episode_length" in _curve_metrics(None, runs([150.0, 40.0]), rep) and not rep.notes
