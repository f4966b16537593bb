"""PandaPushCuboid: push a 6x4x4 cm red cuboid across a white base (US-Letter sheet).

Reward (paper eq. 2, reference §5.2): r = 5 [in base] ||dxy_box|| - 0.5 ||box - gripper||
- 0.1 [floor contact], clipped to +-1e3. No success flag: the metric is pushed distance.
"""

from __future__ import annotations

from typing import Literal, NamedTuple
from xml.etree import ElementTree as ET

from pydantic import Field

from actionbench.core import ResetSample, Task, TaskParams
from actionbench.core.arrays import namespace
from actionbench.core.params import OrderedRange

from .common import cuboid, floor_and_light, joint_features, out_of_bounds, place_box, uniform, yaw_quat
from .metrics import planar_step
from .scene import robot_contact_sensors

BOX_HALF = (0.03, 0.02, 0.02)
BOX_MASS = 0.048  # kg, the reference's compiled push cuboid (half the default density's mass)
BASE_CENTER = (0.57, 0.0)
BASE_HALF = (0.10795, 0.1397)


class PushInfo(NamedTuple):
    prev_box: object  # (..., 3)
    first: object


class PandaPushCuboidParams(TaskParams):
    kind: Literal["PandaPushCuboid"] = "PandaPushCuboid"
    episode_seconds: float = Field(12.0, gt=0, description="Episode length [s] (300 steps at 25 Hz).")
    ee_x: OrderedRange = Field((0.55, 0.59), description="Start TCP x range [m].")
    ee_y: OrderedRange = Field((-0.02, 0.02), description="Start TCP y range [m].")
    ee_z: OrderedRange = Field((0.195, 0.205), description="Start TCP z range [m].")
    box_yaw: OrderedRange = Field((-0.8, 0.8), description="Cuboid start yaw range [rad].")
    w_displacement: float = 5.0
    w_distance: float = 0.5
    w_floor: float = 0.1
    joint_noise_std: float = Field(0.1, ge=0)
    ee_height_noise_std: float = Field(0.01, ge=0)


class PandaPushCuboid(Task):
    name = "PandaPushCuboid"
    Params = PandaPushCuboidParams
    action_dim = 7
    has_gripper = False
    reset_uniforms = 6
    metric_names = ("reward_displacement", "reward_distance", "in_base")

    def scene(self):
        base = ET.Element("geom", {
            "name": "white_base", "type": "plane", "size": f"{BASE_HALF[0]} {BASE_HALF[1]} 0.001",
            "pos": f"{BASE_CENTER[0]} {BASE_CENTER[1]} 0.001", "rgba": "0.95 0.95 0.95 1", "contype": "0", "conaffinity": "0",
        })
        return [*floor_and_light(), ("worldbody", base), cuboid("box", BOX_HALF, (0.57, 0.0, BOX_HALF[2]), mass=BOX_MASS), *robot_contact_sensors("box")]

    def sample_reset(self, u):
        xp = namespace(u)
        p = self.params
        ee = xp.stack([uniform(u[..., 0], *p.ee_x), uniform(u[..., 1], *p.ee_y), uniform(u[..., 2], *p.ee_z)], axis=-1)
        bx = uniform(u[..., 3], BASE_CENTER[0] - BASE_HALF[0], BASE_CENTER[0] + BASE_HALF[0])
        by = uniform(u[..., 4], BASE_CENTER[1] - BASE_HALF[1], BASE_CENTER[1] + BASE_HALF[1])
        box = xp.stack([bx, by, xp.full_like(bx, BOX_HALF[2])], axis=-1)
        yaw = uniform(u[..., 5], *p.box_yaw)
        return ResetSample(ee, box, yaw_quat(yaw), xp.zeros_like(box), xp.zeros(bx.shape, dtype=xp.bool))

    def place_box(self, reset, box_xy, box_yaw):
        return place_box(reset, box_xy, box_yaw)  # push has no target

    def init_info(self, scene):
        xp = namespace(scene.box_pos)
        return PushInfo(scene.box_pos, xp.ones(scene.box_pos.shape[:-1], dtype=xp.bool))

    def in_base(self, scene):
        xp = namespace(scene.box_pos)
        dx = xp.abs(scene.box_pos[..., 0] - scene.base_pos[..., 0])
        dy = xp.abs(scene.box_pos[..., 1] - scene.base_pos[..., 1])
        return (dx <= BASE_HALF[0]) & (dy <= BASE_HALF[1]) & (scene.box_pos[..., 2] < 0.025)

    def step(self, scene, info, reset):
        xp = namespace(scene.box_pos)
        p = self.params
        prev = xp.where(info.first[..., None], scene.box_pos, info.prev_box)
        disp = planar_step(scene.box_pos, prev)
        inb = self.in_base(scene)
        dist = xp.sqrt(xp.sum((scene.box_pos - scene.gripper_pos) ** 2, axis=-1))
        floor = xp.astype(scene.floor_contact, dist.dtype)
        r = p.w_displacement * xp.astype(inb, dist.dtype) * disp - p.w_distance * dist - p.w_floor * floor
        r = xp.clip(r, -1e3, 1e3)
        metrics = {"reward_displacement": disp, "reward_distance": dist, "in_base": xp.astype(inb, dist.dtype)}
        return r, PushInfo(scene.box_pos, xp.zeros_like(info.first)), metrics

    def success(self, scene, reset):
        xp = namespace(scene.box_pos)
        return xp.zeros(scene.box_pos.shape[:-1], dtype=xp.bool)

    def failed(self, scene):
        return out_of_bounds(scene.box_pos)

    def proprio(self, scene, last_action, grasped, noise):
        xp = namespace(scene.q)
        qn, qdn = joint_features(scene.q, scene.qd, noise, self.params.joint_noise_std)
        h = scene.tcp_pos[..., 2:3] + self.params.ee_height_noise_std * noise[..., 14:15]
        return xp.concat([qn, qdn, last_action, h], axis=-1)
