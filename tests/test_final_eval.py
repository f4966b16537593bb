"""The final evaluation of exported policies (``actionbench final-eval``) and its statistics."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from actionbench.core.cli import main as cli
from actionbench.plugins.training import final_eval as F


def test_wilson_interval_and_episode_summary():
    lo, hi = F.wilson(0, 10)
    assert lo == 0 and 0.25 < hi < 0.35
    assert F.wilson(10, 10)[1] == pytest.approx(1.0) and 0.69 < F.wilson(10, 10)[0] < 0.73
    acc = {"reward": np.array([5.0, 1.0, 2.0, 3.0]), "steps": np.array([20.0, 150.0, 40.0, 150.0]),
           "metrics": {"success": np.array([1.0, 0.0, 2.0, 0.0]), "guided_start": np.array([0.0, 0.0, 0.0, 1.0]),
                       "floor_collision": np.array([0.0, 3.0, 1.0, 0.0]), "jerk_per_step": np.array([20.0, 150.0, 40.0, 0.0])}}
    s = F.final_summary([acc, acc], ctrl_dt=0.04)
    p = s["pooled"]
    assert p["episodes"] == 6 and p["guided_starts"] == 2  # the guided episode is counted apart, not as a failure
    assert p["success"]["k"] == 4 and p["success"]["rate"] == pytest.approx(4 / 6)
    assert p["metrics"]["time_to_success_s"]["mean"] == pytest.approx((0.8 + 1.6) / 2)
    assert p["metrics"]["jerk_per_step"]["mean"] == pytest.approx(1.0)
    assert p["metrics"]["episode_length"]["mean"] == pytest.approx(70.0)
    assert "pushed_distance" not in p["metrics"] and [k["episodes"] for k in s["per_key"]] == [3, 3]


def test_final_eval_refuses_a_policy_of_another_task_before_building_anything(tmp_path):
    from actionbench.plugins.training.checkpoints import shipped_policy_path

    push = shipped_policy_path("PandaPushCuboid", "joint_velocity")
    res = CliRunner().invoke(cli, ["final-eval", "fig-pick-sim", "--action-space", "joint_velocity", "--policy", str(push),
                                   "--out", str(tmp_path)])
    assert res.exit_code == 2 and "error:" in res.output and "PandaPushCuboid" in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_final_eval_of_a_shipped_policy_writes_json_and_tables(tmp_path):
    # 2 worlds and 5-step episodes keep it small (each env step costs ~0.25 s on CPU); the
    # protocol is the same at 1024 worlds and full-length episodes
    res = CliRunner().invoke(cli, ["final-eval", "fig-pick-sim", "--action-space", "joint_velocity", "--worlds", "2",
                                   "--set", "ppo.eval_episode_steps=5", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "reset key 1 of 2: 2 episodes" in res.output and "reset key 2 of 2" in res.output, res.output
    (s,) = json.loads((tmp_path / "final-eval.json").read_text())
    from actionbench.plugins.training.checkpoints import read_meta, shipped_policy_path, source_sha256

    shipped = shipped_policy_path("PandaPickCuboid", "joint_velocity")
    assert s["seed"] == read_meta(shipped)["source"]["seed"]  # read from the policy, as no --seed was given
    assert s["policy_sha256"] == source_sha256(shipped)
    assert s["worlds"] == 2 and s["pooled"]["episodes"] == 4 and s["pooled"]["guided_starts"] == 0
    assert s["pooled"]["metrics"]["episode_length"]["mean"] <= 5
    assert s["eval_indices"] == list(F.FINAL_EVAL_INDICES)
    assert not math.isnan(s["pooled"]["metrics"]["episode_length"]["mean"])
    for ext in ("md", "tex", "csv"):
        assert (tmp_path / f"final-eval.{ext}").is_file()
    assert "Joint vel." in (tmp_path / "final-eval.md").read_text()
    # the same tables again from the JSON alone (a final-eval.json brought back from a GPU host)
    res = CliRunner().invoke(cli, ["final-eval", "fig-pick-sim", "--summaries", str(tmp_path / "final-eval.json"),
                                   "--out", str(tmp_path / "again")])
    assert res.exit_code == 0, res.output
    strip = lambda p: [line for line in p.read_text().splitlines() if "manifest" not in line]  # noqa: E731
    assert strip(tmp_path / "again" / "final-eval.md") == strip(tmp_path / "final-eval.md")
    res = CliRunner().invoke(cli, ["final-eval", "fig-pick-sim", "--summaries", str(tmp_path / "final-eval.md"),
                                   "--out", str(tmp_path / "bad")])
    assert res.exit_code == 2 and "final-eval.md" in res.output


def test_final_eval_tables_fit_the_task(tmp_path):
    """Pick shows success (free starts, guided counted apart); push, which has no success flag and
    whose episodes all run the evaluation's length, shows the return and the pushed distance
    instead; no interval of a metric that cannot be negative dips below 0."""
    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.report.final_eval_table import measured_on, render_tables

    committed = Path(__file__).resolve().parents[1] / "docs" / "reports"
    for exp in ("fig-pick-sim", "fig-push-sim"):
        summaries = json.loads((committed / exp / "final-eval" / "final-eval.json").read_text())
        cfg, _ = load_experiment(exp)
        md = render_tables(cfg, summaries, tmp_path / exp, measured="a card").read_text()
        header = md.splitlines()[2]
        assert "a card" in md.splitlines()[0]
        with open(tmp_path / exp / "final-eval.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == 4 and {r["action_space"] for r in rows} >= {"Joint vel. (v)"}, rows
        lows = [float(v) for r in rows for k, v in r.items() if k.endswith("ci_low") and "reward" not in k and v]
        assert lows and min(lows) >= 0.0
        if exp == "fig-push-sim":
            assert "Success" not in header and "Guided" not in header and "Episode length" not in header
            assert "Return" in header and "Pushed distance" in header and "no success flag" in md
        else:
            assert "Success [%]" in header and "Time to success" in header and "Pushed distance" not in header
    assert measured_on([{"measured": {"device": "H", "git_sha": "abcdef123", "date": "2026-12-22T07:00:00+00:00"}}] * 2) \
        == "H, 2026-12-22, commit abcdef1"
    assert measured_on([{"measured": {"device": "H", "git_sha": "a", "date": "2026"}}, {}]) is None


def test_committed_final_eval_tables_rebuild_from_their_json(tmp_path):
    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.report.final_eval_table import render_tables

    committed = Path(__file__).resolve().parents[1] / "docs" / "reports"
    for exp in ("fig-pick-sim", "fig-push-sim"):
        folder = committed / exp / "final-eval"
        title = (folder / "final-eval.md").read_text().splitlines()[0]
        measured = title[title.index("(") + 1:title.rindex(")")]
        cfg, _ = load_experiment(exp)
        render_tables(cfg, json.loads((folder / "final-eval.json").read_text()), tmp_path / exp, measured=measured)
        strip = lambda p: [line for line in p.read_text().splitlines() if "manifest" not in line]  # noqa: E731
        assert strip(tmp_path / exp / "final-eval.md") == strip(folder / "final-eval.md"), (
            f"{folder} is stale: actionbench final-eval {exp} --summaries {folder}/final-eval.json --out {folder}")


def test_summaries_of_several_files_merge_by_action_space(tmp_path):
    """A later final-eval.json's row of an action space replaces the earlier one in its place
    (one policy re-evaluated on a GPU host updates the committed table); a file that is not a
    list of summaries, or a summary without its action space, is named."""
    from actionbench.plugins.report.final_eval_table import read_summaries

    committed = Path(__file__).resolve().parents[1] / "docs" / "reports" / "fig-pick-sim" / "final-eval" / "final-eval.json"
    old = json.loads(committed.read_text())
    new = dict(old[2], seed=7)  # the third row's space, measured again
    (tmp_path / "new.json").write_text(json.dumps([new]))
    merged = read_summaries([committed, tmp_path / "new.json"])
    assert [s["action_space"] for s in merged] == [s["action_space"] for s in old]
    assert merged[2]["seed"] == 7 and merged[:2] == old[:2] and merged[3:] == old[3:]
    (tmp_path / "bad.json").write_text(json.dumps([{"pooled": {}}]))
    with pytest.raises(Exception, match=r"bad\.json: a summary without an action_space \(action_space = None\)"):
        read_summaries([committed, tmp_path / "bad.json"])


def test_rows_of_a_replaced_shipped_policy_are_flagged():
    """A row measured a shipped policy; once the shipped folder holds another one in that file
    (another seed, or other bytes where the row records its sha256), the table says so."""
    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.report.final_eval_table import replaced_policy_notes
    from actionbench.plugins.training.checkpoints import read_meta, shipped_policy_path, source_sha256

    cfg, _ = load_experiment("fig-pick-sim")
    space = "joint_velocity"
    current = shipped_policy_path(cfg.task.kind, space)
    seed = read_meta(current)["source"]["seed"]
    elsewhere = f"/another/checkout/plugins/policies/shipped/{cfg.task.kind}/{current.name}"
    row = {"action_space": space, "seed": seed, "policy": elsewhere}
    assert replaced_policy_notes(cfg, [row]) == []  # same seed, no sha to tell more
    assert replaced_policy_notes(cfg, [dict(row, policy_sha256=source_sha256(current))]) == []
    (note,) = replaced_policy_notes(cfg, [dict(row, seed=seed + 1)])
    assert note.startswith("⚠ Joint vel. (v) (seed") and f"now holds seed {seed}" in note
    assert f"final-eval fig-pick-sim --action-space {space}" in note
    (note,) = replaced_policy_notes(cfg, [dict(row, policy_sha256="0" * 64)])
    assert "now holds another policy" in note
    gone = dict(row, policy=elsewhere.replace(current.name, "joint_velocity.rank9.npz"))
    (note,) = replaced_policy_notes(cfg, [gone])
    assert note.endswith("no longer shipped")
    assert replaced_policy_notes(cfg, [dict(row, seed=seed + 1, policy="/runs/seed1/policy.npz")]) == []
