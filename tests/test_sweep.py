"""Sweeps (local and Ray engines), retries, reruns, merging results trees.

The run function is a cheap stand-in (tests/_sweep_helpers.py) that writes a realistic
run folder, so retries, crashes, reruns and merges are checked exactly and fast; one test
runs the real training (MJX env, brax PPO, tiny config) as a Ray task. The Ray tests start
their own local cluster with 2 CPUs and no GPU.
"""

from __future__ import annotations

import csv
import functools
import json
import os
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import _sweep_helpers as H  # noqa: E402

from actionbench.core.cli import main  # noqa: E402
from actionbench.core.errors import ActionbenchError, ResultsError  # noqa: E402
from actionbench.core.results import METRIC_COLUMNS, is_done, train_dir  # noqa: E402
from actionbench.plugins.training import sweep as S  # noqa: E402
from actionbench.plugins.training import sweep_ray as R  # noqa: E402

EXP = "fig-pick-sim"
SPACES = ["ee_pose_increment", "ee_pose_velocity", "joint_position_increment", "joint_velocity"]
pytestmark = pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # Ray spawns raylets; jax is loaded

SEED0 = ["seeds=[0]"]  # 4 runs: the 4 action spaces, seed 0


def summary_of(root: Path, exp: str = EXP) -> dict:
    return json.loads((root / exp / "sweep-summary.json").read_text())


def status(summary: dict) -> dict[str, tuple[str, int]]:
    return {r["run"]: (r["status"], r["attempts"]) for r in summary["runs"]}


def check_run_folder(root: Path, action_space: str, seed: int, exp: str = EXP) -> None:
    folder = train_dir(root, exp, action_space, seed)
    assert is_done(folder), folder
    with open(folder / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0].keys()) == METRIC_COLUMNS
    assert [float(r["eval/episode_reward"]) for r in rows] == [H.expected_reward(action_space, seed, i) for i in range(len(rows))]
    m = json.loads((folder / "manifest.json").read_text())
    assert (m["experiment"], m["action_space"], m["seed"], m["task"]) == (exp, action_space, seed, "PandaPickCuboid")


# -- expansion ---------------------------------------------------------------------------


def test_expand_training_evaluation_and_figure():
    (ts,) = S.expand(EXP)
    assert len(ts.runs) == 40 and ts.runs[0] == S.RunSpec(EXP, "PandaPickCuboid", SPACES[0], 0)
    (ev,) = S.expand("table-real-pick", ["seeds=[0,1]"])  # evaluation -> its training runs
    assert ev.cfg.id == EXP and [(r.action_space, r.seed) for r in ev.runs] == [(a, s) for a in SPACES for s in (0, 1)]
    sets = S.expand("tab-action-scaling")  # table -> sources, deduplicated
    assert [(t.cfg.id, len(t.runs)) for t in sets] == [("fig-pick-sim", 40), ("fig-push-sim", 40)]
    assert {r.task for r in sets[1].runs} == {"PandaPushCuboid"}


def test_bad_arguments():
    with pytest.raises(ActionbenchError, match="retries"):
        S.sweep(EXP, retries=-1, echo=None)
    with pytest.raises(ActionbenchError, match="engine"):
        S.sweep(EXP, engine="slurm", echo=None)
    with pytest.raises(ActionbenchError, match="unknown experiment"):
        S.sweep("no-such-experiment", echo=None)


def test_ray_missing_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ActionbenchError, match=r"install 'actionbench\[ray\]'"):
        S.sweep(EXP, engine="ray", out=tmp_path, overrides=SEED0, run_fn=H.fake_run, echo=None)


class _FakeRay:
    def __init__(self, total_gpus, per_node):
        self._total, self._nodes = total_gpus, [{"Alive": True, "Resources": {"GPU": g}} for g in per_node]

    def cluster_resources(self):
        return {"CPU": 8.0, **({"GPU": float(self._total)} if self._total else {})}

    def nodes(self):
        return self._nodes


def test_gpus_per_run_follow_num_devices():
    (one,) = S.expand(EXP, ["ppo.num_devices=2"])
    by_exp = {EXP: one}
    assert R._gpu_plan(_FakeRay(0, [0]), None, by_exp) == {EXP: 0.0}  # CPU cluster: CPUs only
    assert R._gpu_plan(_FakeRay(8, [4, 4]), None, by_exp) == {EXP: 2.0}
    with pytest.raises(ActionbenchError, match="needs 2 GPUs on one node"):
        R._gpu_plan(_FakeRay(2, [1, 1]), None, by_exp)
    (single,) = S.expand(EXP)
    assert R._gpu_plan(_FakeRay(2, [1, 1]), None, {EXP: single}) == {EXP: 1.0}


# -- local engine ------------------------------------------------------------------------


def test_every_run_function_configures_jax_first(monkeypatch):
    """The run functions every engine calls (train, the local and Ray sweeps) set up the
    persistent compilation cache themselves, before anything else: a sweep's processes
    load what earlier ones compiled, as `actionbench train`'s do (docs/gpu.md)."""
    from actionbench.core.errors import ConfigError
    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.training import run

    calls = []
    monkeypatch.setattr(run, "configure_jax", lambda *a, **k: calls.append(a))
    cfg, _ = load_experiment("fig-pick-sim")
    with pytest.raises(ConfigError, match="give each seed once"):  # no seed: refused after the set-up
        run.run_training_seeds(cfg, "joint_velocity", [], "unused-out")  # run_training is its one-seed call
    assert calls == [()]


def test_local_sweep_retry_report_rerun(tmp_path):
    counter = tmp_path / "calls"
    fn = H.make_flaky(counter, fail_first={"ee_pose_velocity/0": 1, "joint_velocity/0": -1}, no_done=["joint_position_increment/0"])
    s = S.sweep(EXP, out=tmp_path / "r", retries=1, overrides=SEED0, run_fn=fn, progress=False, echo=None)
    st = status(summary_of(tmp_path / "r"))
    assert st == {
        f"{EXP}/ee_pose_increment/seed0": ("done", 1),
        f"{EXP}/ee_pose_velocity/seed0": ("done", 2),  # failed once, retried
        f"{EXP}/joint_position_increment/seed0": ("failed", 2),  # returned without DONE
        f"{EXP}/joint_velocity/seed0": ("failed", 2),  # always raises
    }
    assert [r.spec.action_space for r in s.failed] == ["joint_position_increment", "joint_velocity"]
    row = {r["run"]: r for r in summary_of(tmp_path / "r")["runs"]}
    assert "injected failure" in row[f"{EXP}/joint_velocity/seed0"]["error"]
    assert "without writing" in row[f"{EXP}/joint_position_increment/seed0"]["error"]
    md = (tmp_path / "r" / EXP / "sweep-summary.md").read_text()
    assert "| run" in md and "failed" in md and "attempts" in md
    check_run_folder(tmp_path / "r", "ee_pose_velocity", 0)

    # rerun: finished runs are skipped (not called again), the failed ones run again
    before = H.calls(counter, "ee_pose_increment", 0)
    S.sweep(EXP, out=tmp_path / "r", retries=0, overrides=SEED0, run_fn=H.fake_run, progress=False, echo=None)
    assert H.calls(counter, "ee_pose_increment", 0) == before
    st = status(summary_of(tmp_path / "r"))
    assert st[f"{EXP}/ee_pose_increment/seed0"] == ("skipped", 0)
    assert st[f"{EXP}/joint_velocity/seed0"] == ("done", 1)
    for a in SPACES:
        check_run_folder(tmp_path / "r", a, 0)


def test_local_sweep_batches_seeds_and_retries_the_failed_ones(tmp_path):
    """``batch_seeds=2``: the pending seeds of each action space go to the batch run
    function two at a time, in order, done ones left out; a seed its group left without
    DONE is retried alone; a group that raises is retried whole; Ray refuses batching."""
    counter = tmp_path / "calls"
    seeds = ["seeds=[0,1,2]"]
    H.fake_run(S.expand(EXP, seeds)[0].cfg, "joint_velocity", 1, tmp_path / "r")  # seed 1 of v already done
    fn = functools.partial(H.flaky_batch_run, counter_dir=str(counter), no_done=("ee_pose_increment/1",),
                           fail_first={"ee_pose_velocity": 1})
    s = S.sweep(EXP, out=tmp_path / "r", retries=1, overrides=seeds, run_fn=fn, batch_seeds=2, progress=False, echo=None)
    assert not s.failed
    assert H.batch_groups(counter, "joint_velocity") == [[0, 2]]
    assert H.batch_groups(counter, "ee_pose_increment") == [[0, 1], [1], [2]]  # seed 1 retried alone
    assert H.batch_groups(counter, "ee_pose_velocity") == [[0, 1], [0, 1], [2]]  # the raising group again, whole
    st = status(summary_of(tmp_path / "r"))
    assert st[f"{EXP}/joint_velocity/seed1"] == ("skipped", 0)
    assert st[f"{EXP}/ee_pose_increment/seed1"] == ("done", 2) and st[f"{EXP}/ee_pose_increment/seed0"] == ("done", 1)
    assert st[f"{EXP}/ee_pose_velocity/seed0"] == ("done", 2)
    for a in SPACES:
        for seed in (0, 1, 2):
            check_run_folder(tmp_path / "r", a, seed)
    with pytest.raises(ActionbenchError, match="--batch-seeds 2: needs --engine local"):
        S.sweep(EXP, engine="ray", out=tmp_path / "x", overrides=seeds, batch_seeds=2, echo=None)
    with pytest.raises(ActionbenchError, match="--batch-seeds 0"):
        S.sweep(EXP, out=tmp_path / "x", overrides=seeds, batch_seeds=0, echo=None)


def test_cli_sweep_and_merge(tmp_path, monkeypatch):
    runner = CliRunner()
    monkeypatch.setenv(S.RUN_FN_ENV, "_sweep_helpers:fake_run")
    for root, seed in (("a", 0), ("b", 1)):
        res = runner.invoke(main, ["sweep", EXP, "--out", str(tmp_path / root), "--set", f"seeds=[{seed}]"])
        assert res.exit_code == 0, res.output
        assert "4 runs" in res.output and "sweep-summary.json" in res.output
    res = runner.invoke(main, ["merge", str(tmp_path / "a"), str(tmp_path / "b"), "--into", str(tmp_path / "all")])
    assert res.exit_code == 0, res.output
    assert "8 run folders copied" in res.output
    for a in SPACES:
        for seed in (0, 1):
            check_run_folder(tmp_path / "all", a, seed)
    # a failing run: reported, exit code 2, message names it
    monkeypatch.setenv(S.RUN_FN_ENV, "_sweep_helpers:flaky_run")  # misses counter_dir -> TypeError
    res = runner.invoke(main, ["sweep", EXP, "--out", str(tmp_path / "c"), "--set", "seeds=[0]", "--retries", "0"])
    assert res.exit_code == 2 and "4 of 4 runs failed" in res.output


# -- merging -----------------------------------------------------------------------------


def test_merge_conflicts_identical_and_unfinished(tmp_path):
    for root, seeds in (("a", "[0]"), ("b", "[0,1]")):
        S.sweep(EXP, out=tmp_path / root, overrides=[f"seeds={seeds}"], run_fn=H.fake_run, progress=False, echo=None)
    # seed 0 in both trees, byte-identical except the manifest's time stamp/pid: make them identical
    for a in SPACES:
        src = train_dir(tmp_path / "a", EXP, a, 0) / "manifest.json"
        (train_dir(tmp_path / "b", EXP, a, 0) / "manifest.json").write_bytes(src.read_bytes())
    # an unfinished folder is never copied
    unfinished = train_dir(tmp_path / "a", EXP, SPACES[0], 7)
    unfinished.mkdir(parents=True)
    (unfinished / "metrics.csv").write_text("step\n")
    m = S.merge_results([tmp_path / "a", tmp_path / "b"], tmp_path / "all")
    assert len(m.copied) == 8 and len(m.identical) == 4 and len(m.unfinished) == 1
    assert not train_dir(tmp_path / "all", EXP, SPACES[0], 7).exists()
    again = S.merge_results([tmp_path / "a"], tmp_path / "all")  # idempotent
    assert again.copied == [] and len(again.identical) == 4

    # a different finished run for the same folder: refused, nothing copied
    c = tmp_path / "c"
    S.sweep(EXP, out=c, overrides=["seeds=[0,2]"], run_fn=H.fake_run, progress=False, echo=None)
    with pytest.raises(ResultsError, match=r"merge refused, nothing copied: .*ee_pose_increment/seed0.*different finished runs"):
        S.merge_results([c], tmp_path / "all")
    assert not train_dir(tmp_path / "all", EXP, SPACES[0], 2).exists()

    # an unfinished folder in the destination is replaced by the finished one
    dst = train_dir(tmp_path / "d", EXP, SPACES[0], 0)
    dst.mkdir(parents=True)
    (dst / "partial").write_text("x")
    S.merge_results([tmp_path / "a"], tmp_path / "d")
    assert is_done(dst) and not (dst / "partial").exists()
    check_run_folder(tmp_path / "d", SPACES[0], 0)


def test_merged_tree_is_reported(tmp_path):
    """Two machines' halves of the 40 runs merge into a tree ``actionbench report`` reads."""
    pytest.importorskip("actionbench.plugins.report.report", reason="the report command is not written yet")
    S.sweep(EXP, out=tmp_path / "a", overrides=["seeds=[0,1,2,3,4]"], run_fn=H.fake_run, progress=False, echo=None)
    S.sweep(EXP, out=tmp_path / "b", overrides=["seeds=[5,6,7,8,9]"], run_fn=H.fake_run, progress=False, echo=None)
    S.merge_results([tmp_path / "a", tmp_path / "b"], tmp_path / "all")
    res = CliRunner().invoke(main, ["report", EXP, "--results", str(tmp_path / "all")])
    assert res.exit_code == 0, res.output
    tables = list((tmp_path / "all" / EXP / "report").glob("*final.csv"))
    assert tables, res.output
    with open(tables[0]) as f:
        rows = list(csv.DictReader(f))
    seeds_col = next(c for c in rows[0] if c.startswith("seeds"))  # the report's column naming may evolve
    assert len(rows) == 4 and {r[seeds_col] for r in rows} == {"10"}  # all 40 runs, from both halves
    if "episode_reward_mean_value" in rows[0]:  # final reward = 90 + seed + 0.1 len(action space)
        got = sorted(round(float(r["episode_reward_mean_value"]), 6) for r in rows)
        assert got == sorted(round(94.5 + 0.1 * len(a), 6) for a in SPACES)


# -- Ray engine --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'actionbench[ray]')")
    from conftest import CACHE

    cache_env = {"ACTIONBENCH_JAX_CACHE": str(CACHE), "JAX_COMPILATION_CACHE_DIR": str(CACHE),
                 "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "-1"}
    saved = {k: os.environ.get(k) for k in ("PYTHONPATH", *cache_env)}
    # the workers import the run functions of _sweep_helpers by name, and real training runs
    # there use the tests' persistent compilation cache: run_training never configures one, and
    # jax in a worker reads these variables at import (without them a worker compiles afresh)
    os.environ["PYTHONPATH"] = os.pathsep.join([str(HERE)] + ([saved["PYTHONPATH"]] if saved["PYTHONPATH"] else []))
    os.environ.update(cache_env)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.mark.timeout(120)
def test_ray_sweep_retries_rerun_and_merge(ray_cluster, tmp_path):
    counter = tmp_path / "calls"
    fn = H.make_flaky(counter, fail_first={"ee_pose_velocity/0": 1, "joint_velocity/0": -1},
                      crash_first={"joint_position_increment/0": 1})
    out, wout = tmp_path / "driver", tmp_path / "worker"
    # the workers write elsewhere (like a node's local disk); finished folders come back to `out`
    s = S.sweep(EXP, engine="ray", out=out, worker_out=wout, retries=1, overrides=SEED0, run_fn=fn, echo=None)
    st = status(summary_of(out))
    assert st == {
        f"{EXP}/ee_pose_increment/seed0": ("done", 1),
        f"{EXP}/ee_pose_velocity/seed0": ("done", 2),
        f"{EXP}/joint_position_increment/seed0": ("done", 2),  # its worker died once
        f"{EXP}/joint_velocity/seed0": ("failed", 2),
    }
    assert summary_of(out)["engine"] == "ray" and len(s.failed) == 1
    assert "injected failure" in s.failed[0].error
    assert H.calls(counter, "joint_velocity", 0) == 2
    for a in SPACES[:3]:
        check_run_folder(out, a, 0)
    assert not train_dir(out, EXP, "joint_velocity", 0).exists()

    # rerun with a healthy run function: the 3 finished runs are skipped, the failed one runs
    S.sweep(EXP, engine="ray", out=out, retries=1, overrides=SEED0, run_fn=H.fake_run, echo=None)
    st = status(summary_of(out))
    assert [st[f"{EXP}/{a}/seed0"] for a in SPACES] == [("skipped", 0)] * 3 + [("done", 1)]
    assert H.calls(counter, "ee_pose_increment", 0) == 1

    # a second "machine" ran seed 1 locally; merge both into one tree
    S.sweep(EXP, out=tmp_path / "other", overrides=["seeds=[1]"], run_fn="_sweep_helpers:fake_run", progress=False, echo=None)
    m = S.merge_results([out, tmp_path / "other"], tmp_path / "merged")
    assert len(m.copied) == 8 and m.warnings == []  # split by seed: same config otherwise
    for a in SPACES:
        for seed in (0, 1):
            check_run_folder(tmp_path / "merged", a, seed)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_ray_sweep_runs_real_training(ray_cluster, tmp_path):
    """The Ray engine with the default run function (the real ``run_training``: MJX env,
    brax PPO) on a tiny config: the run trains in a Ray worker, its folder comes back
    complete (metrics, manifest, policy, DONE) and ``actionbench report`` reads it."""
    # the reference run's config in test_training.py: one compilation, shared with the worker through the
    # persistent cache (conftest.py hands its JAX_COMPILATION_CACHE_DIR to every process)
    from test_training import EVAL_ROW_STEPS, EVAL_STEPS, NUM_ENVS, STEPS, TINY

    ov = [f"ppo.num_envs={NUM_ENVS}", f"ppo.num_eval_envs={NUM_ENVS}", f"ppo.num_timesteps={STEPS}", *TINY, "seeds=[0]"]
    out, wout = tmp_path / "driver", tmp_path / "worker"
    s = S.sweep(EXP, engine="ray", out=out, worker_out=wout, retries=0, overrides=ov,
                action_spaces=["joint_velocity"], echo=None)
    assert not s.failed, [r.error for r in s.failed]
    assert status(summary_of(out)) == {f"{EXP}/joint_velocity/seed0": ("done", 1)}
    folder = train_dir(out, EXP, "joint_velocity", 0)
    assert is_done(folder) and (folder / "policy.npz").is_file()
    with open(folder / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(float(r["step"])) for r in rows] == EVAL_ROW_STEPS
    assert all(float(r["eval/episode_length"]) == EVAL_STEPS for r in rows)
    m = json.loads((folder / "manifest.json").read_text())
    assert m["status"] == "done" and m["env_steps"] == STEPS and m["action_space"] == "joint_velocity"
    assert summary_of(out)["engine"] == "ray"

    res = CliRunner().invoke(main, ["report", EXP, "--results", str(out), "--partial", "--out", str(tmp_path / "rep")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "rep" / f"{EXP}-curves.png").is_file()
