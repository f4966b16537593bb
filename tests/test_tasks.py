"""Task rewards, success band edges and metrics on hand-constructed states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from actionbench.core import ResetSample, SceneState
from actionbench.tasks import metrics as M
from actionbench.tasks.pick_cuboid import PandaPickCuboid, PandaPickCuboidParams
from actionbench.tasks.push_cuboid import PandaPushCuboid, PandaPushCuboidParams


def scene(**kw):
    base = dict(
        q=np.zeros(7), qd=np.zeros(7), qacc=np.zeros(7), finger_width=np.array(0.08),
        tcp_pos=np.array([0.57, 0.0, 0.2]), gripper_pos=np.array([0.57, 0.0, 0.2]),
        box_pos=np.array([0.57, 0.0, 0.03]), box_rot=np.eye(3),
        floor_contact=np.array(False), left_pad_box=np.array(False), right_pad_box=np.array(False),
        hand_box=np.array(False), arm_box=np.array(False), self_contact=np.array(False),
        base_pos=np.array([0.57, 0.0, 0.001]), cam_pos=np.zeros(3), cam_rot=np.eye(3),
    )
    base.update({k: np.asarray(v) for k, v in kw.items()})
    return SceneState(**base)


RESET = ResetSample(np.array([0.57, 0, 0.2]), np.array([0.57, 0, 0.03]), np.array([1.0, 0, 0, 0]), np.array([0.57, 0.0, 0.2]), np.array(False))


def test_pick_reward_terms_hand_computed():
    task = PandaPickCuboid(PandaPickCuboidParams())
    s = scene(gripper_pos=[0.57, 0.0, 0.13])  # 0.10 m above the box
    info = task.init_info(s)
    r, info, m = task.step(s, info, RESET)
    assert r == 0.0  # first step of an episode gives no reward
    g1 = 1 - math.tanh(5 * 0.10)
    assert m["reward_gripper_box"] == pytest.approx(g1)
    assert m["reward_box_target"] == 0.0  # not reached yet
    assert float(info.best) == pytest.approx(4 * g1 + 0.25)
    # second step: gripper on the box (reached latches), box still on the floor
    s2 = scene(gripper_pos=[0.57, 0.0, 0.035])
    r2, info2, m2 = task.step(s2, info, RESET)
    g1b = 1 - math.tanh(5 * 0.005)
    g2b = 1 - math.tanh(5 * (0.9 * 0.17 + 0.0))
    total = 4 * g1b + 8 * g2b + 0.25
    assert bool(info2.reached)
    assert float(r2) == pytest.approx(total - (4 * g1 + 0.25), rel=1e-6)
    # a worse step gives 0, never negative
    r3, _, _ = task.step(s, info2, RESET)
    assert float(r3) == 0.0


@pytest.mark.parametrize("z,ok", [(0.171, True), (0.2, True), (0.229, True), (0.169, False), (0.231, False)])
def test_pick_success_band(z, ok):
    task = PandaPickCuboid(PandaPickCuboidParams())
    assert bool(task.success(scene(box_pos=[0.57, 0, z]), RESET)) is ok


@pytest.mark.parametrize("guided", [True, False])
def test_guided_start_at_the_target_earns_the_success_reward(guided):
    """The reference's rule: a guided start's reward and termination use the raw success
    (reference-code-facts §5.1, 'Guided exploration'). Hand-built: the gripper on the
    cuboid, the cuboid at the target; the reward is the whole weighted sum g over the
    previous best 0, the success term (2.0) included, guided or not."""
    task = PandaPickCuboid(PandaPickCuboidParams())
    reset = RESET._replace(guided=np.array(guided), target_pos=np.array([0.57, 0.0, 0.2]))
    s = scene(box_pos=[0.57, 0.0, 0.2], gripper_pos=[0.57, 0.0, 0.2])
    assert bool(task.success(s, reset))
    info = task.init_info(s)._replace(first=np.array(False), reached=np.array(True))
    r, _, _ = task.step(s, info, reset)
    assert float(r) == pytest.approx(4 + 8 + 0.25 + 0.5 + 2.0, rel=1e-6)


def test_evaluation_task_draws_no_guided_start():
    task = PandaPickCuboid(PandaPickCuboidParams())
    u = np.random.default_rng(0).random((4096, task.reset_uniforms))
    assert 150 < int(np.sum(task.sample_reset(u).guided)) < 260  # training: p = 0.05
    assert not np.any(task.for_evaluation().sample_reset(u).guided)
    asked = PandaPickCuboid(PandaPickCuboidParams(eval_guided_reset_prob=0.5)).for_evaluation()
    assert 1900 < int(np.sum(asked.sample_reset(u).guided)) < 2200


def test_pick_floor_penalty_and_failed():
    task = PandaPickCuboid(PandaPickCuboidParams())
    assert bool(task.failed(scene(box_pos=[1.5, 0, 0.03])))
    assert bool(task.failed(scene(box_pos=[np.nan, 0, 0.03])))
    assert not bool(task.failed(scene()))


def test_push_reward_hand_computed():
    task = PandaPushCuboid(PandaPushCuboidParams())
    s0 = scene(box_pos=[0.57, 0.0, 0.02], gripper_pos=[0.57, 0.0, 0.12])
    info = task.init_info(s0)
    r0, info, _ = task.step(s0, info, RESET)
    assert float(r0) == pytest.approx(-0.5 * 0.10)
    s1 = scene(box_pos=[0.60, 0.04, 0.02], gripper_pos=[0.60, 0.04, 0.12], floor_contact=True)
    r1, _, m = task.step(s1, info, RESET)
    assert float(m["reward_displacement"]) == pytest.approx(0.05)
    assert float(r1) == pytest.approx(5 * 0.05 - 0.5 * 0.10 - 0.1)
    # outside the white base: no displacement reward
    s2 = scene(box_pos=[0.75, 0.04, 0.02], gripper_pos=[0.75, 0.04, 0.12])
    r2, _, _ = task.step(s2, info, RESET)
    assert float(r2) == pytest.approx(-0.5 * 0.10)


def test_proprio_layout_and_independent_noise():
    task = PandaPickCuboid(PandaPickCuboidParams())
    noise = np.zeros(15)
    noise[0] = 1.0  # only q1's noise
    p = task.proprio(scene(), np.zeros(8), np.array(True), noise)
    assert p.shape == (24,)
    ref = task.proprio(scene(), np.zeros(8), np.array(True), np.zeros(15))
    assert p[0] != ref[0] and p[7] == ref[7]  # qdot feature unaffected by q's noise
    assert p[-2] == pytest.approx(0.2) and p[-1] == 1.0  # true EE height, grasp flag
    push = PandaPushCuboid(PandaPushCuboidParams()).proprio(scene(), np.zeros(7), np.array(False), np.zeros(15))
    assert push.shape == (22,)


def test_jerk_of_a_cubic():
    dt = 0.04
    t = np.arange(6) * dt
    # q = t^3 on every joint: qacc = 6 t, jerk = 6 rad/s^3 per joint
    qacc = 6 * t[:, None] * np.ones((1, 7))
    j = [float(M.jerk(qacc[i], qacc[i - 1], dt, np.array(i == 0))) for i in range(1, 6)]
    np.testing.assert_allclose(j, 6 * math.sqrt(7), rtol=1e-9)
    assert float(M.jerk(qacc[1], qacc[0], dt, np.array(True))) == 0.0


def test_distance_of_a_straight_push():
    xs = np.linspace(0.5, 0.6, 11)
    path = np.stack([xs, np.zeros_like(xs), np.full_like(xs, 0.02)], -1)
    total = sum(float(M.planar_step(path[i], path[i - 1])) for i in range(1, 11))
    assert total == pytest.approx(0.1)


def test_cube_collision_excludes_two_finger_grasp():
    f, t = np.array(False), np.array(True)
    assert not bool(M.cube_collision(f, t, t, f))
    assert bool(M.cube_collision(f, t, f, f))
    assert bool(M.cube_collision(t, f, f, f))
    assert bool(M.cube_collision(f, f, f, t))


def test_proxy_distance_conditions():
    ee0, ee1 = np.array([0.5, 0, 0.04]), np.array([0.51, 0, 0.04])
    assert float(M.pushed_distance_proxy_step(ee1, ee0, np.array(True))) == pytest.approx(0.01)
    assert float(M.pushed_distance_proxy_step(ee1, ee0, np.array(False))) == 0.0
    high = ee1 + np.array([0, 0, 0.1])
    assert float(M.pushed_distance_proxy_step(high, ee0 + np.array([0, 0, 0.1]), np.array(True))) == 0.0


@pytest.mark.parametrize("task_cls,params", [(PandaPickCuboid, PandaPickCuboidParams), (PandaPushCuboid, PandaPushCuboidParams)])
def test_place_box_sets_the_protocol_start(task_cls, params):
    import jax.numpy as jnp

    task = task_cls(params())
    u = np.full((2, task.reset_uniforms), 0.01)  # guided for pick (u < 0.05)
    for xp in (np, jnp):
        r = task.sample_reset(xp.asarray(u))
        placed = task.place_box(r, xp.asarray([[0.55, 0.05], [0.6, -0.02]]), xp.asarray([0.0, np.pi / 2]))
        np.testing.assert_allclose(np.asarray(placed.box_pos)[:, :2], [[0.55, 0.05], [0.6, -0.02]], atol=1e-6)
        np.testing.assert_allclose(np.asarray(placed.box_pos)[:, 2], np.asarray(r.box_pos)[:, 2])
        np.testing.assert_allclose(np.asarray(placed.box_quat)[1], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-6)
        assert not np.asarray(placed.guided).any()
        if task.has_gripper:
            np.testing.assert_allclose(np.asarray(placed.target_pos), [[0.55, 0.05, 0.2], [0.6, -0.02, 0.2]], atol=1e-6)
        else:
            np.testing.assert_array_equal(np.asarray(placed.target_pos), np.asarray(r.target_pos))
