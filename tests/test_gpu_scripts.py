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
