"""PandaPickCuboid: reach, grasp and lift a 4x4x6 cm red cuboid to the success band.

Reward (reference-code-facts §5.1; paper eq. 1): the max-improvement scheme
r_t = max(0, g_t - max_{i<t} g_i), r = 0 on the first step, over
g = 4 gripper_box + 8 box_target + 0.25 no_floor_collision + 0.5 lifted + 2 success.
The weights are the reference code's; the paper's table lists the first two swapped
(see docs/deviations.md).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

from pydantic import Field

from actionbench.core import ResetSample, Task, TaskParams
from actionbench.core.arrays import namespace
from actionbench.core.params import OrderedRange

from .common import cuboid, floor_and_light, joint_features, out_of_bounds, place_box, uniform, yaw_quat
from .scene import robot_contact_sensors

BOX_HALF = (0.02, 0.02, 0.03)


class PickInfo(NamedTuple):
    best: object  # (...,) best-so-far weighted reward g
    reached: object  # (...,) bool latch: gripper came within 12 mm of the cuboid
    first: object  # (...,) bool, the next step is the episode's first


class PandaPickCuboidParams(TaskParams):
    kind: Literal["PandaPickCuboid"] = "PandaPickCuboid"
    episode_seconds: float = Field(6.0, gt=0, description="Training episode length [s] (150 steps at 25 Hz).")
    target_height: float = Field(0.2, gt=0, description="Height of the lift target above the floor [m] (> 0).")
    success_threshold: float = Field(0.03, gt=0, description="Success when |box z - target_height| < this [m] (17-23 cm).")
    ee_x: OrderedRange = Field((0.55, 0.59), description="Start TCP x range [m].")
    ee_y: OrderedRange = Field((-0.01, 0.01), description="Start TCP y range [m].")
    ee_z: OrderedRange = Field((0.195, 0.205), description="Start TCP z range [m].")
    box_dx: OrderedRange = Field((-0.05, 0.05), description="Cuboid x offset from the start TCP x [m].")
    box_y: OrderedRange = Field((-0.1, 0.1), description="Cuboid start y [m].")
    guided_reset_prob: float = Field(
        0.05, ge=0, le=1,
        description="Training: probability of starting with the cuboid already grasped (the reference's guided "
        "exploration). A guided episode earns the success reward and ends on success, as a free one does; the "
        "logged success metric leaves it out and counts it as `guided_start`.")
    eval_guided_reset_prob: float = Field(
        0.0, ge=0, le=1,
        description="Evaluation (the trainer's periodic evaluations, the sim backend): probability of a guided "
        "start. 0 (default): evaluations measure the task from free starts only.")
    w_gripper_box: float = 4.0
    w_box_target: float = 8.0
    w_no_floor_collision: float = 0.25
    w_lifted: float = 0.5
    w_success: float = 2.0
    lifted_height: float = Field(0.05, ge=0, description="Box z above which the 'lifted' bonus counts [m].")
    reach_threshold: float = Field(0.012, gt=0, description="Gripper-box distance that latches 'reached' [m].")
    joint_noise_std: float = Field(0.1, ge=0, description="Std of the noise on q and qdot in _prop.")
    ee_height_noise_std: float = Field(0.01, ge=0, description="Std of the noise on the EE height in _prop [m].")


class PandaPickCuboid(Task):
    name = "PandaPickCuboid"
    Params = PandaPickCuboidParams
    action_dim = 8
    has_gripper = True
    reset_uniforms = 6
    metric_names = ("reward_gripper_box", "reward_box_target", "reward_no_floor", "lifted")
    #: 1: a guided start earns the success reward and ends on success (the reference's
    #: rule); 0 denied both, so a guided episode could only fail
    revision = 1
    revision_history = {0: "a guided start could not earn the success reward or end on success, and the run's "
                           "evaluations drew guided starts (p = 0.05) and counted them as failed episodes, so its "
                           "evaluated success is at most 1 minus their share (docs/deviations.md, guided starts)"}

    def for_evaluation(self):
        p = self.params
        if p.eval_guided_reset_prob == p.guided_reset_prob:
            return self
        return type(self)(p.model_copy(update={"guided_reset_prob": p.eval_guided_reset_prob}))

    def scene(self):
        return [*floor_and_light(), cuboid("box", BOX_HALF, (0.57, 0.0, BOX_HALF[2])), *robot_contact_sensors("box")]

    def sample_reset(self, u):
        xp = namespace(u)
        p = self.params
        ex = uniform(u[..., 0], *p.ee_x)
        ee = xp.stack([ex, uniform(u[..., 1], *p.ee_y), uniform(u[..., 2], *p.ee_z)], axis=-1)
        bx = ex + uniform(u[..., 3], *p.box_dx)
        by = uniform(u[..., 4], *p.box_y)
        box = xp.stack([bx, by, xp.full_like(bx, BOX_HALF[2])], axis=-1)
        target = xp.stack([bx, by, xp.full_like(bx, p.target_height)], axis=-1)
        guided = u[..., 5] < p.guided_reset_prob
        return ResetSample(ee, box, yaw_quat(xp.zeros_like(bx)), target, guided)

    def place_box(self, reset, box_xy, box_yaw):
        return place_box(reset, box_xy, box_yaw, target_height=self.params.target_height)

    def init_info(self, scene):
        xp = namespace(scene.box_pos)
        z = xp.zeros(scene.box_pos.shape[:-1], dtype=scene.box_pos.dtype)
        return PickInfo(z, xp.zeros(z.shape, dtype=xp.bool), xp.ones(z.shape, dtype=xp.bool))

    def terms(self, scene, info, reset):
        xp = namespace(scene.box_pos)
        p = self.params
        d_grip = xp.sqrt(xp.sum((scene.box_pos - scene.gripper_pos) ** 2, axis=-1))
        reached = info.reached | (d_grip < p.reach_threshold)
        d_target = xp.sqrt(xp.sum((reset.target_pos - scene.box_pos) ** 2, axis=-1))
        eye = xp.eye(3, dtype=scene.box_rot.dtype)
        flat = xp.reshape(scene.box_rot - eye, scene.box_rot.shape[:-2] + (9,))[..., :6]
        rot_err = xp.sqrt(xp.sum(flat * flat, axis=-1))
        gripper_box = 1.0 - xp.tanh(5.0 * d_grip)
        box_target = (1.0 - xp.tanh(5.0 * (0.9 * d_target + 0.1 * rot_err))) * xp.astype(reached, d_grip.dtype)
        no_floor = 1.0 - xp.astype(scene.floor_contact, d_grip.dtype)
        lifted = xp.astype(scene.box_pos[..., 2] > p.lifted_height, d_grip.dtype)
        success = xp.astype(self.success(scene, reset), d_grip.dtype)
        return gripper_box, box_target, no_floor, lifted, success, reached

    def step(self, scene, info, reset):
        xp = namespace(scene.box_pos)
        p = self.params
        gb, bt, nf, lifted, success, reached = self.terms(scene, info, reset)
        g = p.w_gripper_box * gb + p.w_box_target * bt + p.w_no_floor_collision * nf + p.w_lifted * lifted + p.w_success * success
        g = xp.clip(g, -1e4, 1e4)
        best = xp.where(info.first, g, xp.maximum(info.best, g))
        reward = xp.where(info.first, xp.zeros_like(g), xp.maximum(g - info.best, 0.0))
        metrics = {"reward_gripper_box": gb, "reward_box_target": bt, "reward_no_floor": nf, "lifted": lifted}
        return reward, PickInfo(best, reached, xp.zeros_like(info.first)), metrics

    def success(self, scene, reset):
        """The cuboid's height in the success band, guided start or not: the success reward
        and the termination read this, as in the reference (a guided start exists to show
        the policy the terminal reward). Backends log guided episodes apart
        (``guided_start``), so the success metric stays the task's from free starts."""
        xp = namespace(scene.box_pos)
        return xp.abs(scene.box_pos[..., 2] - self.params.target_height) < self.params.success_threshold

    def failed(self, scene):
        return out_of_bounds(scene.box_pos)

    def proprio(self, scene, last_action, grasped, noise):
        xp = namespace(scene.q)
        qn, qdn = joint_features(scene.q, scene.qd, noise, self.params.joint_noise_std)
        h = scene.tcp_pos[..., 2:3] + self.params.ee_height_noise_std * noise[..., 14:15]
        g = xp.astype(grasped, scene.q.dtype)[..., None]
        return xp.concat([qn, qdn, last_action, h, g], axis=-1)
