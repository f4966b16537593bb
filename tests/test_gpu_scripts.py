"""The device-call helpers of benchmarks/gpu/ that run without a GPU."""

import hashlib
import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CACHE_SH = ROOT / "benchmarks" / "gpu" / "cache.sh"


def _run(*args, **env):
    return subprocess.run(["bash", str(CACHE_SH), *args], capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=120)


def _digest(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_compilation_cache_round_trip(tmp_path):
    """pack -> parts of at most 15 MiB in $OUT; unpack restores every file where it was;
    over the size bound nothing is packed; unpacking nothing changes nothing."""
    cache, warp, out = tmp_path / "jaxcache", tmp_path / "warp", tmp_path / "out"
    (cache / "sub").mkdir(parents=True)
    warp.mkdir()
    (cache / "entry-a").write_bytes(os.urandom(16 * 1024 * 1024 + 5))  # incompressible: two parts
    (cache / "sub" / "entry-b").write_text("b")
    (warp / "kernel.o").write_bytes(b"\0" * 1000)
    want = {"jax": _digest(cache), "warp": _digest(warp)}
    r = _run("pack", ACTIONBENCH_JAX_CACHE=str(cache), WARP_CACHE=str(warp), OUT=str(out))
    assert r.returncode == 0, r.stderr
    parts = sorted(out.glob("gpucache.part.*"))
    assert len(parts) == 2 and all(p.stat().st_size <= 15 * 1024 * 1024 for p in parts), r.stdout
    shutil.rmtree(cache)
    shutil.rmtree(warp)
    r = _run("unpack", str(out), ACTIONBENCH_JAX_CACHE=str(cache))
    assert r.returncode == 0, r.stderr
    assert {"jax": _digest(cache), "warp": _digest(warp)} == want
    r = _run("pack", ACTIONBENCH_JAX_CACHE=str(cache), WARP_CACHE="", OUT=str(tmp_path / "small"), MAX_PARTS="1")
    assert r.returncode == 0 and "not packed" in r.stdout and not list((tmp_path / "small").glob("gpucache.part.*"))
    r = _run("unpack", str(tmp_path / "nothing"))
    assert r.returncode == 0 and "no gpucache.part" in r.stdout


@pytest.mark.parametrize("args", [[], ["unpack"], ["frobnicate"]])
def test_cache_script_refuses_bad_use(args):
    assert _run(*args).returncode != 0


# -- ingest.py: a device call's results tarball -> the repo's run records ---------------

def _ingest_module():
    from _scripts import load_script

    return load_script("benchmarks/gpu/ingest.py", "_gpu_ingest")


def _run_dir(root: Path, space: str, steps: int, done: bool, task="PandaPickCuboid", exp="fig-pick-sim", seed=0,
             final_return=1.0, policy: bytes | None = None):
    import json

    run = root / exp / "train" / space / f"seed{seed}"
    run.mkdir(parents=True)
    (run / "manifest.json").write_text(json.dumps({"env_steps": steps, "config": {"task": {"kind": task}},
                                                   "config_hash": "c0ffee", "task_revision": 1}))
    (run / "metrics.csv").write_text(f"step\n{steps}\n")
    (run / "policy.npz").write_bytes(b"policy-%d" % steps if policy is None else policy)
    if done:  # what ingest --ship ranks seeds by (the format: tests/test_training.py)
        (run / "final_eval.json").write_text(json.dumps({"pooled": {"success": {"rate": 1.0},
                                                                    "metrics": {"reward": {"mean": final_return}}}}))
        (run / "DONE").write_text("")
    else:
        (run / "checkpoints").mkdir()
        (run / "checkpoints" / f"ckpt_0001_{steps:012d}.npz").write_bytes(b"ckpt")  # train's name: epoch, env steps
    return run


def _tarball(src: Path, dest: Path) -> Path:
    import tarfile

    with tarfile.open(dest, "w:gz") as tf:
        tf.add(src, arcname=".")
    return dest


def test_ingest_replaces_records_keeps_the_old_ones_ships_and_parks_unfinished_runs(tmp_path):
    ingest = _ingest_module().ingest
    repo, res = tmp_path / "repo", tmp_path / "res"
    old = _run_dir(repo / "docs" / "runs" / "seed0", "ee_pose_increment", 1_700_000, True)
    (old / "policy.npz").unlink()  # a record holds no policy
    _run_dir(res, "ee_pose_increment", 15_000_000, True)
    _run_dir(res, "joint_velocity", 3_000_000, False)
    lines = ingest(_tarball(res, tmp_path / "r.tar.gz"), "short", ship=True, force=False, repo=repo, today="2026-12-14")
    assert (old / "metrics.csv").read_text() == "step\n15000000\n" and (old / "DONE").exists()
    assert not (old / "policy.npz").exists()  # the record is manifest, metrics, DONE only
    gone = repo / "docs" / "runs" / "superseded" / "short-2026-12-14" / "fig-pick-sim" / "train" / "ee_pose_increment" / "seed0"
    assert (gone / "metrics.csv").read_text() == "step\n1700000\n"
    assert (repo / "plugins" / "policies" / "shipped" / "PandaPickCuboid" / "ee_pose_increment.npz").read_bytes() == b"policy-15000000"
    parked = repo / ".resume" / "fig-pick-sim" / "fig-pick-sim" / "train" / "joint_velocity" / "seed0"
    assert (parked / "checkpoints" / "ckpt_0001_000003000000.npz").read_bytes() == b"ckpt"
    assert any(line.startswith("unfinished") and "at 3,000,000 env steps" in line for line in lines), lines
    assert not (repo / "docs" / "runs" / "seed0" / "fig-pick-sim" / "train" / "joint_velocity").exists()
    assert any(line.startswith("next: actionbench report fig-pick-sim") for line in lines)
    assert any(line.startswith("next: python benchmarks/study_ledger.py") for line in lines)


def test_pack_splits_a_batch_of_checkpoints_into_returnable_parts_and_ingest_joins_them(tmp_path):
    """Ten seeds' checkpoints (5.6 MB each) do not fit one 16 MiB file: pack.sh puts the small
    files in results-TAG.tar.gz and the unfinished runs' newest checkpoints in 15 MiB parts;
    ingest.py finds the parts beside the tarball and parks every checkpoint in .resume/."""
    res, out, repo = tmp_path / "res", tmp_path / "out", tmp_path / "repo"
    blobs = {}
    for seed in range(4):
        run = _run_dir(tmp_path / f"s{seed}", "joint_velocity", 3_000_000, False)
        (res / "fig-pick-sim" / "train" / "joint_velocity").mkdir(parents=True, exist_ok=True)
        run = run.rename(res / "fig-pick-sim" / "train" / "joint_velocity" / f"seed{seed}")
        blobs[seed] = os.urandom(6 * 2**20)  # incompressible, like float32 weights
        (run / "checkpoints" / "ckpt_0002.npz").write_bytes(blobs[seed])  # the newest one is packed
    _run_dir(res, "ee_pose_increment", 15_000_000, True)
    r = subprocess.run(["bash", "-c", f"source {ROOT}/benchmarks/gpu/pack.sh && pack_results {res} fig-pick-sim"],
                       capture_output=True, text=True, env={**os.environ, "OUT": str(out)}, timeout=60)
    assert r.returncode == 0, r.stderr
    parts = sorted(out.glob("resume-fig-pick-sim.tar.part-*"))
    assert len(parts) == 2 and all(p.stat().st_size <= 15 * 2**20 for p in parts)
    assert (out / "results-fig-pick-sim.tar.gz").stat().st_size < 2**20
    lines = _ingest_module().ingest(out / "results-fig-pick-sim.tar.gz", "short", ship=False, force=False, repo=repo,
                                    today="2026-12-22")
    for seed, blob in blobs.items():
        parked = repo / ".resume" / "fig-pick-sim" / "fig-pick-sim" / "train" / "joint_velocity" / f"seed{seed}"
        assert (parked / "checkpoints" / "ckpt_0002.npz").read_bytes() == blob
    assert sum(line.startswith("unfinished") for line in lines) == 4


def test_ingest_refuses_a_shorter_run_and_changes_nothing(tmp_path):
    ingest = _ingest_module().ingest
    repo, res = tmp_path / "repo", tmp_path / "res"
    old = _run_dir(repo / "docs" / "runs" / "seed0", "joint_velocity", 15_000_000, True)
    _run_dir(res, "ee_pose_increment", 15_000_000, True)  # fine on its own, but in the same tarball
    _run_dir(res, "joint_velocity", 2_000_000, True)
    before = _digest(repo)
    with pytest.raises(SystemExit, match=r"joint_velocity/seed0 trained 2,000,000 env steps, fewer than the record's 15,000,000"):
        ingest(_tarball(res, tmp_path / "r.tar.gz"), "short", ship=True, force=False, repo=repo, today="2026-12-14")
    assert _digest(repo) == before and (old / "metrics.csv").read_text() == "step\n15000000\n"


def test_ingest_names_a_broken_manifest_and_changes_nothing(tmp_path):
    from actionbench.core.errors import ResultsError

    ingest = _ingest_module().ingest
    repo, res = tmp_path / "repo", tmp_path / "res"
    _run_dir(repo / "docs" / "runs" / "seed0", "joint_velocity", 15_000_000, True)
    (_run_dir(res, "joint_velocity", 15_000_000, True) / "manifest.json").write_text("{not json")
    before = _digest(repo)
    with pytest.raises(ResultsError, match=r"joint_velocity/seed0/manifest.json: not valid JSON"):
        ingest(_tarball(res, tmp_path / "r.tar.gz"), "short", ship=True, force=False, repo=repo, today="2026-12-14")
    assert _digest(repo) == before


def _policy(seed: int, steps: int, pad: int = 0) -> bytes:
    """An exported policy's bytes as far as ingest reads them: the meta's source."""
    import numpy as np

    from actionbench.plugins.training.checkpoints import _npz_bytes

    return _npz_bytes({"policy/w": np.zeros(pad, np.float16)},
                      {"kind": "policy", "source": {"seed": seed, "config_hash": "c0ffee", "env_steps": steps}})


def test_ingest_ships_the_two_best_seeds_and_drops_the_one_that_fell_out(tmp_path):
    """--ship ranks every record of a space the tarball touched by final return: the best is
    <space>.npz, the runner-up <space>.rank2.npz; a seed shipped from an earlier tarball
    keeps its bytes (read from the shipped file), one that fell out of the two goes."""
    ingest = _ingest_module().ingest
    repo = tmp_path / "repo"
    shipped = repo / "plugins" / "policies" / "shipped" / "PandaPickCuboid"
    first = tmp_path / "a"
    for seed, ret in ((0, 5.0), (1, 9.0), (3, 2.0)):
        _run_dir(first, "joint_velocity", 100, True, seed=seed, final_return=ret, policy=_policy(seed, 100))
    lines = ingest(_tarball(first, tmp_path / "a.tar.gz"), "short", ship=True, force=False, repo=repo, today="2026-12-23")
    assert (shipped / "joint_velocity.npz").read_bytes() == _policy(1, 100)
    assert (shipped / "joint_velocity.rank2.npz").read_bytes() == _policy(0, 100)
    assert sorted(p.name for p in shipped.iterdir()) == ["joint_velocity.npz", "joint_velocity.rank2.npz"]
    assert any(line.startswith("shipped  plugins/policies/shipped/PandaPickCuboid/joint_velocity.npz: rank 1, seed 1, return 9.000")
               for line in lines)
    remeasure = "next (GPU): actionbench final-eval fig-pick-sim --action-space joint_velocity --out <dir>"
    assert sum(line.startswith(remeasure) for line in lines) == 1
    second = tmp_path / "b"  # seed 2 lands between them: seed 0 falls out
    _run_dir(second, "joint_velocity", 100, True, seed=2, final_return=7.0, policy=_policy(2, 100))
    lines = ingest(_tarball(second, tmp_path / "b.tar.gz"), "short", ship=True, force=False, repo=repo, today="2026-12-23")
    assert (shipped / "joint_velocity.npz").read_bytes() == _policy(1, 100)
    assert (shipped / "joint_velocity.rank2.npz").read_bytes() == _policy(2, 100)
    assert "dropped  PandaPickCuboid/joint_velocity seed 0: no longer in the top 2" in lines
    assert not any(line.startswith("next (GPU): actionbench final-eval") for line in lines)  # rank 1 kept its bytes
    assert lines[[i for i, x in enumerate(lines) if x.startswith("shipped folder:")][0]].endswith("in 2 policies (limit 10.49 MB, 10 MiB)")
    assert {p.name for p in (repo / "docs" / "runs" / "seed0" / "fig-pick-sim" / "train" / "joint_velocity").iterdir()} == \
        {"seed0", "seed1", "seed2", "seed3"}


def test_ingest_ship_refusals_change_nothing(tmp_path, monkeypatch):
    """Over the shipped folder's size limit, or a top seed whose policy is in neither the
    tarball nor the shipped folder: a clear error, and the repo as it was."""
    mod = _ingest_module()
    repo, res = tmp_path / "repo", tmp_path / "res"
    _run_dir(res, "joint_velocity", 100, True, seed=4, final_return=3.0, policy=_policy(4, 100, pad=4000))
    tarball = _tarball(res, tmp_path / "r.tar.gz")
    monkeypatch.setattr(mod, "SHIPPED_MAX_BYTES", 4000)
    with pytest.raises(SystemExit, match=r"over the limit of 4,000 .*nothing was changed"):
        mod.ingest(tarball, "short", ship=True, force=False, repo=repo, today="2026-12-23")
    assert not repo.exists()
    monkeypatch.undo()
    record = _run_dir(repo / "docs" / "runs" / "seed0", "joint_velocity", 100, True, seed=1, final_return=8.0)
    (record / "policy.npz").unlink()  # a record keeps no policy, and seed 1's was never shipped
    before = _digest(repo)
    with pytest.raises(SystemExit, match=r"seed 1 ranks 1 of joint_velocity \(return 8.000.*neither in .*r.tar.gz nor shipped"):
        mod.ingest(tarball, "short", ship=True, force=False, repo=repo, today="2026-12-23")
    assert _digest(repo) == before


# -- bg.sh: a long device job in the background, looked in on by short calls -----------

BG_SH = ROOT / "benchmarks" / "gpu" / "bg.sh"


def _bg(*args, bg: Path, out: Path, timeout=60):
    return subprocess.run(["bash", str(BG_SH), *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "BG_DIR": str(bg), "OUT": str(out)})


def test_background_job_outlives_its_call_and_each_wait_brings_back_its_state(tmp_path):
    """A batch host may kill what a command leaves running in its process group; a job started
    by ``bg.sh start`` is in a process group of its own (setsid) and runs on. Each wait returns the log since the last one and the results
    packed so far; once the job has ended, what it wrote to its OUT and its exit status."""
    import signal
    import tarfile
    import time

    bg, res, go = tmp_path / "bg", tmp_path / "res", tmp_path / "go"
    run = res / "exp" / "train" / "joint_velocity" / "seed0"
    run.mkdir(parents=True)
    job = (f"echo first line; printf 'step,sps,eval/episode_success\\n100,9.5,0.25\\n' > {run}/metrics.csv; "
           f"while [ ! -f {go} ]; do sleep 0.1; done; echo second line; "
           f"printf '200,9.5,0.75\\n' >> {run}/metrics.csv; touch {run}/DONE; "
           "mkdir -p $OUT/final-eval && echo packed-by-job > $OUT/results-exp.tar.gz; echo part > $OUT/gpucache.part.00; "
           "echo side > $OUT/side.log; echo '[]' > $OUT/final-eval/final-eval.json; exit 7")
    # the "call": a process group that is killed as soon as `start` has returned
    call = subprocess.Popen(["bash", "-c", f'bash "{BG_SH}" start "$JOB"; sleep 30'], start_new_session=True,
                            env={**os.environ, "BG_DIR": str(bg), "OUT": str(tmp_path / "out0"), "JOB": job},
                            stdout=subprocess.PIPE, text=True)
    assert call.stdout.readline().startswith("bg.sh: started pid ")
    os.killpg(call.pid, signal.SIGKILL)
    call.wait(timeout=10)

    deadline = time.time() + 20
    while not (run / "metrics.csv").exists() and time.time() < deadline:
        time.sleep(0.1)
    r = _bg("wait", "1", str(res), "exp", bg=bg, out=tmp_path / "out1")
    assert r.returncode == 0, r.stderr
    assert "first line" in r.stdout and "the job is running" in r.stdout
    assert "exp/train/joint_velocity/seed0/metrics.csv: step 100, eval success 0.25, 10 env steps/s" in r.stdout
    with tarfile.open(tmp_path / "out1" / "results-exp.tar.gz") as tf:
        assert "./exp/train/joint_velocity/seed0/metrics.csv" in tf.getnames()
    assert (tmp_path / "out1" / "bg.log").read_text().startswith("first line")

    second = _bg("start", "echo another", bg=bg, out=tmp_path / "out2")
    assert second.returncode == 3 and "a job is running already" in second.stderr

    go.touch()
    r = _bg("wait", "30", str(res), "exp", bg=bg, out=tmp_path / "out3")
    assert r.returncode == 7, r.stdout + r.stderr
    assert "first line" not in r.stdout and "second line" in r.stdout  # only what is new since the last wait
    assert "step 200, eval success 0.75" in r.stdout and "ended after" in r.stdout and "status 7" in r.stdout
    assert (tmp_path / "out3" / "results-exp.tar.gz").read_text() == "packed-by-job\n"  # the job's own, not a wait's
    # the rest of what the job wrote comes back as one file, for a host that returns only a few
    assert sorted(p.name for p in (tmp_path / "out3").iterdir()) == \
        ["bg.log", "gpucache.part.00", "job-files.tar.gz", "results-exp.tar.gz"]
    with tarfile.open(tmp_path / "out3" / "job-files.tar.gz") as tf:
        assert tf.extractfile("./side.log").read() == b"side\n"
        assert tf.extractfile("./final-eval/final-eval.json").read() == b"[]\n"


@pytest.mark.parametrize("args", [[], ["start"], ["start", ""], ["wait"], ["wait", "soon"], ["wait", "5"],
                                  ["wait", "5", "res"], ["frobnicate"]])
def test_background_script_refuses_bad_use(tmp_path, args):
    r = _bg(*args, bg=tmp_path / "never-started", out=tmp_path / "out")
    assert r.returncode == 2 and "bg.sh" in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()


def test_background_job_killed_without_status_is_reported_and_its_results_still_packed(tmp_path):
    import signal
    import tarfile
    import time

    bg, res = tmp_path / "bg", tmp_path / "res"
    run = res / "exp" / "train" / "dq" / "seed0"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "ckpt_0001.npz").write_bytes(b"ckpt")
    r = _bg("start", "sleep 60", bg=bg, out=tmp_path / "out0")
    assert r.returncode == 0, r.stderr
    os.killpg(int((bg / "pid").read_text()), signal.SIGKILL)  # the job's whole process group, as the OOM killer might
    time.sleep(0.5)
    r = _bg("wait", "5", str(res), "exp", bg=bg, out=tmp_path / "out1")
    assert r.returncode == 1 and "gone" in r.stderr
    assert (tmp_path / "out1" / "results-exp.tar.gz").is_file()
    with tarfile.open(tmp_path / "out1" / "resume-exp.tar.part-00") as tf:  # one part: a tar of its own
        assert "./exp/train/dq/seed0/checkpoints/ckpt_0001.npz" in tf.getnames()
