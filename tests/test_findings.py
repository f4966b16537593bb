"""The paper's findings in the figure configs (``findings``) and the report's verdict rule
(plugins/report/findings.py), on hand-built per-seed final values: no training runs, no
report build (tests/test_report.py checks the table a built report writes)."""

from __future__ import annotations

from pathlib import Path

import pytest

from actionbench.core.config import Finding, config_hash, load_config
from actionbench.core.errors import ConfigError
from actionbench.core.experiments import load_experiment
from actionbench.plugins.report import findings as F

SPACES = ["ee_pose_increment", "ee_pose_velocity", "joint_position_increment", "joint_velocity"]
DX, XDOT, DQ, V = SPACES


def finding(claim="ascending", groups=((V,),), range=None, metric="eval/jerk_per_step"):
    return Finding(text="t", where="w", metric=metric, claim=claim, groups=[list(g) for g in groups], range=range)


def spread(centre: float, width: float, n: int = 10) -> list[float]:
    """``n`` per-seed values evenly over centre +- width."""
    return [centre - width + 2 * width * i / (n - 1) for i in range(n)]


def verdict_of(f, finals):
    return F.judge(f, finals, SPACES)[1]


# -- the verdict rule --------------------------------------------------------------------


def test_lowest_holds_when_the_intervals_are_apart():
    finals = {DX: spread(300, 20), XDOT: spread(200, 20), DQ: spread(250, 20), V: spread(100, 20)}
    v = verdict_of(finding(), finals)
    assert (v.text, v.why) == (F.HOLDS, "")


def test_holds_on_the_iqm_but_the_intervals_overlap():
    finals = {DX: spread(300, 20), XDOT: spread(110, 40), DQ: spread(250, 20), V: spread(100, 40)}
    v = verdict_of(finding(), finals)
    assert v.text == F.CIS_OVERLAP and v.why == "CIs overlap: v and ẋ"


def test_does_not_hold_names_the_values_that_break_it():
    finals = {DX: spread(300, 20), XDOT: spread(90, 5), DQ: spread(250, 20), V: spread(100, 5)}
    v = verdict_of(finding(), finals)
    assert v.text == F.DOES_NOT_HOLD and v.why == "v 100.00 ≥ ẋ 90.00"


def test_a_tie_breaks_an_order():
    finals = {DX: [2.0], XDOT: [1.0], DQ: [3.0], V: [1.0]}
    assert verdict_of(finding(), finals).text.startswith(F.DOES_NOT_HOLD)


def test_a_broken_pair_prints_with_the_decimals_that_tell_its_values_apart():
    finals = {DX: [0.021], XDOT: [0.008], DQ: [0.0, 0.0, 0.0], V: [0.0034, 0.0034, 0.0034]}
    v = verdict_of(finding(metric="eval/floor_collision"), finals)
    assert v.text.startswith(F.DOES_NOT_HOLD) and v.why == "v 0.003 ≥ δq 0.000", v.why
    finals[DQ] = [0.0034] * 3  # a true tie keeps the table's two decimals
    assert verdict_of(finding(metric="eval/floor_collision"), finals).why == "v 0.00 ≥ δq 0.00"


def test_one_seed_has_no_interval():
    finals = {DX: [300.0], XDOT: [200.0], DQ: [250.0], V: [100.0]}
    assert verdict_of(finding(), finals).text == f"{F.HOLDS} ({F.NO_INTERVAL})"
    finals[V] = [400.0]
    v = verdict_of(finding(), finals)
    assert v.text == f"{F.DOES_NOT_HOLD} ({F.NO_INTERVAL})" and v.why.startswith("v 400.00 ≥ δx 300.00")
    # one action space of a single seed among ten-seed ones: named
    many = {DX: spread(300, 20), XDOT: spread(200, 20), DQ: spread(250, 20), V: [100.0]}
    assert verdict_of(finding(), many).text == f"{F.HOLDS} (v: 1 seed, no interval)"


def test_an_order_of_groups_then_the_rest():
    # dx shortest, then dq, then xdot and v in any order
    f = finding(groups=((DX,), (DQ,)), metric="eval/episode_length")
    assert F.ordered_groups(f, SPACES) == [[DX], [DQ], [XDOT, V]]
    assert F.claim_text(f, SPACES) == "δx < δq < {ẋ, v}"
    finals = {DX: spread(20, 2), DQ: spread(30, 2), XDOT: spread(60, 2), V: spread(40, 2)}
    assert verdict_of(f, finals).text == F.HOLDS
    finals[DQ] = spread(50, 2)  # dq no longer below v
    v = verdict_of(f, finals)
    assert v.text == F.DOES_NOT_HOLD and v.why == "δq 50.00 ≥ v 40.00"


def test_descending_groups():
    f = finding("descending", ((DQ, DX), (V, XDOT)), metric="eval/episode_reward")
    assert F.claim_text(f, SPACES) == "{δq, δx} > {v, ẋ}"
    finals = {DX: spread(16, 1), DQ: spread(15, 1), XDOT: spread(-1, 1), V: spread(1, 1)}
    assert verdict_of(f, finals).text == F.HOLDS
    finals[V] = spread(15.5, 1)
    v = verdict_of(f, finals)
    assert v.text == F.DOES_NOT_HOLD and v.why == "δq 15.00 ≤ v 15.50"


def test_within_a_range():
    f = finding("within", (SPACES,), (0.98, 1.0), metric="eval/episode_success")
    assert F.claim_text(f, SPACES) == "{δx, ẋ, δq, v} in [0.98, 1]"
    inside = {s: spread(0.99, 0.005) for s in SPACES}
    assert verdict_of(f, inside).text == F.HOLDS
    wide = {**inside, V: spread(0.983, 0.015)}  # IQM 0.983, its CI reaches below 0.98
    v = verdict_of(f, wide)
    assert v.text == F.CI_OUTSIDE and v.why.startswith("CI of v [") and v.why.endswith("not inside [0.98, 1]")
    below = {**inside, XDOT: spread(0.96, 0.005)}
    v = verdict_of(f, below)
    assert v.text == F.DOES_NOT_HOLD and v.why == "ẋ 0.96 outside [0.98, 1]"


def test_a_space_without_values_is_not_checked():
    finals = {DX: [1.0, 2.0], XDOT: [3.0, 4.0], DQ: [float("nan")]}
    v = verdict_of(finding(), finals)
    assert v.text == F.NOT_CHECKED and v.why == "no final value of δq, v"


# -- the configs -------------------------------------------------------------------------

BASE = """
schema_version = 1
id = "t-exp"
kind = "training"
[task]
kind = "PandaPickCuboid"
[[action_spaces]]
kind = "joint_velocity"
scale = 1.0
[[action_spaces]]
kind = "joint_position_increment"
scale = 0.05
"""
FINDING = """
[[findings]]
text = "joint velocity has the lowest jerk"
where = "Sec. X"
metric = "eval/jerk_per_step"
claim = "ascending"
groups = [["joint_velocity"]]
"""


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


BAD = [
    ("unknown_space", FINDING.replace('[["joint_velocity"]]', '[["joint_velocty"]]'),
     ["findings.0.groups.0.0", "'joint_velocty'", "did you mean 'joint_velocity'"]),
    ("unknown_metric", FINDING.replace('"eval/jerk_per_step"', '"eval/jerk"'),
     ["findings.0.metric", "'eval/jerk'", "did you mean 'eval/jerk_per_step'"]),
    ("named_twice", FINDING.replace('[["joint_velocity"]]', '[["joint_velocity"], ["joint_velocity"]]'),
     ["findings.0.groups.1.0", "'joint_velocity' is named twice"]),
    ("compares_nothing", FINDING.replace('[["joint_velocity"]]', '[["joint_velocity", "joint_position_increment"]]'),
     ["findings.0.groups", "compares nothing"]),
    ("within_without_range", FINDING.replace('"ascending"', '"within"'), ["findings.0", "needs range"]),
    ("range_on_an_order", FINDING + "range = [0.0, 1.0]\n", ["findings.0", "range is for claim 'within' only"]),
    ("unknown_claim", FINDING.replace('"ascending"', '"lowest"'), ["findings.0.claim", "'lowest'"]),
    ("empty_group", FINDING.replace('[["joint_velocity"]]', '[[]]'), ["findings.0.groups.0", "at least 1"]),
    ("sources_on_training", FINDING + 'sources = ["fig-pick-sim"]\n', ["findings.0.sources", "only a figure experiment"]),
    ("unknown_key", FINDING + "order = 1\n", ["findings.0.order", "unknown key"]),
]


@pytest.mark.parametrize("name,extra,fragments", BAD, ids=[b[0] for b in BAD])
def test_a_bad_finding_names_the_file_field_and_value(tmp_path, name, extra, fragments):
    path = write(tmp_path, BASE + extra)
    with pytest.raises(ConfigError) as e:
        load_config(path)
    msg = str(e.value)
    assert str(path) in msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


def test_a_finding_about_a_space_the_experiment_does_not_train_is_not_checked(tmp_path):
    """A copy of an experiment narrowed to fewer spaces keeps the paper's findings: the config
    loads (the space is registered) and the verdict says the finding was not checked."""
    cfg = load_config(write(tmp_path, BASE + FINDING.replace('[["joint_velocity"]]', '[["ee_pose_increment"]]')))
    assert cfg.findings[0].groups == [["ee_pose_increment"]]
    spaces = [a.kind for a in cfg.action_spaces]
    assert "ee_pose_increment" not in spaces
    v = F.judge(cfg.findings[0], {s: [1.0, 2.0] for s in spaces}, spaces)[1]
    assert v.text == F.NOT_CHECKED and "δx" in v.why


def test_findings_only_on_training_and_figure_experiments(tmp_path):
    text = BASE.replace('kind = "training"', 'kind = "figure"\nsources = ["fig-pick-sim"]') + FINDING
    assert len(load_config(write(tmp_path, text)).findings) == 1
    bad = write(tmp_path, text + 'sources = ["fig-push-sim"]\n', "b.toml")  # the finding's, not the figure's
    with pytest.raises(ConfigError, match=r"findings\.0\.sources\.0: unknown source 'fig-push-sim'"):
        load_config(bad)
    table = write(tmp_path, BASE.replace('kind = "training"', 'kind = "table"\nsources = ["fig-pick-sim"]') + FINDING, "t.toml")
    with pytest.raises(ConfigError, match=r"findings: only the reports of training and figure experiments"):
        load_config(table)


def test_findings_are_not_part_of_the_hash(tmp_path):
    plain = load_config(write(tmp_path, BASE, "a.toml"))
    stated = load_config(write(tmp_path, BASE + FINDING, "b.toml"))
    reworded = load_config(write(tmp_path, BASE + FINDING.replace("the lowest jerk", "the smallest jerk"), "c.toml"))
    assert stated.findings and stated.findings != reworded.findings
    assert config_hash(plain) == config_hash(stated) == config_hash(reworded)
    # ...while a field of the experiment still moves it
    assert config_hash(load_config(write(tmp_path, BASE.replace("scale = 1.0", "scale = 0.5") + FINDING, "d.toml"))) != config_hash(stated)


#: the hashes the committed reports and shipped policies are recorded under (tests/test_config.py
#: SHIPPED_HASHES); the configs state findings, and the hashes stay
@pytest.mark.parametrize("exp,digest,n", [("fig-pick-sim", "b79135655fbe", 2), ("fig-push-sim", "3b38da72fb59", 1),
                                          ("fig-collision-jerk", "e6e43c0c0ade", 2)])
def test_the_figures_state_findings_under_their_old_hash(exp, digest, n):
    cfg, _ = load_experiment(exp)
    assert len(cfg.findings) == n and config_hash(cfg) == digest


def test_an_extending_file_does_not_inherit_the_findings():
    base, _ = load_experiment("fig-pick-sim")
    beyond, _ = load_experiment("fig-pick-sim-beyond")  # lists only the torque spaces the findings do not name
    assert base.findings and beyond.findings == []


def test_the_table_compares_only_the_experiments_own_action_spaces():
    """A companion's runs beyond the paper (joint_torque here) sit beside the paper's in the
    report's runs; the findings table neither shows nor compares them."""
    from types import SimpleNamespace

    import numpy as np

    from actionbench.plugins.report.figures import Run

    cfg, _ = load_experiment("fig-collision-jerk")

    def runs(jerk: dict) -> dict:
        return {s: [Run(s, seed, np.array([0, 1]), {"eval/jerk_per_step": np.array([500.0, j + seed]),
                                                    "eval/floor_collision": np.array([3.0, 1.0])})
                    for seed in range(3)] for s, j in jerk.items()}

    pick = runs({DX: 3000.0, XDOT: 390.0, DQ: 700.0, V: 110.0, "joint_torque": 5.0})
    push = runs({DX: 2400.0, XDOT: 100.0, DQ: 1350.0, V: 130.0})
    rep = SimpleNamespace(hash="h", manifest_text="m", notes=[])
    t = F.findings_table(rep, "x", "t", cfg, [("fig-pick-sim", None, pick), ("fig-push-sim", None, push)])
    assert not any("joint_torque" in c.key for c in t.columns)
    jerk = {r["source"]: r for r in t.rows if r["key"] == "F2"}
    assert jerk["fig-pick-sim"]["verdict"] == F.HOLDS  # 110-112 below 390-392 and the rest; not below joint_torque's 5
    assert jerk["fig-push-sim"]["verdict"] == F.DOES_NOT_HOLD and jerk["fig-push-sim"]["why"] == "v 131.00 ≥ ẋ 101.00"
    assert jerk["fig-pick-sim"][V].text == "111.00 [110.00, 112.00]" and jerk["fig-pick-sim"]["seeds"].text == "3"
    floor = {r["source"]: r for r in t.rows if r["key"] == "F1"}
    assert floor["fig-pick-sim"]["verdict"] == F.DOES_NOT_HOLD  # every space ends at 1.0: a tie
