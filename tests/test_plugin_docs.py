"""docs/writing-a-plugin.md works as written: the files the page shows are extracted, pip
installs them (non-editable, into a temporary target folder, no network), and the page's
commands run against the installed plugin: ``actionbench plugins``, ``validate``, ``config
show``, the smoke training and an evaluation on the twin; the ``--with-shipped`` selection
of ``reproduce`` is checked without running episodes. Also: SIGTERM and SIGINT stop a
training within 5 s with its last checkpoint intact (the run resumes from it).

Lean for CI: one smoke training (the page's command), one twin trial, and a signal test
that reuses the same compiled functions (the same smoke shapes, through the persistent
JAX cache)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "writing-a-plugin.md"
DIST = "actionbench-joint-target"
SPACE = "joint_position_target"
EXPERIMENT = "joint-target-real-pick"
CAPTION = re.compile(r"^`(" + re.escape(DIST) + r"/[^`]+)`:\s*$")
FENCE = re.compile(r"^```")


def page_files(text: str | None = None) -> dict[str, str]:
    """{relative path: content} of every file the page shows (a `path`: caption, then a fenced block)."""
    lines = (text if text is not None else PAGE.read_text()).splitlines()
    files, i = {}, 0
    while i < len(lines):
        m = CAPTION.match(lines[i])
        if m:
            j = i + 1
            while j < len(lines) and not lines[j].strip():
                j += 1
            assert j < len(lines) and FENCE.match(lines[j]), f"{PAGE}:{i + 1}: a file caption without a code block"
            k = j + 1
            while k < len(lines) and not FENCE.match(lines[k]):
                k += 1
            files[m.group(1)] = "\n".join(lines[j + 1:k]) + "\n"
            i = k
        i += 1
    return files


def write_plugin(dest: Path) -> Path:
    for rel, content in page_files().items():
        p = dest / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(content)
    return dest / DIST


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The page's plugin pip-installed (not editable) into a target folder; env for subprocesses."""
    base = tmp_path_factory.mktemp("plugin_docs")
    src = write_plugin(base / "src")
    target = base / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index",
                        "--target", str(target), str(src)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    env = dict(os.environ, PYTHONPATH=str(target) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.setdefault("ACTIONBENCH_JAX_CACHE", str(Path.home() / ".cache" / "actionbench" / "jax"))
    env.setdefault("MUJOCO_GL", "egl")
    return {"base": base, "target": target, "env": env}


def cli(installed, *args, timeout=600, cwd=None):
    exe = Path(sys.executable).parent / "actionbench"
    return subprocess.run([str(exe), *args], capture_output=True, text=True, env=installed["env"], timeout=timeout,
                          cwd=cwd or installed["base"])


def test_page_shows_complete_files():
    files = page_files()
    assert set(files) == {f"{DIST}/pyproject.toml", f"{DIST}/src/actionbench_joint_target/__init__.py",
                          f"{DIST}/src/actionbench_joint_target/{EXPERIMENT}.toml"}
    import tomllib

    py = tomllib.loads(files[f"{DIST}/pyproject.toml"])
    assert py["build-system"]["build-backend"] and py["project"]["version"]
    assert py["project"]["entry-points"]["actionbench"]
    exp = tomllib.loads(files[f"{DIST}/src/actionbench_joint_target/{EXPERIMENT}.toml"])
    assert exp["extends"] == "table-real-pick" and "evaluation" in exp and set(exp["evaluation"]) == {"action_scales"}


def test_installed_plugin_lists_validates_and_resolves(installed):
    r = cli(installed, "plugins")
    assert r.returncode == 0, r.stderr
    assert re.search(rf"action_space\s+{SPACE}\s+{DIST}\s+0\.1\.0", r.stdout), r.stdout
    assert re.search(rf"experiment\s+{EXPERIMENT}\s+{DIST}", r.stdout)
    r = cli(installed, "validate", EXPERIMENT)
    assert r.returncode == 0 and "valid (id joint-target-real-pick" in r.stdout and "extends table-real-pick" in r.stdout, r.stderr
    r = cli(installed, "config", "show", EXPERIMENT, "--format", "json")
    assert r.returncode == 0, r.stderr
    body = json.loads(r.stdout[r.stdout.index("{"):])
    assert [a["kind"] for a in body["action_spaces"]][-1] == SPACE and len(body["action_spaces"]) == 5
    assert body["evaluation"]["action_scales"][SPACE] == 1.0 and body["evaluation"]["trials"] == 12
    assert body["extends"] == "table-real-pick" and re.fullmatch(r"[0-9a-f]{12}", body["extends_hash"])
    # the page's --set example, and a misspelt field of the new space
    r = cli(installed, "validate", EXPERIMENT, "--set", f"action_spaces.{SPACE}.max_step=0.03")
    assert r.returncode == 0, r.stderr
    r = cli(installed, "validate", EXPERIMENT, "--set", f"action_spaces.{SPACE}.max_stp=0.03")
    assert r.returncode == 2 and "did you mean 'max_step'" in r.stderr


@pytest.mark.slow
def test_page_smoke_training_and_twin_evaluation(installed):
    """The page's train command (--smoke, a space fig-pick-sim does not list), then one twin trial of its policy."""
    t = time.perf_counter()
    r = cli(installed, "train", "fig-pick-sim", "--action-space", SPACE, "--smoke")
    train_s = time.perf_counter() - t
    assert r.returncode == 0, r.stderr[-3000:]
    run = installed["base"] / "results" / "smoke" / "fig-pick-sim" / "train" / SPACE / "seed0"
    for name in ("DONE", "policy.npz", "manifest.json", "final_eval.json", "metrics.csv"):
        assert (run / name).is_file(), name
    assert list((run / "checkpoints").glob("ckpt_*.npz"))
    man = json.loads((run / "manifest.json").read_text())
    assert man["preset"] == "smoke" and man["env_steps"] == 20 and man["status"] == "done"
    assert train_s < 180, f"smoke training took {train_s:.0f} s"
    # one trial of the protocol on the twin, with the experiment's twin scale for the new space
    r = cli(installed, "eval", EXPERIMENT, "--backend", "twin", "--action-space", SPACE, "--checkpoint", str(run),
            "--episodes", "1")
    assert r.returncode == 0, r.stderr[-3000:]
    ev = installed["base"] / "results" / EXPERIMENT / "eval" / "twin" / f"{SPACE}-seed0"
    rows = (ev / "episodes.csv").read_text().splitlines()
    assert len(rows) == 2 and (ev / "DONE").is_file()
    assert json.loads((ev / "manifest.json").read_text())["action_scale"] == 1.0
    # reproduce --with-shipped picks the smoke run for the new space and the shipped policies for the paper's four
    code = (
        "import json; from actionbench.core.experiments import load_experiment; "
        "from actionbench.plugins.report.reproduce import trained_runs; "
        f"cfg, _ = load_experiment({EXPERIMENT!r}); runs, notes = trained_runs(cfg, 'results/smoke', None, True); "
        "print(json.dumps([[r.action_space, str(r.checkpoint)] for r in runs]))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=installed["env"],
                       cwd=installed["base"], timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    picked = dict(json.loads(r.stdout.strip().splitlines()[-1]))
    assert len(picked) == 5 and "smoke" in picked[SPACE]
    assert all("shipped" in p for s, p in picked.items() if s != SPACE)


def _wait_for(path_glob, root: Path, proc, timeout: float) -> None:
    t = time.perf_counter()
    while time.perf_counter() - t < timeout:
        if list(root.glob(path_glob)):
            return
        if proc.poll() is not None:
            raise AssertionError(f"training ended early ({proc.returncode}): {proc.stderr.read()[-2000:]}")
        time.sleep(0.2)
    raise AssertionError(f"no {path_glob} under {root} after {timeout} s")


@pytest.mark.slow
def test_sigterm_and_sigint_stop_training_within_5s(installed, tmp_path):
    """A run in the middle of training: SIGTERM ends it within 5 s (exit 143) with a checkpoint
    that the same command resumes from; SIGINT (Ctrl-C) ends the resumed run the same way (130)."""
    from actionbench.plugins.training.checkpoints import list_checkpoints, read_meta

    out = tmp_path / "r"
    # the smoke shapes (the same compiled functions as the test above), 10 epochs instead of 1
    args = ["train", "fig-pick-sim", "--action-space", SPACE, "--smoke", "--out", str(out), "--steps", "200",
            "--set", "ppo.num_evals=11"]
    exe = Path(sys.executable).parent / "actionbench"
    ckpts = out / "fig-pick-sim" / "train" / SPACE / "seed0" / "checkpoints"
    epochs = []
    for sig, code in ((signal.SIGTERM, 143), (signal.SIGINT, 130)):
        before = {p.name for p in list_checkpoints(ckpts)} if ckpts.exists() else set()
        proc = subprocess.Popen([str(exe), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=installed["env"], cwd=tmp_path)
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 300:  # a checkpoint newer than the ones before this process
            now = {p.name for p in list_checkpoints(ckpts)} if ckpts.exists() else set()
            if now - before:
                break
            if proc.poll() is not None:
                raise AssertionError(f"training ended early ({proc.returncode}): {proc.stderr.read()[-2000:]}")
            time.sleep(0.2)
        time.sleep(1.0)  # inside the next epoch's training steps
        t = time.perf_counter()
        proc.send_signal(sig)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise AssertionError(f"{sig.name}: still running 5 s after the signal")
        took = time.perf_counter() - t
        err = proc.stderr.read()
        assert proc.returncode == code, (proc.returncode, err[-2000:])
        assert f"stopped by {sig.name}" in err and "is intact" in err, err[-2000:]
        kept = list_checkpoints(ckpts)
        assert kept, "no checkpoint left"
        meta = read_meta(kept[-1])  # readable, complete
        assert meta["action_space"] == SPACE and meta["seed"] == 0
        epochs.append(int(meta["epoch"]))
        assert not (ckpts.parent / "DONE").exists()
        print(f"{sig.name}: stopped in {took:.2f} s at epoch {meta['epoch']}")
    assert epochs[1] > epochs[0], epochs  # the second process went on from the first's checkpoint
    man = json.loads((ckpts.parent / "manifest.json").read_text())
    assert man["resumed_from"], "the second process did not resume from the first's checkpoint"
