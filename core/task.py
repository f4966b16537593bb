"""The Task interface: scene, initial-state distribution, reward, termination, metrics.

Task math is pure and array-API generic. Backends read their simulator (MJX ``Data``
or MuJoCo C ``MjData``, or the real robot) into a :class:`SceneState` and hand it to the
task, so the sim, twin and real backends share one reward/success/metric definition.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar, NamedTuple
from xml.etree import ElementTree as ET

from pydantic import Field

from .params import PluginParams
from .types import Array


class SceneState(NamedTuple):
    """One control step's view of the scene. Batch dims ``...`` lead every field.

    q, qd, qacc: (..., 7) arm joint position [rad], velocity [rad/s], acceleration [rad/s^2]
        (qacc after the last physics substep of the control step).
    finger_width: (...,) distance between the two fingers [m] (0 closed .. 0.08 open).
    tcp_pos: (..., 3) tool centre point [m]; gripper_pos: (..., 3) the reward's gripper site.
    box_pos: (..., 3) cuboid centre [m]; box_rot: (..., 3, 3) cuboid orientation.
    floor_contact: (...,) bool, hand or a finger touches the floor.
    left_pad_box, right_pad_box, hand_box: (...,) bool contacts with the cuboid.
    arm_box: (...,) bool, a link of the arm (not hand or fingers) touches the cuboid.
    self_contact: (...,) bool, two robot bodies touch each other.
    base_pos: (..., 3) centre of the push task's white base [m] (zeros if none).
    cam_pos: (..., 3), cam_rot: (..., 3, 3) wrist camera pose (for image-space metrics).
    """

    q: Array
    qd: Array
    qacc: Array
    finger_width: Array
    tcp_pos: Array
    gripper_pos: Array
    box_pos: Array
    box_rot: Array
    floor_contact: Array
    left_pad_box: Array
    right_pad_box: Array
    hand_box: Array
    arm_box: Array
    self_contact: Array
    base_pos: Array
    cam_pos: Array
    cam_rot: Array


class ResetSample(NamedTuple):
    """An initial state drawn by :meth:`Task.sample_reset`.

    ee_pos: (..., 3) tool target the arm starts at (solved with IK) [m].
    box_pos: (..., 3) [m]; box_quat: (..., 4) (w, x, y, z).
    target_pos: (..., 3) where the cuboid should go (pick) [m].
    guided: (...,) bool, start from the 'picked' state (pick's guided exploration).
    """

    ee_pos: Array
    box_pos: Array
    box_quat: Array
    target_pos: Array
    guided: Array


class TaskParams(PluginParams):
    episode_seconds: float = Field(gt=0, description="Time limit of one training episode [s].")


class Task(abc.ABC):
    """A manipulation task.

    ``reset_uniforms`` uniforms in [0, 1) per episode feed :meth:`sample_reset`, so the
    sim backend (``jax.random``) and the twin (``numpy.random.Generator``) draw from one
    distribution definition; each quantity gets its own uniform (independent draws).
    ``info`` is a task-defined NamedTuple of per-episode reward state (for example the
    best-so-far reward of the max-improvement scheme).
    """

    name: ClassVar[str]
    Params: ClassVar[type[TaskParams]]
    action_dim: ClassVar[int]
    has_gripper: ClassVar[bool]
    reset_uniforms: ClassVar[int]
    #: names of per-step metric flags/values returned by :meth:`step`.
    metric_names: ClassVar[tuple[str, ...]]
    #: bumped when the task's reward, success or termination changes meaning for the same
    #: params; part of a training run's hash (``plugins/training/run.py``) when non-zero, so
    #: a checkpoint trained under an older rule never resumes under a newer one
    revision: ClassVar[int] = 0
    #: what each earlier revision did differently, for the notes of reports built from
    #: runs trained under it
    revision_history: ClassVar[dict[int, str]] = {}

    def __init__(self, params: TaskParams):
        self.params = params

    def episode_steps(self, ctrl_dt: float) -> int:
        return int(round(self.params.episode_seconds / ctrl_dt))

    def for_evaluation(self) -> "Task":
        """The task as evaluations run it: the same reward and success, with the start
        distribution an evaluation measures (pick: no guided starts unless the config asks
        for them). Training-only helpers of the start distribution belong here."""
        return self

    @abc.abstractmethod
    def scene(self) -> list[ET.Element]:
        """Worldbody elements (floor, cuboid, base, lights) and ``<sensor>``/``<keyframe>``
        children to splice into the scene, as ``(parent_tag, element)`` pairs."""

    @abc.abstractmethod
    def sample_reset(self, u: Array) -> ResetSample:
        """u: (..., reset_uniforms) in [0, 1)."""

    def place_box(self, reset: ResetSample, box_xy: Array, box_yaw: Array) -> ResetSample:
        """``reset`` with the cuboid started at ``box_xy`` (..., 2) [m], ``box_yaw`` (...,)
        [rad] and no guided start: the fixed start poses of an evaluation protocol. The
        task decides what else follows the cuboid (e.g. a target above it)."""
        raise NotImplementedError(f"task {self.name!r} cannot start its object at a given pose")

    @abc.abstractmethod
    def init_info(self, scene: SceneState) -> Any:
        """Per-episode reward state right after reset."""

    @abc.abstractmethod
    def step(self, scene: SceneState, info: Any, reset: ResetSample) -> tuple[Array, Any, dict[str, Array]]:
        """(reward, new info, metrics) for one control step; metrics keys: ``metric_names``."""

    @abc.abstractmethod
    def success(self, scene: SceneState, reset: ResetSample) -> Array:
        """(...,) bool."""

    @abc.abstractmethod
    def failed(self, scene: SceneState) -> Array:
        """(...,) bool: the episode must end early (cuboid out of bounds, NaN)."""

    @abc.abstractmethod
    def proprio(self, scene: SceneState, last_action: Array, grasped: Array, noise: Array) -> Array:
        """The proprioceptive vector ``_prop`` (..., P); ``noise``: (..., 2*7+1) standard normals."""
