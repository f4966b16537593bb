"""The twin backend (MuJoCo C stand-in robot), the shared protocol loop and the scripted pick.

Checks: the emulated 1 kHz joint impedance and velocity controllers track their
commands; commands act after the command latency; the camera frame is the configured
latency old, goes through the real image pipeline and shows the red cuboid where the
camera model projects it; the scripted pick succeeds on fixed protocol trials; episode
records have exactly ``EPISODE_COLUMNS``; NaN actions are counted and never reach the
robot; failed grasps are counted and end the trial at the limit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from actionbench.core.experiments import load_experiment
from actionbench.core.results import EPISODE_COLUMNS, TERMINATIONS
from actionbench.plugins.backends import episode_loop as EL
from actionbench.plugins.backends.env_spec import make_env_spec
from actionbench.plugins.backends.twin import TwinParams
from actionbench.plugins.backends.twin_io import TwinRobotIO

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cfg():
    return load_experiment("table-real-pick")[0]


def _spec(cfg, space, **updates):
    ev = cfg.evaluation
    return make_env_spec(cfg, space, scale=ev.action_scales[space], ee_x_min=ev.ee_x_min.get(space),
                         param_updates={"base": "measured", **updates} if space in ("ee_pose_increment", "ee_pose_velocity", "joint_position_increment") else updates)


@pytest.fixture(scope="module")
def dq_spec(cfg):
    return _spec(cfg, "joint_position_increment")


@pytest.fixture(scope="module")
def dx_spec(cfg):
    return _spec(cfg, "ee_pose_increment")


def _twin(spec, render=False, **params):
    return TwinRobotIO(spec, TwinParams(**params), render=render)


def test_scene_state_is_a_snapshot_not_a_view(cfg):
    """Consecutive scenes differ where the world moved: the protocol's pushed distance is
    the sum of the cuboid's planar steps between them (with views into MjData both scenes
    were the same live array and every pushed distance read 0.000 m)."""
    import mujoco

    from actionbench.tasks import metrics as M

    push_cfg = load_experiment("table-real-push")[0]
    io = _twin(_spec(push_cfg, "joint_velocity"), joint_noise_std=0.0)
    try:
        io.reset_scene(EL.start_poses(push_cfg)[0])
        before = io.scene_state()
        b = io.ids["qpos_box"]
        io.data.qpos[b:b + 2] += np.array([0.03, -0.04])  # the cuboid slides 5 cm
        mujoco.mj_forward(io.model, io.data)
        after = io.scene_state()
        assert float(M.planar_step(after.box_pos, before.box_pos)) == pytest.approx(0.05, abs=1e-6)
        for name, x in zip(after._fields, after):
            for buf in (io.data.xpos, io.data.qpos, io.data.site_xpos, io.data.sensordata, io.data.xmat):
                assert not np.shares_memory(np.asarray(x), buf), name
    finally:
        io.close()


# ----------------------------------------------------------------------- controllers


def test_joint_position_step_is_tracked(cfg, dq_spec):
    io = _twin(dq_spec, joint_noise_std=0.0)
    try:
        io.reset_scene(EL.start_poses(cfg)[0])
        q0 = io.data.qpos[io._qa].copy()
        target = q0 + np.array([0.05, -0.05, 0.05, 0.05, 0.05, -0.05, 0.1])
        for _ in range(25):  # 1 s at 25 Hz
            io.send_joint_position(target)
            io.wait_for_next_cycle()
        assert np.max(np.abs(io.data.qpos[io._qa] - target)) < 2e-3
        assert np.max(np.abs(io.data.qvel[io._va])) < 0.02
        m = io.read()
        assert m.q.shape == (7,) and m.ee_pos.shape == (3,) and m.ee_rot.shape == (3, 3)
        assert abs(m.t_state - io.data.time) < 1e-12
    finally:
        io.close()


def test_joint_velocity_command_is_tracked(cfg, dq_spec):
    io = _twin(dq_spec, joint_noise_std=0.0)
    try:
        io.reset_scene(EL.start_poses(cfg)[0])
        v = np.array([0.1, -0.1, 0.1, 0.1, 0.2, -0.2, 0.2])
        q0 = io.data.qpos[io._qa].copy()
        for _ in range(25):
            io.send_joint_velocity(v)
            io.wait_for_next_cycle()
        assert np.max(np.abs(io.data.qvel[io._va] - v)) < 0.01
        moved = io.data.qpos[io._qa] - q0
        assert np.all(np.abs(moved - v * 1.0) < 0.06)  # 1 s at v, less the first ~0.1 s lag
        # a velocity target expires without new commands (franky/the watchdog stop the arm)
        io.advance(0.5)
        assert np.max(np.abs(io.data.qvel[io._va])) < 0.01
    finally:
        io.close()


def test_command_takes_effect_after_latency(cfg, dq_spec):
    io = _twin(dq_spec, joint_noise_std=0.0, command_latency_s=0.004)
    try:
        io.reset_scene(EL.start_poses(cfg)[0])
        q0 = io.data.qpos[io._qa].copy()
        io.send_joint_position(q0 + 0.1)
        io.advance(0.003)
        assert np.allclose(io._target, q0)
        io.advance(0.002)
        assert np.allclose(io._target, q0 + 0.1)
    finally:
        io.close()


def test_sensor_noise_on_joint_readings(cfg, dq_spec):
    io = _twin(dq_spec, joint_noise_std=0.001)
    try:
        io.reset_scene(EL.start_poses(cfg)[0])
        true_q = io.data.qpos[io._qa].copy()
        errs = np.array([io.read().q - true_q for _ in range(200)])
        assert 0.0007 < errs.std() < 0.0013
        assert abs(errs.mean()) < 3e-4
    finally:
        io.close()


# ----------------------------------------------------------------------- camera


def test_image_pipeline_and_cube_where_expected(cfg, dx_spec):
    from actionbench.plugins.backends.image_pipeline import preprocess

    io = _twin(dx_spec, render=True, camera_latency_s=0.033)
    try:
        ep = EL.start_poses(cfg)[2]  # cuboid near the middle of the start range
        io.reset_scene(ep)
        io.wait_for_next_cycle()
        m = io.read()
        assert m.image.shape == (480, 640, 3) and m.image.dtype == np.uint8
        assert abs((m.t_state - m.t_image) - 0.033) < 1.5e-3  # the frame is the camera latency old
        px = preprocess(m.image, 64)
        assert px.shape == (64, 64, 3) and px.dtype == np.float32
        assert 0.0 <= px.min() and px.max() <= 1.0
        # where the camera model (MuJoCo: looks along -z, y up) projects the cuboid's top
        d = io.data
        cam = io._cam
        top = d.xpos[io._box_body] + np.array([0.0, 0.0, io.box_half[2]])
        local = d.cam_xmat[cam].reshape(3, 3).T @ (top - d.cam_xpos[cam])
        f = 32.0 / math.tan(math.radians(dx_spec.ids["fovy"]) / 2)  # 480x480 crop -> 64 px
        u = 32.0 + f * local[0] / -local[2]
        v = 32.0 - f * local[1] / -local[2]
        assert 0 <= u < 64 and 0 <= v < 64, (u, v)
        r, g, b = px[int(v), int(u)]
        assert r > 0.4 and g < 0.2 and b < 0.2, (u, v, px[int(v), int(u)])
        red = (px[..., 0] > 0.4) & (px[..., 1] < 0.2) & (px[..., 2] < 0.2)
        ys, xs = np.nonzero(red)
        assert len(xs) > 10
        assert abs(xs.mean() + 0.5 - u) < 5 and abs(ys.mean() + 0.5 - v) < 5
        # and the scripted policy's image path finds it there too
        from actionbench.plugins.policies.scripted_pick_impl import detect_red_blob

        blob = detect_red_blob(px)
        assert blob is not None and abs(blob[0] - u) < 5 and abs(blob[1] - v) < 5
    finally:
        io.close()


# ----------------------------------------------------------------------- protocol


def test_start_poses_fixed_and_in_range(cfg):
    a, b = EL.start_poses(cfg), EL.start_poses(cfg)
    assert a == b and len(a) == cfg.evaluation.trials
    sp = cfg.evaluation.start_poses
    for e in a:
        assert sp.x_range[0] <= e.box_xy[0] <= sp.x_range[1]
        assert sp.y_range[0] <= e.box_xy[1] <= sp.y_range[1]
        assert sp.yaw_range[0] <= e.box_yaw <= sp.yaw_range[1]
    assert len({e.seed for e in a}) == len(a)


def test_scripted_pick_succeeds_on_fixed_trials(cfg, dx_spec):
    from actionbench.plugins.policies.scripted_pick import ScriptedPick, ScriptedPickParams

    policy = ScriptedPick(ScriptedPickParams(), task=dx_spec.task, action_space=dx_spec.action_space)
    io = _twin(dx_spec, render=True)
    records = []
    try:
        episodes = EL.start_poses(cfg)
        chosen = [episodes[0], episodes[5], episodes[11]]  # x/y spread over the start range
        EL.run_protocol_episodes(dx_spec, io, policy, chosen, records.append, backend="twin")
    finally:
        io.close()
    assert len(records) == 3
    for r in records:
        assert tuple(r) == EPISODE_COLUMNS
        assert r["termination"] in TERMINATIONS
    assert sum(r["success"] for r in records) == 3, [(r["termination"], r["steps"]) for r in records]
    for r in records:
        assert r["time_to_success_s"] == pytest.approx(r["steps"] * cfg.robot.ctrl_dt)
        assert r["time_to_success_s"] < cfg.evaluation.time_limit_s
        assert r["failed_grasps"] == 0 and r["nan_actions"] == 0
        assert r["floor_collision_steps"] == 0
        assert r["jerk_mean"] > 0 and math.isfinite(r["jerk_mean"])
        assert r["backend"] == "twin" and r["action_space"] == "ee_pose_increment" and r["policy"] == "scripted_pick"


class _RecordingTwin(TwinRobotIO):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.sent = []

    def send_joint_position(self, q_target):
        self.sent.append(np.array(q_target, dtype=float))
        super().send_joint_position(q_target)

    def send_joint_velocity(self, qd_target):
        self.sent.append(np.array(qd_target, dtype=float))
        super().send_joint_velocity(qd_target)


class _NaNEveryOther:
    name = "nan_every_other"

    def __init__(self, adim):
        self.adim, self.k = adim, 0

    def reset(self, episode):
        self.k = 0

    def act(self, obs, privileged):
        self.k += 1
        a = np.full(self.adim, 0.3, dtype=np.float32)
        if self.k % 2:
            a[3] = np.nan
        return a


@pytest.mark.parametrize("space", ["joint_velocity", "ee_pose_increment"])
def test_nan_actions_counted_not_passed_on(cfg, space):
    spec = _spec(cfg, space)
    io = _RecordingTwin(spec, TwinParams(), render=False)
    ev = cfg.evaluation.model_copy(update={"time_limit_s": 0.4})
    records = []
    try:
        EL.run_protocol_episodes(spec, io, _NaNEveryOther(spec.action_dim), EL.start_poses(cfg)[:1], records.append,
                                 backend="twin", cfg_eval=ev)
    finally:
        io.close()
    (r,) = records
    assert tuple(r) == EPISODE_COLUMNS
    assert r["termination"] == "timeout" and r["steps"] == 10
    assert r["nan_actions"] == 5
    assert len(io.sent) == 10 and all(np.all(np.isfinite(c)) for c in io.sent)


class _GraspInTheAir:
    """Goes down a little, then keeps closing the gripper on nothing."""

    name = "grasp_in_the_air"

    def __init__(self):
        self.calls = 0

    def reset(self, episode):
        self.calls = 0

    def act(self, obs, privileged):
        ee_z = float(obs["_prop"][-2])
        a = np.zeros(8, dtype=np.float32)
        if ee_z > 0.17:
            a[2] = -0.5
            a[7] = 1.0
        else:
            a[7] = -1.0
        return a


def test_failed_grasps_counted_and_end_the_trial(cfg, dx_spec):
    io = _twin(dx_spec, render=False)
    records = []
    try:
        EL.run_protocol_episodes(dx_spec, io, _GraspInTheAir(), EL.start_poses(cfg)[:1], records.append, backend="twin")
    finally:
        io.close()
    (r,) = records
    assert r["termination"] == "failed_grasps", r
    assert r["failed_grasps"] == cfg.evaluation.max_failed_grasps
    assert not r["success"] and math.isnan(r["time_to_success_s"])


def test_scripted_pick_full_protocol_twelve_trials(cfg, dx_spec):
    """All 12 protocol trials of table-real-pick (state only: the privileged path never
    reads pixels and rendering changes neither physics nor the noise stream)."""
    from actionbench.plugins.policies.scripted_pick import ScriptedPick, ScriptedPickParams

    policy = ScriptedPick(ScriptedPickParams(), task=dx_spec.task, action_space=dx_spec.action_space)
    io = _twin(dx_spec, render=False)
    records = []
    try:
        EL.run_protocol_episodes(dx_spec, io, policy, EL.start_poses(cfg), records.append, backend="twin")
    finally:
        io.close()
    assert len(records) == 12
    assert sum(r["success"] for r in records) >= 11, [(r["episode"], r["termination"]) for r in records]


class _Operator:
    def __init__(self, twin):
        self.twin, self.placed = twin, []

    def place_cube(self, episode):
        self.placed.append(episode.index)
        self.twin.place_cube(episode)


def test_real_code_path_on_the_twin(cfg, dx_spec):
    """The real backend's path through the loop (safety layer, homing by move_to_joints,
    an operator placing the cuboid, no privileged state: the script localizes the cuboid
    in the image) runs on the twin, and gives the real robot's record (no contact sensors)."""
    from actionbench.plugins.backends.real.safety import SafetyLayer, SafetyParams
    from actionbench.plugins.policies.scripted_pick import ScriptedPick, ScriptedPickParams

    twin = _twin(dx_spec, render=True)
    io = SafetyLayer(twin, SafetyParams(watchdog_timeout_s=30.0))
    operator = _Operator(twin)
    policy = ScriptedPick(ScriptedPickParams(), task=dx_spec.task, action_space=dx_spec.action_space)
    records = []
    try:
        EL.run_protocol_episodes(dx_spec, io, policy, EL.start_poses(cfg)[3:4], records.append, backend="real",
                                 operator=operator)
    finally:
        io.close()
    (r,) = records
    assert operator.placed == [3]
    assert tuple(r) == EPISODE_COLUMNS
    assert r["success"], r
    assert math.isnan(r["cube_collision_steps"]) and math.isnan(r["pushed_distance_m"]) and math.isnan(r["return"])
    assert math.isnan(r["net_displacement_m"])  # the real robot does not track the cuboid
    assert r["robot_collisions"] == 0


def test_twin_backend_plugin_runs_episodes(cfg, dx_spec):
    from actionbench.core.registry import get_registry
    from actionbench.plugins.policies.scripted_pick import ScriptedPick, ScriptedPickParams

    backend = get_registry().get("backend", "twin")(TwinParams())
    policy = ScriptedPick(ScriptedPickParams(), task=dx_spec.task, action_space=dx_spec.action_space)
    records = []
    backend.run_episodes(dx_spec, policy, EL.start_poses(cfg)[7:8], records.append)
    (r,) = records
    assert r["success"] and r["backend"] == "twin" and tuple(r) == EPISODE_COLUMNS


def test_crop_render_is_the_full_frames_crop(cfg, dx_spec):
    """The policy input rendered from the crop alone (a framebuffer as wide as the crop's
    right edge, the same 640x480 viewport) is pixel for pixel the full frame's crop, on
    frames along a moving arm; and an unread frame is never rendered."""
    from actionbench.plugins.backends.image_pipeline import centre_square_crop, preprocess

    io = TwinRobotIO(dx_spec, TwinParams())
    try:
        ep = EL.start_poses(cfg)[3]
        io.reset_scene(ep)
        q0 = io.read().q.copy()
        assert io.frames_rendered == {"full": 0, "crop": 0}  # nothing read the image
        for k in range(6):
            io.send_joint_position(q0 + 0.08 * k * np.array([1, -1, 1, 1, -1, 1, 1]))
            io.advance(0.2)
            m = io.read()
            px = m.policy_pixels(64)
            crop = io._frame_cache[2].copy()
            io._frame_cache = None
            full = m.image  # renders the full 640x480 frame now
            assert np.array_equal(crop, centre_square_crop(full))
            assert np.array_equal(px, preprocess(full, 64))
        assert io.frames_rendered == {"full": 6, "crop": 6}
    finally:
        io.close()


def test_lazy_observation_reads_like_a_dict():
    calls = []

    def make():
        calls.append(1)
        return np.ones(2)

    obs = EL._Observation({"_prop": np.zeros(3)}, "pixels/view_0", make)
    assert "pixels/view_0" in obs and not calls
    assert obs["_prop"].shape == (3,) and not calls
    assert obs["pixels/view_0"].shape == (2,) and len(calls) == 1
    obs2 = EL._Observation({"_prop": np.zeros(3)}, "pixels/view_0", make)
    assert set(dict(obs2)) == {"_prop", "pixels/view_0"} and len(calls) == 2
    obs3 = EL._Observation({"_prop": np.zeros(3)}, "pixels/view_0", make)
    assert sorted({**obs3}) == ["_prop", "pixels/view_0"] and obs3.get("pixels/view_0") is not None
    with pytest.raises(KeyError):
        obs3["nope"]


def test_parallel_trials_match_serial_and_resume(cfg, tmp_path):
    """reproduce's trial loop with 2 worker processes writes the same episodes.csv as one
    process; killed half way (here: half the trials on file), it finishes the rest."""
    from actionbench.plugins.report.reproduce import backend_for, evaluate_runs, extra_runs, trained_runs

    path = load_experiment("table-real-pick")[1]
    eps = EL.start_poses(cfg)[:2]
    runs = [r for r in trained_runs(cfg, "shipped", None)[0] if r.action_space == "joint_velocity"] + extra_runs(cfg)
    backend = backend_for(cfg, "twin")
    ser = evaluate_runs(cfg, path, runs, backend, tmp_path / "serial", eps, jobs=1)
    par = evaluate_runs(cfg, path, runs, backend, tmp_path / "par", eps, jobs=2)
    for a, b in zip(ser, par):
        assert (a / "episodes.csv").read_text() == (b / "episodes.csv").read_text()
        assert (b / "DONE").exists()
    # resume: drop the last trial of the first run and its DONE; the rerun redoes only it
    f = par[0] / "episodes.csv"
    lines = f.read_text().splitlines(keepends=True)
    f.write_text("".join(lines[:-1]))
    (par[0] / "DONE").unlink()
    evaluate_runs(cfg, path, runs, backend, tmp_path / "par", eps, jobs=2)
    assert f.read_text() == (ser[0] / "episodes.csv").read_text() and (par[0] / "DONE").exists()
