"""Evaluation values bit-identical across action spaces (plugins/report/coincidence.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from actionbench.core.experiments import load_experiment
from actionbench.core.results import METRIC_COLUMNS
from actionbench.plugins.report.coincidence import coincidences
from actionbench.plugins.report.context import Report
from actionbench.plugins.report.curves import load_training
from actionbench.plugins.report.figures import Run

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "docs" / "runs" / "seed0"
EVAL_METRICS = [m for m in METRIC_COLUMNS if m.startswith("eval/")]
STEPS = np.arange(6.0) * 1e6


def _run(space, values, seed=0, metric="eval/episode_reward"):
    return Run(space, seed, STEPS, {"step": STEPS, metric: np.asarray(values, dtype=float)})


def _committed(exp, records=RECORDS):
    cfg, _ = load_experiment(exp)
    rep = Report(cfg, None, records, ROOT / "unused")
    rep.allow_partial = True
    return load_training(cfg, records, rep)


def _revision0_pick_records(tmp_path: Path) -> Path:
    """The seed-0 pick runs trained under task revision 0, wherever the repo keeps them now:
    in the records, or moved aside (docs/runs/superseded/revision1-*) when the study's run of
    the same seed replaced them (the revision as the seed ranking reads it)."""
    from actionbench.plugins.report.seed_rank import rank_runs

    cfg, _ = load_experiment("fig-pick-sim")
    homes = [RECORDS, *sorted((ROOT / "docs" / "runs" / "superseded").glob("revision1-*"))]
    for home in homes:
        for a in cfg.action_spaces:
            for run in rank_runs(home, "fig-pick-sim", a.kind)[0]:
                if run.seed == 0 and run.revision == 0:
                    link = tmp_path / "fig-pick-sim" / "train" / a.kind / "seed0"
                    link.parent.mkdir(parents=True, exist_ok=True)
                    link.symlink_to(run.run_dir, target_is_directory=True)
    return tmp_path


def test_the_committed_pick_records_show_the_guided_start_artefact_and_push_none(tmp_path):
    """The seed-0 pick runs trained under task revision 0 were evaluated with guided starts
    counted as failures: their success is the reset draw's, the same in several spaces at most
    evaluations; every other metric, and every push metric, differs between the spaces."""
    records = _revision0_pick_records(tmp_path)
    assert len(list((records / "fig-pick-sim" / "train").iterdir())) == 4  # one per action space
    pick = coincidences(_committed("fig-pick-sim", records), EVAL_METRICS)
    assert [c.metric for c in pick] == ["eval/episode_success"]
    assert len(pick[0].spaces) >= 3 and pick[0].coincident >= 0.5 * pick[0].compared
    assert coincidences(_committed("fig-push-sim"), EVAL_METRICS) == []


def test_distinct_values_and_values_at_the_observed_edges_are_not_reported():
    runs = {"a": [_run("a", [0, 1, 2, 3, 4, 9])], "b": [_run("b", [0, 1.5, 2.5, 3.5, 4.5, 9])]}
    assert coincidences(runs, ["eval/episode_reward"]) == []  # equal only at 0 and 9, the range's ends
    other_seed = {"a": [_run("a", [0, 1, 2, 3, 4, 9], seed=0)], "b": [_run("b", [0, 1, 2, 3, 4, 9], seed=1)]}
    assert coincidences(other_seed, ["eval/episode_reward"]) == []  # different seeds draw different worlds


def test_a_metric_equal_in_two_spaces_at_most_evaluations_is_reported():
    runs = {"a": [_run("a", [0, 1, 2, 3, 4, 9])], "b": [_run("b", [0, 1, 2, 3.5, 4, 9])],
            "c": [_run("c", [0, 5, 6, 7, 8, 9])]}
    (c,) = coincidences(runs, ["eval/episode_reward", "eval/episode_success"])  # success: not in these runs
    assert (c.metric, c.spaces, c.coincident, c.compared) == ("eval/episode_reward", ("a", "b"), 3, 4)
    assert "bit-identical" in c.note("fig-x") and "fig-x" in c.note("fig-x")
    assert coincidences(runs, ["eval/episode_reward"], min_evaluations=4) == []
    nan = {"a": [_run("a", [np.nan] * 6)], "b": [_run("b", [np.nan] * 6)]}
    assert coincidences(nan, ["eval/episode_reward"]) == []


@pytest.mark.parametrize("exp", ["fig-pick-sim"])
def test_the_report_warns_of_it(exp, tmp_path, monkeypatch, capsys):
    from actionbench.plugins.report.report import report_command

    monkeypatch.chdir(ROOT)
    report_command(exp, _revision0_pick_records(tmp_path / "records"), tmp_path / exp, partial=True)
    err = capsys.readouterr().err
    assert "eval/episode_success is bit-identical" in err
    assert "eval/episode_success is bit-identical" in (tmp_path / exp / "index.md").read_text()
