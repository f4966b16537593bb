"""The results committed with the package are the ones its shipped policies and training
records give: a retrained policy shipped without its record, or a record changed without
regenerating the report the README shows, fails here.

- every shipped policy comes from the last evaluation of a record in ``docs/runs/seed0/``,
  and the shipped seeds of each action space are its best records by final return, in order;
- ``docs/reports/<figure>/`` rebuilds, from those records, into the same tables;
- ``docs/reports/<table>/`` holds trials of exactly the shipped policies (the same identity
  ``reproduce`` checks before it reuses a folder), and its report rebuilds the same tables.
"""

import csv
import json
from pathlib import Path

import pytest

from actionbench.core.experiments import load_experiment
from actionbench.plugins.report.reproduce import backend_for, extra_runs, run_identity, trained_runs
from actionbench.plugins.training.checkpoints import read_npz

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "docs" / "runs" / "seed0"
REPORTS = ROOT / "docs" / "reports"
FIGURES = ["fig-pick-sim", "fig-push-sim", "fig-collision-jerk"]
TABLES = ["table-real-pick", "table-real-push"]


def _shipped():
    out = []
    for exp in TABLES:
        cfg, _ = load_experiment(exp)
        out += [pytest.param(r, id=f"{exp}-{r.name}") for r in trained_runs(cfg, "shipped", None)[0]]
    return out


@pytest.mark.parametrize("run", _shipped())
def test_each_shipped_policy_is_the_last_evaluation_of_its_record(run):
    _, meta = read_npz(run.checkpoint)
    src = meta["source"]
    record = RECORDS / src["experiment"] / "train" / src["action_space"] / f"seed{src['seed']}"
    manifest = json.loads((record / "manifest.json").read_text())
    assert manifest["config_hash"] == src["config_hash"], f"{run.checkpoint}: trained under another config than {record}"
    with open(record / "metrics.csv", newline="") as f:
        steps = [int(float(row["step"])) for row in csv.DictReader(f)]
    assert steps[-1] == src["env_steps"], (
        f"{run.checkpoint} is from step {src['env_steps']}, its record {record} ends at {steps[-1]}")


@pytest.mark.parametrize("exp", TABLES)
def test_shipped_seeds_are_the_best_ranked_records(exp):
    """The shipped seeds of each action space, in their order, are the top SHIPPED_SEEDS of its
    records by final return (what ``benchmarks/gpu/ingest.py --ship`` writes)."""
    from actionbench.plugins.report.seed_rank import rank_runs
    from actionbench.plugins.training.checkpoints import SHIPPED_SEEDS, read_meta, shipped_policies

    cfg, _ = load_experiment(exp)
    for a in cfg.action_spaces:
        files = shipped_policies(cfg.task.kind, a.kind)
        ranked, _ = rank_runs(RECORDS, cfg.training, a.kind)
        assert [read_meta(p)["source"]["seed"] for p in files] == [s.seed for s in ranked[:SHIPPED_SEEDS]], (
            f"{cfg.task.kind}/{a.kind}: shipped seeds differ from the best records "
            f"({', '.join(f'seed {s.seed}: {s.describe()}' for s in ranked[:SHIPPED_SEEDS])}): "
            f"ingest the tarballs of the best seeds with --ship")


def _tables(folder: Path) -> dict[str, list[dict]]:
    """Every CSV of a report, without the column that names where the report was written."""
    out = {}
    for path in sorted(folder.glob("*.csv")):
        with open(path, newline="") as f:
            out[path.name] = [{k: v for k, v in row.items() if k != "manifest"} for row in csv.DictReader(f)]
    return out


def _rebuild(exp: str, results: Path, out: Path, monkeypatch, **kw) -> dict[str, list[dict]]:
    from actionbench.plugins.report.report import report_command

    monkeypatch.chdir(ROOT)  # the committed reports were written from the repo root
    report_command(exp, results, out, **kw)
    return _tables(out)


@pytest.mark.parametrize("exp", FIGURES)
def test_committed_figure_report_is_current(exp, tmp_path, monkeypatch):
    committed = _tables(REPORTS / exp)
    assert committed, f"docs/reports/{exp}/ has no tables"
    assert (REPORTS / exp / "index.md").exists()
    assert _rebuild(exp, RECORDS, tmp_path / exp, monkeypatch, partial=True) == committed, (
        f"docs/reports/{exp}/ is stale: actionbench report {exp} --results docs/runs/seed0 --partial "
        f"--out docs/reports/{exp}")


@pytest.mark.parametrize("exp", TABLES)
def test_committed_table_report_holds_trials_of_the_shipped_policies(exp, tmp_path, monkeypatch):
    cfg, _ = load_experiment(exp)
    backend = backend_for(cfg, "twin")
    runs = trained_runs(cfg, "shipped", None)[0] + extra_runs(cfg)
    fresh = f"actionbench reproduce {exp} --out docs/reports"
    for run in runs:
        folder = REPORTS / exp / "eval" / "twin" / run.name
        assert (folder / "DONE").exists(), f"{folder}: no finished trials ({fresh})"
        identity = json.loads((folder / "manifest.json").read_text())["identity"]
        assert identity == run_identity(cfg, run, backend), f"{folder}: trials of another policy or config ({fresh})"
    # and nothing else: a folder of a policy no longer shipped would count as one more evaluated seed
    on_file = {p.name for p in (REPORTS / exp / "eval" / "twin").iterdir() if not p.name.startswith(".")}
    assert on_file == {r.name for r in runs}, f"docs/reports/{exp}/eval/twin/: {sorted(on_file - {r.name for r in runs})} " \
        f"are trials of policies no longer shipped ({fresh} sets them aside)"
    assert _rebuild(exp, REPORTS, tmp_path / exp, monkeypatch) == _tables(REPORTS / exp / "report"), (
        f"docs/reports/{exp}/report/ does not match its trials ({fresh})")


def _study_final_success(space: str) -> list[float]:
    """The final evaluations' success rates of the pick runs of ``space`` trained under the
    task's current revision (the ten-seed study's runs), as the seed ranking reads them."""
    from actionbench.plugins.report.seed_rank import FINAL_EVAL, rank_runs

    ranked, _ = rank_runs(RECORDS, "fig-pick-sim", space)
    return [s.success_rate for s in ranked if s.current_revision and s.basis == FINAL_EVAL]


def test_readme_pick_success_row_is_the_committed_final_evaluation():
    """The README's pick sim row quotes, per action space, the median final evaluation of the
    study's runs under the current pick rule where there are any, else the final evaluation of
    the shipped policy committed beside the figure report."""
    import statistics

    from actionbench.core.registry import get_registry

    row = next(line for line in (ROOT / "README.md").read_text().splitlines()
               if line.startswith("| pick, sim success") and "final evaluation" in line)
    quoted = [float(cell.split()[0]) for cell in row.strip("|").split("|")[1:5]]  # dx, xdot, dq, v
    summaries = json.loads((REPORTS / "fig-pick-sim" / "final-eval" / "final-eval.json").read_text())
    rate = {s["action_space"]: s["pooled"]["success"]["rate"] for s in summaries}
    order = ["ee_pose_increment", "ee_pose_velocity", "joint_position_increment", "joint_velocity"]
    expected = []
    for a in order:
        study = _study_final_success(a)
        expected.append(round(statistics.median(study) if study else rate[a], 3))
        if study:  # the row says how many seeds that median stands on
            symbol = get_registry().get("action_space", a).symbol  # the README's column names
            said = f"{symbol}: 1 seed" if len(study) == 1 else f"{symbol}: median of {len(study)} seeds"
            assert said in row, (a, said, row)
    assert quoted == expected, (quoted, expected)


@pytest.mark.parametrize("exp", ["fig-pick-sim", "fig-push-sim"])
def test_figure_report_index_links_its_final_evaluation(exp):
    assert (REPORTS / exp / "final-eval" / "final-eval.md").exists()
    assert "](final-eval/final-eval.md)" in (REPORTS / exp / "index.md").read_text(), (
        f"docs/reports/{exp}/index.md does not link final-eval/ (actionbench report {exp} --results docs/runs/seed0 "
        f"--partial --out docs/reports/{exp})")


def test_committed_study_ledger_is_current(tmp_path):
    """docs/runs/study.csv and docs/study.md are what ``benchmarks/study_ledger.py`` writes from
    the committed records: a run ingested without rebuilding the ledger fails here."""
    from _scripts import load_script

    ledger = load_script("benchmarks/study_ledger.py")
    assert ledger.main(["--records", str(RECORDS), "--out", str(tmp_path / "study.csv"),
                        "--page", str(tmp_path / "study.md")]) == 0
    fix = "python benchmarks/study_ledger.py"
    assert (tmp_path / "study.csv").read_text() == (ROOT / "docs" / "runs" / "study.csv").read_text(), fix
    assert (tmp_path / "study.md").read_text() == (ROOT / "docs" / "study.md").read_text(), fix
