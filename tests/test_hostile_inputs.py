"""Bad input and hostile conditions (issue #41): a generated corpus of malformed configs,
corrupted checkpoints and bad command lines, each refused with exit code 2, one ``error:``
message naming the file and the field, and no traceback; special files never written
over; one writer per results folder.

Fast by design: configs go through ``actionbench validate`` in-process (CliRunner), and
every checkpoint case fails before an env is built (nothing here compiles MJX).
"""

from __future__ import annotations

import copy
import json
import math
import os
import signal
import stat
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from click.testing import CliRunner

from actionbench.core.cli import main

ROOT = Path(__file__).resolve().parents[1]
EXP = ROOT / "schemas" / "experiments"
SHIPPED = ROOT / "plugins" / "policies" / "shipped"
NAN, INF = float("nan"), float("inf")
DELETE = object()


def _base(name: str) -> dict:
    return tomllib.loads((EXP / f"{name}.toml").read_text())


# -- the malformed-config corpus -----------------------------------------------------------
# (base config, dotted path to change, bad value, the field path the message must name).
# Paths go through tables (names) and arrays (indices); DELETE removes the key.

FLOAT_FIELDS = [  # (base, path): physical quantities that must be finite and positive
    ("table-real-pick", "evaluation.time_limit_s"),
    ("table-real-pick", "evaluation.success_height"),
    ("table-real-pick", "robot.ctrl_dt"),
    ("table-real-pick", "robot.gripper.open_width"),
    ("table-real-pick", "task.target_height"),
    ("table-real-pick", "task.success_threshold"),
    ("table-real-pick", "task.episode_seconds"),
    ("table-real-pick", "action_spaces.0.scale"),
    ("table-real-pick", "action_spaces.3.scale"),
    ("table-real-pick", "evaluation.backend.controller_hz"),
    ("table-real-pick", "evaluation.action_scales.joint_velocity"),
    ("fig-pick-sim", "ppo.learning_rate"),
    ("fig-pick-sim", "randomizers.5.alpha"),
    ("fig-push-sim", "task.episode_seconds"),
]
FLOAT_BAD = [NAN, INF, -INF, -1.0, "0.2", True]

INT_FIELDS = [  # (base, path, a value out of its range)
    ("table-real-pick", "evaluation.trials", 0),
    ("table-real-pick", "evaluation.top_k_seeds", 0),
    ("table-real-pick", "evaluation.max_failed_grasps", -1),
    ("fig-pick-sim", "ppo.num_envs", -8),
    ("fig-pick-sim", "robot.image_size", 4),
    ("fig-pick-sim", "seeds.0", -1),
    ("fig-pick-sim", "robot.gripper.max_delay_steps", 99),
]
INT_BAD = ["12", True, 1.5]

BOOL_FIELDS = [
    ("fig-pick-sim", "ppo.normalize_observations"),
    ("fig-pick-sim", "randomizers.5.rotate"),
    ("fig-pick-sim", "randomizers.0.enabled"),
]
BOOL_BAD = ["yes", 1, "true"]

RANGE_FIELDS = [  # (base, path, inverted value)
    ("table-real-pick", "evaluation.start_poses.x_range", [0.62, 0.52]),
    ("table-real-pick", "evaluation.start_poses.y_range", [0.1, -0.1]),
    ("table-real-pick", "evaluation.start_poses.yaw_range", [0.5, -0.5]),
    ("table-real-pick", "evaluation.workspace.x", [0.8, 0.27]),
    ("table-real-pick", "evaluation.workspace.z", [0.5, 0.5]),
    ("table-real-pick", "task.ee_x", [0.59, 0.55]),
    ("table-real-pick", "task.box_y", [0.1, -0.1]),
    ("table-real-push", "task.box_yaw", [0.8, -0.8]),
    ("fig-pick-sim", "action_spaces.0.workspace_x", [0.77, 0.25]),
    ("fig-pick-sim", "randomizers.3.scale", [1.1, 0.9]),
]
RANGE_BAD_EXTRA = [[NAN, 1.0], [0.1], [0.1, 0.2, 0.3], "0.1,0.2"]

JOINT_FIELDS = [
    ("table-real-pick", "evaluation.backend.impedance_k"),
    ("table-real-pick", "evaluation.backend.impedance_d"),
    ("table-real-pick", "evaluation.backend.velocity_kv"),
    ("fig-pick-sim", "robot.position_actuator.kp"),
    ("fig-pick-sim", "robot.velocity_actuator.kv"),
]
JOINT_BAD = [[1.0] * 6, [1.0] * 8, [-1.0] + [1.0] * 6, [NAN] + [1.0] * 6, [INF] * 7, ["1"] * 7, 600.0]

OTHER = [
    # scales must be > 0; colours within [0, 1]
    ("fig-pick-sim", "randomizers.3.scale", [-1.0, 1.1], "randomizers.3.scale"),
    ("fig-pick-sim", "randomizers.3.scale", [0.0, 1.1], "randomizers.3.scale"),
    ("fig-pick-sim", "randomizers.4.brightness", [-0.5, 2.0], "randomizers.4.brightness"),
    ("fig-pick-sim", "randomizers.4.saturation", [-0.1, 1.2], "randomizers.4.saturation"),
    ("fig-pick-sim", "randomizers.3.scale", [0.9, INF], "randomizers.3.scale"),
    ("fig-pick-sim", "randomizers.2.box_red", [0.5, 1.5], "randomizers.2.box_red"),
    ("fig-pick-sim", "randomizers.0.max_angle_deg", 200.0, "randomizers.0.max_angle_deg"),
    # per-action-space thresholds: registered names, values in [-1, 1]
    ("table-real-pick", "robot.gripper.close_threshold_by_action_space.ee_pose_increment", 1.5,
     "robot.gripper.close_threshold_by_action_space.ee_pose_increment"),
    ("table-real-pick", "robot.gripper.close_threshold_by_action_space.joint_velocity", -2.0,
     "robot.gripper.close_threshold_by_action_space.joint_velocity"),
    ("table-real-pick", "robot.gripper.close_threshold_by_action_space.joint_velocity", NAN,
     "robot.gripper.close_threshold_by_action_space.joint_velocity"),
    ("table-real-pick", "robot.gripper.close_threshold_by_action_space.ee_pose_incremnt", -0.1,
     "robot.gripper.close_threshold_by_action_space.ee_pose_incremnt"),
    ("table-real-pick", "robot.gripper.close_threshold_by_action_space.nonsense", 0.0,
     "robot.gripper.close_threshold_by_action_space.nonsense"),
    ("table-real-pick", "robot.gripper.close_threshold", 0.95, "robot.gripper"),
    # references checked at validation time
    ("table-real-pick", "training", "fig-pik-sim", "training"),
    ("table-real-pick", "training", "no/such/file.toml", "training"),
    ("tab-action-scaling", "sources.1", "table-real-pik", "sources.1"),
    ("table-real-pick", "evaluation.metrics.0", "sucess", "evaluation.metrics.0"),
    ("table-real-push", "evaluation.metrics.2", "jerk", "evaluation.metrics.2"),
    ("table-real-pick", "robot.model", "/no/such/panda.xml", "robot.model"),
    ("table-real-pick", "robot.camera", "wrist", "robot.camera"),
    ("fig-pick-sim", "robot.camera", "front", "robot.camera"),
    ("fig-pick-sim", "randomizers.0.camera", "nope", "randomizers.0.camera"),
    # sections a kind needs
    ("table-real-pick", "evaluation", DELETE, "evaluation"),
    ("table-real-push", "evaluation", DELETE, "evaluation"),
    ("fig-pick-sim", "kind", "evaluation", "evaluation"),
    ("tab-action-scaling", "sources", [], "sources"),
    ("fig-collision-jerk", "sources", DELETE, "sources"),
    # unknown keys and plugin names at several levels
    ("table-real-pick", "sed", [0], "sed"),
    ("table-real-pick", "evaluation.trails", 12, "evaluation.trails"),
    ("table-real-pick", "robot.gripper.colse_threshold", 0.1, "robot.gripper.colse_threshold"),
    ("table-real-pick", "evaluation.start_poses.x_rang", [0.5, 0.6], "evaluation.start_poses.x_rang"),
    ("table-real-pick", "evaluation.backend.impedance", [1.0] * 7, "evaluation.backend.impedance"),
    ("table-real-pick", "action_spaces.1.kind", "ee_pose_velocty", "action_spaces.1"),
    ("fig-pick-sim", "randomizers.2.kind", "apperance", "randomizers.2"),
    ("table-real-pick", "evaluation.backend.kind", "twn", "evaluation.backend"),
    ("table-real-pick", "task.kind", "PandaPickCube", "task"),
    # wrong shapes of a section
    ("table-real-pick", "robot", "builtin", "robot"),
    ("table-real-pick", "evaluation.workspace", 3, "evaluation.workspace"),
    ("table-real-pick", "action_spaces", [], "action_spaces"),
    ("table-real-pick", "seeds", [], "seeds"),
    ("table-real-pick", "seeds", [0, 0], "seeds"),
    ("table-real-pick", "schema_version", "1", "schema_version"),
    ("table-real-pick", "schema_version", 99, "schema_version"),
    ("table-real-pick", "id", "Table Real Pick", "id"),
    ("table-real-pick", "title", 5, "title"),
    ("table-real-pick", "evaluation.policies.0.hover_height", -0.3, "evaluation.policies.0.hover_height"),
    ("table-real-pick", "evaluation.action_scales.joint_velocity", 0.0, "evaluation.action_scales.joint_velocity"),
    ("table-real-pick", "evaluation.ee_x_min.joint_vel", 0.45, "evaluation.ee_x_min.joint_vel"),
    ("table-real-pick", "robot.sim_dt", 0.03, "robot.ctrl_dt"),
]


def _corpus() -> list[tuple[str, str, object, str]]:
    cases = []
    for base, path in FLOAT_FIELDS:
        cases += [(base, path, v, path) for v in FLOAT_BAD]
    for base, path, out_of_range in INT_FIELDS:
        cases += [(base, path, v, path) for v in INT_BAD + [out_of_range]]
    for base, path in BOOL_FIELDS:
        cases += [(base, path, v, path) for v in BOOL_BAD]
    for base, path, inverted in RANGE_FIELDS:
        cases += [(base, path, v, path) for v in [inverted] + RANGE_BAD_EXTRA]
    for base, path in JOINT_FIELDS:
        cases += [(base, path, v, path) for v in JOINT_BAD]
    cases += OTHER
    return cases


CORPUS = _corpus()


def _set(data: dict, path: str, value) -> dict:
    data = copy.deepcopy(data)
    parts = path.split(".")
    node = data
    for p in parts[:-1]:
        if isinstance(node, list):
            node = node[int(p)]
        else:
            node = node.setdefault(p, {})
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    elif value is DELETE:
        node.pop(last, None)
    else:
        node[last] = value
    return data


def _case_id(case) -> str:
    base, path, value, _ = case
    shown = "DELETE" if value is DELETE else repr(value)[:24]
    return f"{base}:{path}={shown}"


def _check_refused(result, file: Path | None, field: str | None) -> str:
    out = result.output
    assert result.exit_code == 2, f"exit {result.exit_code} (wrongly accepted?):\n{out}"
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in out, out
    first = out.strip().splitlines()[0] if out.strip() else ""
    assert first.startswith("error: "), out
    if file is not None:
        assert str(file) in first, out
    if field is not None:
        assert f": {field}" in out or f" {field}:" in out or f".{field}" in out or f"{field}." in out, f"{field!r} not named:\n{out}"
    return out


def test_the_corpus_is_large_enough():
    assert len(CORPUS) >= 150
    assert len(CHECKPOINT_CASES) + len(BAD_COMMAND_LINES) >= 30


@pytest.mark.parametrize("case", CORPUS, ids=[_case_id(c) for c in CORPUS])
def test_malformed_config_is_refused_with_file_and_field(case, tmp_path):
    base, path, value, field = case
    data = _set(_base(base), path, value)
    f = tmp_path / f"{base}.toml"
    f.write_text(tomli_w.dumps(data))
    result = CliRunner().invoke(main, ["validate", str(f)])
    _check_refused(result, f, field)


def test_every_committed_experiment_still_validates():
    for f in sorted(EXP.glob("*.toml")):
        result = CliRunner().invoke(main, ["validate", str(f)])
        assert result.exit_code == 0, result.output


def test_ints_stay_accepted_for_floats(tmp_path):
    data = _set(_base("table-real-pick"), "evaluation.time_limit_s", 30)
    data = _set(data, "action_spaces.3.scale", 1)
    f = tmp_path / "ok.toml"
    f.write_text(tomli_w.dumps(data))
    result = CliRunner().invoke(main, ["validate", str(f)])
    assert result.exit_code == 0, result.output


def test_deep_huge_and_odd_files_give_clear_errors(tmp_path):
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 200_000 + "]" * 200_000 + "\n")
    _check_refused(CliRunner().invoke(main, ["validate", str(deep)]), deep, None)
    long_name = tmp_path / ("a" * 300 + ".toml")
    _check_refused(CliRunner().invoke(main, ["validate", str(long_name)]), None, None)
    for name, content in (("binary.toml", b"\xff\xfe\x00garbage"), ("bad.toml", b"x = = 1"), ("array.toml", b"[[x]]\n")):
        f = tmp_path / name
        f.write_bytes(content)
        _check_refused(CliRunner().invoke(main, ["validate", str(f)]), f, None)
    _check_refused(CliRunner().invoke(main, ["validate", str(tmp_path)]), tmp_path, None)
    _check_refused(CliRunner().invoke(main, ["validate", str(tmp_path / "missing.toml")]), tmp_path / "missing.toml", None)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    _check_refused(CliRunner().invoke(main, ["validate", str(fifo)]), fifo, None)


def test_overrides_are_strict_too():
    result = CliRunner().invoke(main, ["config", "show", "table-real-pick", "--set", "evaluation.trials=\"12\""])
    _check_refused(result, None, "evaluation.trials")
    result = CliRunner().invoke(main, ["config", "show", "table-real-pick", "--set", "evaluation.success_height=nan"])
    _check_refused(result, None, "evaluation.success_height")


# -- checkpoints and exported policies -----------------------------------------------------


def _flip(data: bytes, where: float) -> bytes:
    b = bytearray(data)
    b[int(len(b) * where)] ^= 0x10
    return bytes(b)


def _npz(path: Path, meta, **arrays):
    payload = dict(arrays)
    if meta is not None:
        payload["__meta__"] = np.frombuffer(json.dumps(meta).encode() if not isinstance(meta, bytes) else meta, dtype=np.uint8)
    np.savez(path, **payload)


def _make_checkpoint(tmp: Path, kind: str) -> tuple[Path, str]:
    """A bad checkpoint of ``kind`` and what the message must say."""
    good = (SHIPPED / "PandaPickCuboid" / "joint_velocity.npz").read_bytes()
    p = tmp / f"{kind}.npz"
    if kind == "empty":
        p.write_bytes(b"")
        return p, "empty"
    if kind.startswith("truncated"):
        frac = {"truncated_10": 0.1, "truncated_50": 0.5, "truncated_99": 0.99}[kind]
        p.write_bytes(good[: int(len(good) * frac)])
        return p, "npz"
    if kind == "random":
        p.write_bytes(np.random.default_rng(0).bytes(8192))
        return p, "npz"
    if kind == "text":
        p.write_text("this is not a policy\n")
        return p, "npz"
    if kind.startswith("flip"):
        where = {"flip_start": 0.001, "flip_mid": 0.5, "flip_late": 0.9, "flip_end": 0.999}[kind]
        p.write_bytes(_flip(good, where))
        return p, "corrupted"
    if kind == "no_meta":
        _npz(p, None, a=np.zeros(3))
        return p, "__meta__"
    if kind == "meta_not_json":
        _npz(p, b"{not json", a=np.zeros(3))
        return p, "JSON"
    if kind == "meta_list":
        _npz(p, [1, 2], a=np.zeros(3))
        return p, "JSON object"
    if kind == "pickled":
        np.savez(p, __meta__=np.frombuffer(json.dumps({"kind": "policy"}).encode(), dtype=np.uint8),
                 a=np.array([{"x": 1}], dtype=object))
        return p, "pickled"
    if kind == "wrong_kind":
        _npz(p, {"kind": "banana"}, a=np.zeros(3))
        return p, "neither a policy nor a training checkpoint"
    if kind == "no_normalizer":
        _npz(p, {"kind": "policy", "network": {"observation_size": {}}}, a=np.zeros(3))
        return p, "normalizer"
    if kind == "no_network":
        _npz(p, {"kind": "policy"}, **{"normalizer/mean": np.zeros(3, np.float32), "normalizer/std": np.ones(3, np.float32)})
        return p, "network"
    if kind == "empty_folder":
        p = tmp / "empty_folder"
        p.mkdir()
        return p, "no policy.npz"
    if kind == "missing":
        return tmp / "missing.npz", "no such checkpoint"
    if kind == "fifo":
        p = tmp / "fifo.npz"
        os.mkfifo(p)
        return p, "not a regular file"
    if kind in ("push_for_pick", "dx_as_v", "wrong_obs", "wrong_actions"):
        from actionbench.plugins.training.checkpoints import _npz_bytes, read_npz

        src = {"push_for_pick": ("PandaPushCuboid", "joint_velocity"), "dx_as_v": ("PandaPickCuboid", "ee_pose_increment")}.get(
            kind, ("PandaPickCuboid", "joint_velocity"))
        arrays, meta = read_npz(SHIPPED / src[0] / f"{src[1]}.npz")
        if kind == "wrong_obs":
            meta["network"]["observation_size"]["pixels/view_0"] = [32, 32, 3]
            meta["source"]["task"] = None
        if kind == "wrong_actions":
            meta["network"]["action_size"] = 7
            meta["source"]["task"] = None
        p.write_bytes(_npz_bytes(arrays, meta))
        return p, {"push_for_pick": "PandaPushCuboid", "dx_as_v": "ee_pose_increment", "wrong_obs": "pixels/view_0",
                   "wrong_actions": "7 components"}[kind]
    raise AssertionError(kind)


CHECKPOINT_CASES = ["empty", "truncated_10", "truncated_50", "truncated_99", "random", "text", "flip_start", "flip_mid",
                    "flip_late", "flip_end", "no_meta", "meta_not_json", "meta_list", "pickled", "wrong_kind",
                    "no_normalizer", "no_network", "empty_folder", "missing", "fifo", "push_for_pick", "dx_as_v",
                    "wrong_obs", "wrong_actions"]


@pytest.mark.parametrize("kind", CHECKPOINT_CASES)
def test_bad_checkpoint_is_refused_before_any_env(kind, tmp_path, monkeypatch):
    import actionbench.plugins.report.reproduce as rep

    def no_env(*a, **k):
        raise AssertionError("an env was built for a checkpoint that should have been refused")

    monkeypatch.setattr(rep, "protocol_env_spec", no_env)
    path, what = _make_checkpoint(tmp_path, kind)
    t0 = time.perf_counter()
    result = CliRunner().invoke(main, ["eval", "table-real-pick", "--action-space", "joint_velocity", "--checkpoint",
                                       str(path), "--out", str(tmp_path / "out"), "--episodes", "1"])
    out = _check_refused(result, None, None)
    assert str(path) in out, out
    assert what in out, out
    assert "allow_pickle" not in out
    assert time.perf_counter() - t0 < 20
    assert not (tmp_path / "out" / "table-real-pick" / "eval").exists()


def test_load_functions_raise_checkpoint_errors(tmp_path):
    from actionbench.core.errors import CheckpointError
    from actionbench.plugins.training.checkpoints import read_meta, read_npz, resolve_source

    for kind in ("empty", "random", "flip_mid", "pickled", "empty_folder"):
        path, _ = _make_checkpoint(tmp_path, kind)
        with pytest.raises(CheckpointError, match=str(path.name)):
            read_npz(resolve_source(path))
        if kind in ("empty", "random"):  # (a flipped or pickled array is found when the arrays are read)
            with pytest.raises(CheckpointError):
                read_meta(path)


# -- bad command lines ---------------------------------------------------------------------

BAD_COMMAND_LINES = [
    (["reproduce", "table-real-pick", "--seeds", "abc"], "--seeds"),
    (["reproduce", "table-real-pick", "--seeds", "0,,1"], "--seeds"),
    (["reproduce", "table-real-pick", "--seeds", "-1"], "--seeds"),
    (["reproduce", "table-real-pick", "--seeds", "0,0"], "--seeds"),
    (["reproduce", "table-real-pick", "--episodes", "0"], "--episodes"),
    (["reproduce", "table-real-pick", "--episodes", "-11"], "--episodes"),
    (["reproduce", "table-real-pick", "--episodes", "13"], "--episodes"),
    (["reproduce", "table-real-pick", "--episodes", "1.5"], "--episodes"),
    (["eval", "table-real-pick", "--action-space", "joint_velocity", "--episodes", "0"], "--episodes"),
    (["eval", "table-real-pick", "--action-space", "joint_velocity", "--episodes", "-11"], "--episodes"),
    (["eval", "table-real-pick", "--action-space", "joint_velocity", "--episodes", "100"], "--episodes"),
    (["eval", "table-real-pick", "--action-space", "joint_veloctiy"], "--action-space"),
    (["eval", "table-real-pick"], "--action-space"),
    (["eval", "fig-pick-sim", "--action-space", "joint_velocity"], "evaluation"),
    (["train", "fig-pick-sim", "--seed", "-1"], "--seed"),
    (["train", "fig-pick-sim", "--num-envs", "0"], "--num-envs"),
    (["train", "fig-pick-sim", "--steps", "-5"], "--steps"),
    (["train", "fig-pick-sim", "--action-space", "nope"], "--action-space"),
    (["train", "fig-pick-sim", "--set", "ppo.num_envs=\"8\""], "ppo.num_envs"),
    (["validate", "no-such.toml"], "no-such.toml"),
    (["config", "show", "table-real-pik"], "table-real-pik"),
    (["config", "show", "table-real-pick", "--set", "evaluation.trails=3"], "trails"),
    (["config", "schema", "--out", "/dev/null"], "/dev/null"),
    (["reproduce", "no-such-experiment"], "no-such-experiment"),
]


@pytest.mark.parametrize("argv,named", BAD_COMMAND_LINES, ids=[" ".join(a) for a, _ in BAD_COMMAND_LINES])
def test_bad_command_line_is_refused(argv, named, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # default --out results lands here, if anything were written
    result = CliRunner().invoke(main, argv)
    out = result.output
    assert result.exit_code == 2, out
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in out
    assert named in out, out
    assert not (tmp_path / "results").exists() or not any((tmp_path / "results").rglob("DONE"))


# -- output paths ----------------------------------------------------------------------------


def test_special_files_are_never_written_over(tmp_path):
    before = os.stat("/dev/null")
    result = CliRunner().invoke(main, ["config", "schema", "--out", "/dev/null"])
    _check_refused(result, Path("/dev/null"), None)
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and (after.st_ino, after.st_rdev) == (before.st_ino, before.st_rdev)
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    result = CliRunner().invoke(main, ["config", "schema", "--out", str(fifo)])
    _check_refused(result, fifo, None)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo.json"]  # no temporary file left
    result = CliRunner().invoke(main, ["config", "schema", "--out", str(tmp_path)])
    _check_refused(result, tmp_path, None)


def test_os_errors_are_one_error_line_with_nothing_half_written(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        target = ro / "schema.json"
        result = CliRunner().invoke(main, ["config", "schema", "--out", str(target)])
        if os.geteuid() != 0:  # root writes anywhere
            _check_refused(result, None, None)
            assert str(ro) in result.output
        else:
            assert result.exit_code == 0
    finally:
        ro.chmod(0o700)
    assert not any(p.name.endswith(".tmp") for p in ro.iterdir())
    long_out = tmp_path / ("b" * 300 + ".json")
    result = CliRunner().invoke(main, ["config", "schema", "--out", str(long_out)])
    _check_refused(result, None, None)
    assert "too long" in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ro"]


def test_atomic_write_leaves_nothing_when_the_disk_is_full(tmp_path, monkeypatch):
    import errno

    from actionbench.core.errors import OutputError
    from actionbench.core.provenance import atomic_write_bytes

    real_fsync = os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OutputError, match="No space left"):
        atomic_write_bytes(tmp_path / "x.json", b"{}")
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert list(tmp_path.iterdir()) == []


# -- one writer per results folder ----------------------------------------------------------

HOLDER = textwrap.dedent("""
    import sys, time
    from actionbench.core.locks import acquire
    lock = acquire(sys.argv[1], sys.argv[2], "actionbench holder-test")
    print("held", flush=True)
    time.sleep(120)
""")


def _start_holder(folder: Path, key: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder), key], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_second_writer_is_refused_and_a_killed_holders_lock_is_taken_over(tmp_path):
    from actionbench.core.errors import LockError
    from actionbench.core.locks import acquire

    folder = tmp_path / "results" / "table-real-pick"
    proc = _start_holder(folder, "evaluate")
    try:
        with pytest.raises(LockError, match=f"pid {proc.pid}") as err:
            acquire(folder, "evaluate")
        assert "holder-test" in str(err.value) and str(folder) in str(err.value)
        acquire(folder, "train-joint_velocity-seed0").release()  # another key is another writer's
        # the CLI refuses a second eval into the folder, with the holder named
        result = CliRunner().invoke(main, ["eval", "table-real-pick", "--action-space", "joint_velocity", "--episodes", "1",
                                           "--out", str(tmp_path / "results")])
        _check_refused(result, None, None)
        assert f"pid {proc.pid}" in result.output
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    # a stale lock (its process killed) is free again: taken over, then freed on release
    lock = acquire(folder, "evaluate")
    assert json.loads(lock.path.read_text())["pid"] == os.getpid()
    lock.release()
    assert not lock.path.exists()


def test_two_processes_racing_for_one_lock_get_one_winner(tmp_path):
    racer = textwrap.dedent("""
        import sys, time
        from actionbench.core.errors import LockError
        from actionbench.core.locks import acquire
        t = float(sys.argv[2])
        while time.time() < t:
            pass
        try:
            lock = acquire(sys.argv[1], "evaluate")
            print("won", flush=True)
            time.sleep(1.0)
        except LockError:
            print("refused", flush=True)
    """)
    start = time.time() + 1.0
    procs = [subprocess.Popen([sys.executable, "-c", racer, str(tmp_path), str(start)], stdout=subprocess.PIPE, text=True)
             for _ in range(3)]
    outs = sorted(p.communicate(timeout=60)[0].strip() for p in procs)
    assert outs == ["refused", "refused", "won"], outs


def test_a_forked_childs_copy_of_a_lock_does_not_free_it(tmp_path):
    """A worker process forked while the lock is held (its copy of the lock object dies
    with it) leaves the parent's lock file and flock in place."""
    import os

    from actionbench.core.errors import LockError
    from actionbench.core.locks import acquire

    lk = acquire(tmp_path, "evaluate", command="parent")
    pid = os.fork()
    if pid == 0:  # child: drop its copy of the lock, as a worker's garbage collection would
        try:
            lk.release()
        finally:
            os._exit(0)
    os.waitpid(pid, 0)
    assert (tmp_path / ".locks" / "evaluate.lock").exists()
    with pytest.raises(LockError):
        acquire(tmp_path, "evaluate", command="third")
    lk.release()
    acquire(tmp_path, "evaluate", command="after").release()
