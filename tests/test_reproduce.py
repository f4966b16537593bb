"""reproduce/eval orchestration on the twin: resume without redoing episodes, errors."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import pytest

from actionbench.core.errors import ResultsError
from actionbench.core.experiments import load_experiment
from actionbench.core.results import EPISODE_COLUMNS, eval_dir
from actionbench.plugins.backends.episode_loop import start_poses
from actionbench.plugins.report.reproduce import backend_for, evaluate_run, extra_runs, read_done_episodes, trained_runs
from actionbench.plugins.training.checkpoints import read_npz


@pytest.fixture(scope="module")
def pick():
    return load_experiment("table-real-pick")


class CountingBackend:
    """The real twin backend, recording which episodes it was asked to run."""

    def __init__(self, inner):
        self.inner, self.asked = inner, []
        self.name = inner.name

    def describe(self):
        return self.inner.describe()

    def run_episodes(self, spec, policy, episodes, on_episode):
        self.asked.append([e.index for e in episodes])
        return self.inner.run_episodes(spec, policy, episodes, on_episode)


def test_start_poses_fixed_and_shared(pick):
    cfg, _ = pick
    a, b = start_poses(cfg), start_poses(cfg)
    assert a == b and len(a) == 12
    assert all(0.52 <= e.box_xy[0] <= 0.62 and -0.1 <= e.box_xy[1] <= 0.1 for e in a)


def test_scripted_pick_resumes_without_redoing(tmp_path, pick):
    cfg, path = pick
    run = extra_runs(cfg)[0]
    assert run.policy_kind == "scripted_pick"
    eps = start_poses(cfg)[:2]
    backend = CountingBackend(backend_for(cfg, "twin"))
    folder = evaluate_run(cfg, path, run, backend, tmp_path, eps)
    rows = read_done_episodes(folder / "episodes.csv")
    assert [int(r["episode"]) for r in rows] == [0, 1]
    assert all(int(r["success"]) == 1 for r in rows)  # the scripted pick succeeds on these starts
    assert set(rows[0]) == set(EPISODE_COLUMNS)
    # interrupted after the first episode: DONE missing and the second row not yet written
    (folder / "DONE").unlink()
    lines = (folder / "episodes.csv").read_text().splitlines()
    (folder / "episodes.csv").write_text("\n".join(lines[:2]) + "\n")
    evaluate_run(cfg, path, run, backend, tmp_path, eps)
    assert backend.asked == [[0, 1], [1]]
    assert (folder / "DONE").exists()
    # finished: a rerun runs nothing
    evaluate_run(cfg, path, run, backend, tmp_path, eps)
    assert backend.asked == [[0, 1], [1]]
    # finished with fewer trials than a later request (an earlier --episodes 2): only the new one runs
    evaluate_run(cfg, path, run, backend, tmp_path, start_poses(cfg)[:3])
    assert backend.asked == [[0, 1], [1], [2]]
    assert [int(r["episode"]) for r in read_done_episodes(folder / "episodes.csv")] == [0, 1, 2]
    assert (folder / "DONE").exists()


def test_results_of_another_policy_are_set_aside_not_reused(tmp_path, pick):
    """A finished evaluation folder is reused only for the same config, backend and policy
    content: after a policy changes (here the scripted pick's params; a retrained shipped
    checkpoint changes its sha256 the same way) the old episodes move to .superseded/ and
    every episode is run again."""
    from actionbench.core.registry import get_registry
    from actionbench.plugins.report.reproduce import run_identity

    cfg, path = pick
    run = extra_runs(cfg)[0]
    eps = start_poses(cfg)[:1]
    backend = CountingBackend(backend_for(cfg, "twin"))
    folder = evaluate_run(cfg, path, run, backend, tmp_path, eps)
    assert json.loads((folder / "manifest.json").read_text())["identity"] == run_identity(cfg, run, backend)
    evaluate_run(cfg, path, run, backend, tmp_path, eps)
    assert backend.asked == [[0]]  # same policy: reused
    params = get_registry().get("policy", run.policy_kind).Params(lift_height=0.19)
    other = dataclasses.replace(run, policy_params=params)
    evaluate_run(cfg, path, other, backend, tmp_path, eps)
    assert backend.asked == [[0], [0]]  # another policy: run again
    (old,) = (folder.parent / ".superseded").iterdir()
    assert old.name.startswith(folder.name) and (old / "DONE").exists()
    assert json.loads((folder / "manifest.json").read_text())["identity"]["policy_params"]["lift_height"] == 0.19


def test_checkpoint_identity_is_its_content(tmp_path):
    import shutil

    from actionbench.plugins.report.reproduce import run_identity

    cfg, _ = load_experiment("table-real-push")
    runs = trained_runs(cfg, "shipped", None)[0]
    a, b = runs[0], runs[1]
    f = tmp_path / "p.npz"
    shutil.copy(a.checkpoint, f)
    backend = backend_for(cfg, "twin")
    same = run_identity(cfg, dataclasses.replace(a, checkpoint=f), backend)
    assert same == run_identity(cfg, a, backend)  # a copy is the same policy
    shutil.copy(b.checkpoint, f)
    assert run_identity(cfg, dataclasses.replace(a, checkpoint=f), backend)["policy_sha256"] != same["policy_sha256"]


@pytest.mark.parametrize("experiment", ["table-real-pick", "table-real-push"])
def test_shipped_policies_are_found(experiment):
    from actionbench.plugins.training.checkpoints import SHIPPED_MAX_BYTES, SHIPPED_SEEDS, shipped_policies

    cfg, _ = load_experiment(experiment)
    runs, notes = trained_runs(cfg, "shipped", None)
    names = {r.action_space for r in runs}
    assert {"joint_position_increment", "joint_velocity", "ee_pose_increment", "ee_pose_velocity"} <= names
    for space in names:  # every shipped seed of the space, best first
        files = shipped_policies(cfg.task.kind, space)
        assert [r.checkpoint for r in runs if r.action_space == space] == files and 1 <= len(files) <= SHIPPED_SEEDS
    for r in runs:
        assert r.checkpoint.exists() and r.checkpoint.stat().st_size < 2_000_000
        # each file is the policy of the (task, action space, seed) its place claims
        _, meta = read_npz(r.checkpoint)
        assert meta["kind"] == "policy"
        assert (meta["source"]["task"], meta["source"]["action_space"]) == (r.checkpoint.parent.name, r.action_space)
        assert meta["source"]["seed"] == r.seed and r.name == f"{r.action_space}-seed{r.seed}"
        assert meta["source"]["env_steps"] > 0  # from a trained checkpoint, not the initial parameters
    shipped = Path(runs[0].checkpoint).parent.parent
    total = sum(p.stat().st_size for p in shipped.glob("*/*.npz"))
    assert total <= SHIPPED_MAX_BYTES  # all shipped weights, both tasks, stay under 10 MiB


def test_shipped_push_policy_runs_a_protocol_trial_on_the_twin(tmp_path):
    cfg, path = load_experiment("table-real-push")
    run = next(r for r in trained_runs(cfg, "shipped", None)[0] if r.action_space == "joint_velocity")
    folder = evaluate_run(cfg, path, run, backend_for(cfg, "twin"), tmp_path, start_poses(cfg)[:1])
    (row,) = read_done_episodes(folder / "episodes.csv")
    assert int(row["steps"]) > 0 and row["termination"] in ("timeout", "workspace", "out_of_bounds")
    assert float(row["pushed_distance_m"]) >= 0.0 and float(row["jerk_mean"]) > 0.0
    # start-to-end distance never exceeds the path length (they differ when the cuboid is shaken)
    assert 0.0 <= float(row["net_displacement_m"]) <= float(row["pushed_distance_m"]) + 1e-9


def test_corrupted_episode_file_is_named(tmp_path, pick):
    cfg, _ = pick
    folder = eval_dir(tmp_path, cfg.id, "twin", "scripted_pick")
    folder.mkdir(parents=True)
    (folder / "episodes.csv").write_text("episode,success\n0,1\n")
    with pytest.raises(ResultsError, match="episodes.csv"):
        read_done_episodes(folder / "episodes.csv")


def test_checkpoint_selection_from_a_results_tree(tmp_path, pick):
    cfg, _ = pick
    from actionbench.core.results import METRIC_COLUMNS, train_dir

    for seed, ret in ((0, 1.0), (1, 5.0), (2, 3.0)):
        d = train_dir(tmp_path, "fig-pick-sim", "joint_velocity", seed)
        d.mkdir(parents=True)
        with (d / "metrics.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(METRIC_COLUMNS))
            w.writeheader()
            w.writerow({c: 0 for c in METRIC_COLUMNS} | {"eval/episode_reward": ret})
        (d / "DONE").write_text("x")
    runs, notes = trained_runs(cfg, str(tmp_path), None)
    jv = [r.seed for r in runs if r.action_space == "joint_velocity"]
    assert jv == [1, 2]  # top 2 by final return (no final_eval.json: the last periodic evaluation's)
    assert any("ee_pose_increment" in n for n in notes)
    assert any("no final_eval.json" in n and "joint_velocity" in n for n in notes)


def test_checkpoint_selection_ranks_by_the_final_evaluation(tmp_path, pick):
    """Two of three finished seeds, best first by the final evaluation's mean return, whatever
    their last periodic evaluation said; each run's folder is the checkpoint evaluated."""
    from test_seed_rank import make_run

    cfg, _ = pick
    for seed, ret in ((0, 4.0), (1, 2.0), (2, 6.0)):
        make_run(tmp_path, "fig-pick-sim", "joint_velocity", seed, ret=ret, success=1.0, periodic=(10.0 - seed,))
    runs, notes = trained_runs(cfg, str(tmp_path), None)
    jv = [r for r in runs if r.action_space == "joint_velocity"]
    assert [(r.seed, r.name, r.checkpoint) for r in jv] == [
        (2, "joint_velocity-seed2", tmp_path / "fig-pick-sim" / "train" / "joint_velocity" / "seed2"),
        (0, "joint_velocity-seed0", tmp_path / "fig-pick-sim" / "train" / "joint_velocity" / "seed0")]
    assert not any("final_eval" in n for n in notes)
    runs, _ = trained_runs(cfg, str(tmp_path), [0, 1])  # --seeds 0,1: ranked among those
    assert [r.seed for r in runs if r.action_space == "joint_velocity"] == [0, 1]


def test_eval_video_writes_an_mp4(tmp_path, pick):
    import cv2

    from actionbench.plugins.report.reproduce import record_episode_video

    cfg, _ = pick
    run = extra_runs(cfg)[0]
    path = record_episode_video(cfg, run, start_poses(cfg)[0], tmp_path / "ep.mp4")
    cap = cv2.VideoCapture(str(path))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = cap.read()
    assert ok and n > 25 and frame.shape[1] == 2 * frame.shape[0]  # wrist view beside third-person view


@pytest.mark.slow
def test_sim_backend_runs_protocol_trials_with_a_shipped_policy(tmp_path, pick):
    """The sim backend: one MJX world per trial, start poses from the list, records per trial."""
    cfg, path = pick
    runs, _ = trained_runs(cfg, "shipped", None)
    run = next(r for r in runs if r.action_space == "joint_position_increment")
    eps = start_poses(cfg)[:2]
    backend = backend_for(cfg, "sim")
    folder = evaluate_run(cfg, path, run, backend, tmp_path, eps)
    rows = read_done_episodes(folder / "episodes.csv")
    assert [int(r["episode"]) for r in rows] == [0, 1]
    for r, e in zip(rows, eps):
        assert float(r["start_x"]) == pytest.approx(e.box_xy[0], abs=1e-6)
        assert r["termination"] in ("success", "timeout", "out_of_bounds")
        assert 0 < int(r["steps"]) <= 150
        assert 0.0 <= float(r["net_displacement_m"]) <= float(r["pushed_distance_m"]) + 1e-6


def test_evaluations_of_a_replaced_policy_file_are_set_aside(tmp_path, pick):
    """A shipped ``<space>.npz`` replaced by another seed's policy leaves the old seed's folder
    (``<space>-seed<N>``) behind, which no run of the next reproduce writes: it is set aside
    when its file now holds another policy, kept when its file is gone or it is one of the runs."""
    import shutil

    from actionbench.plugins.report.reproduce import _current_policy_file, _prepare_run, set_aside_replaced_policies
    from actionbench.plugins.training.checkpoints import SHIPPED_ROOT, shipped_counterpart

    cfg, path = pick
    shipped = trained_runs(cfg, "shipped", None)[0]
    a, b = next((r, s) for r in shipped for s in shipped if r.action_space == s.action_space and r is not s)
    backend = backend_for(cfg, "twin")
    f, gone = tmp_path / "policy.npz", tmp_path / "gone.npz"
    shutil.copy(a.checkpoint, f)
    shutil.copy(a.checkpoint, gone)
    eps = start_poses(cfg)[:1]
    replaced = dataclasses.replace(a, name=f"{a.action_space}-seed90", checkpoint=f)
    deleted = dataclasses.replace(a, name=f"{a.action_space}-seed91", checkpoint=gone)
    for run in (replaced, deleted):
        _prepare_run(cfg, path, run, backend, tmp_path, eps, None)
    shutil.copy(b.checkpoint, f)
    gone.unlink()
    set_aside_replaced_policies(tmp_path, cfg, backend, [])
    parent = eval_dir(tmp_path, cfg.id, "twin", "_").parent
    assert sorted(p.name for p in parent.iterdir() if not p.name.startswith(".")) == [deleted.name]
    (old,) = (parent / ".superseded").iterdir()
    assert old.name.startswith(replaced.name)
    # one of this reproduce's runs is left to the identity check of its own evaluation
    shutil.copy(a.checkpoint, f)
    _prepare_run(cfg, path, replaced, backend, tmp_path, eps, None)
    shutil.copy(b.checkpoint, f)
    set_aside_replaced_policies(tmp_path, cfg, backend, [replaced])
    assert (parent / replaced.name).is_dir()
    # a shipped policy recorded by another checkout's path is this checkout's shipped file
    rel = a.checkpoint.relative_to(SHIPPED_ROOT)
    assert _current_policy_file(f"/elsewhere/plugins/policies/shipped/{rel}") == a.checkpoint
    assert _current_policy_file(str(tmp_path / "missing.npz")) is None
    assert shipped_counterpart(f"/elsewhere/shipped/{rel}") is None  # only a policies/shipped/ folder
