"""The built-in domain randomizers of the paper (reference-code-facts §7, §2.5).

Model-level (one draw per world, applied to the model once; see ``model_dr.py``):

==================  ==========================================================================
``camera_pose``     wrist camera position offset U(-0.01, 0.01) m per axis; orientation
                    turned by U(0, 0.2) deg about a uniformly random axis
``lighting``        light position U([1.5, -0.2, 0.8], [3, 0.2, 1.5]); direction aimed at
                    (0.661, -0.001, 0.179), tilted by U(0, 20) deg; casts shadows with
                    probability 0.75 (rendered only where the render context has shadows on)
``appearance``      box RGBA (U(0.7, 1), 0, 0, 1); every visible robot geom a random
                    grey/off-white (grey U(0.6, 1) per geom, warm tint U(0, 0.05) per world);
                    the floor keeps the scene's fixed colour
``actuator_gains``  one scale U(0.9, 1.1) per world on gainprm[:, 0], biasprm[:, 1],
                    biasprm[:, 2] of every actuator with a nonzero gain (gripper included)
``cuboid_dynamics`` (push) box sliding friction x U(1, 2); box mass and inertia x U(1, 1.5)
``base_appearance`` (push) white base grey U(0.8, 1.0); base xy offset U(-0.02, 0.02) m
==================  ==========================================================================

Observation-level (per-episode uniforms, applied to every frame of the episode):

==================  ==========================================================================
``image_color``     brightness U(0.75, 2), contrast U(0.8, 1.2), saturation U(0.8, 1.2),
                    in that order (the reference chain)
``texture_overlay`` procedural wood texture, random quarter turn and flips, alpha 0.3
                    (pick) / 0.2 (push)
==================  ==========================================================================

Every randomizer maps uniforms ``u`` in [0, 1) to values; it never draws randomness
itself. ``u`` comes from the run's key (JAX, ``model_dr.randomize_model`` and the env's
reset) or from a seeded ``numpy.random.Generator`` (twin backend), so one function body
serves both backends. Each column of ``u`` feeds exactly one quantity: the draws are
independent. ``measure(model, fields)`` recovers the randomized quantities from the
fields (for tests and docs), keyed like :meth:`ranges`.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import AfterValidator, Field, model_validator

from actionbench.core import Randomizer, RandomizerParams
from actionbench.core.arrays import namespace
from actionbench.core.errors import ConfigError
from actionbench.core.params import FactorRange, ScaleRange, UnitRange

from . import geometry as G
from . import pixel_ops as P

def _ordered(r: tuple[float, float], what: str = "") -> tuple[float, float]:
    if not r[0] <= r[1]:
        raise ValueError(f"{what + ': ' if what else ''}low {r[0]} must be <= high {r[1]}")
    return r


#: (low, high) of a uniform draw; checked where it is declared, so the error names the field.
Range = Annotated[tuple[float, float], AfterValidator(_ordered)]


def _scale(u, r: Range):
    return r[0] + (r[1] - r[0]) * u


def _require(model, obj: str, name: str, randomizer: str) -> int:
    i = model.id(obj, name)
    if i < 0:
        raise ConfigError(f"randomizers.{randomizer}: the model has no {obj} named {name!r}")
    return i


class _ModelRandomizer(Randomizer):
    level = "model"

    def measure(self, model, fields) -> dict:  # pragma: no cover - overridden
        return {}


class _ObservationRandomizer(Randomizer):
    level = "observation"


# -- camera -------------------------------------------------------------------------------


class CameraPoseParams(RandomizerParams):
    kind: Literal["camera_pose"] = "camera_pose"
    camera: str = Field("mounted", description="Camera whose pose is perturbed.")
    pos_offset: float = Field(0.01, ge=0, description="Position offset U(-v, v) per axis [m] (reference 0.01; upstream 0.05).")
    max_angle_deg: float = Field(0.2, ge=0, le=180, description="Orientation turned by U(0, v) deg about a random axis (reference 0.2).")


class CameraPose(_ModelRandomizer):
    name = "camera_pose"
    Params = CameraPoseParams
    num_uniforms = 6  # 3 offset, 2 axis, 1 angle

    def model_fields(self, model, u):
        xp = namespace(u)
        p = self.params
        cam = _require(model, "camera", p.camera, self.name)
        n = u.shape[0]
        pos = model.world("cam_pos", n, xp)
        quat = model.world("cam_quat", n, xp)
        offset = _scale(u[:, 0:3], (-p.pos_offset, p.pos_offset))
        axis = G.unit_vector(u[:, 3], u[:, 4])
        dq = G.axis_angle_quat(axis, math.radians(p.max_angle_deg) * u[:, 5])
        new_pos = pos[:, cam, :] + xp.astype(offset, pos.dtype)
        new_quat = G.quat_mul(quat[:, cam, :], xp.astype(dq, quat.dtype))
        return {"cam_pos": _set_row(xp, pos, cam, new_pos), "cam_quat": _set_row(xp, quat, cam, new_quat)}

    def ranges(self):
        p = self.params
        return {"cam_pos_offset": (-p.pos_offset, p.pos_offset), "cam_angle_deg": (0.0, p.max_angle_deg)}

    def measure(self, model, fields):
        xp = namespace(fields["cam_pos"])
        cam = model.id("camera", self.params.camera)
        base_pos = xp.asarray(model.base("cam_pos")[cam], dtype=fields["cam_pos"].dtype)
        base_quat = xp.asarray(model.base("cam_quat")[cam], dtype=fields["cam_quat"].dtype)
        angle = G.quat_angle(xp.broadcast_to(base_quat, fields["cam_quat"][:, cam].shape), fields["cam_quat"][:, cam])
        return {"cam_pos_offset": fields["cam_pos"][:, cam] - base_pos, "cam_angle_deg": angle * (180.0 / math.pi)}


def _set_row(xp, field, row: int, value):
    """``field`` (N, rows, ...) with ``field[:, row] = value``, without in-place writes."""
    idx = xp.arange(field.shape[1])
    mask = xp.reshape(idx == row, (1, field.shape[1]) + (1,) * (field.ndim - 2))
    return xp.where(mask, xp.expand_dims(xp.astype(value, field.dtype), axis=1), field)


def _set_rows(xp, field, rows, value):
    """``field`` (N, rows, ...) with ``field[:, rows[j]] = value[:, j]`` for a list of rows."""
    nrow = field.shape[1]
    pos = [0] * nrow
    for j, r in enumerate(rows):
        pos[r] = j
    hit = [False] * nrow
    for r in rows:
        hit[r] = True
    full = xp.take(xp.astype(value, field.dtype), xp.asarray(pos), axis=1)  # (N, rows, ...)
    mask = xp.reshape(xp.asarray(hit), (1, nrow) + (1,) * (field.ndim - 2))
    return xp.where(mask, full, field)


# -- lighting -----------------------------------------------------------------------------


class LightingParams(RandomizerParams):
    kind: Literal["lighting"] = "lighting"
    light: str = Field("top", description="Light that is moved and re-aimed.")
    pos_low: tuple[float, float, float] = Field((1.5, -0.2, 0.8), description="Light position lower corner [m].")
    pos_high: tuple[float, float, float] = Field((3.0, 0.2, 1.5), description="Light position upper corner [m].")
    target: tuple[float, float, float] = Field((0.661, -0.001, 0.179), description="Point the light is aimed at [m].")
    max_dir_angle_deg: float = Field(20.0, ge=0, le=90, description="Direction tilted by U(0, v) deg away from the target.")
    shadow_probability: float = Field(
        0.75, ge=0, le=1,
        description="Probability that the light casts shadows (drawn only where the renderer has shadows enabled).",
    )

    @model_validator(mode="after")
    def _box(self):
        for i in range(3):
            _ordered((self.pos_low[i], self.pos_high[i]), f"pos_low/pos_high[{i}]")
        return self


class Lighting(_ModelRandomizer):
    name = "lighting"
    Params = LightingParams
    num_uniforms = 6  # 3 position, 1 tilt angle, 1 tilt azimuth, 1 shadow

    def model_fields(self, model, u):
        xp = namespace(u)
        p = self.params
        light = _require(model, "light", p.light, self.name)
        n = u.shape[0]
        pos_f = model.world("light_pos", n, xp)
        dir_f = model.world("light_dir", n, xp)
        shadow_f = model.world("light_castshadow", n, xp)
        lo = xp.asarray(p.pos_low, dtype=u.dtype)
        hi = xp.asarray(p.pos_high, dtype=u.dtype)
        pos = lo + (hi - lo) * u[:, 0:3]
        aim = G.normalize(xp.asarray(p.target, dtype=u.dtype) - pos)
        d = G.tilt(aim, math.radians(p.max_dir_angle_deg) * u[:, 3], u[:, 4])
        shadow = u[:, 5] < p.shadow_probability
        return {
            "light_pos": _set_row(xp, pos_f, light, pos),
            "light_dir": _set_row(xp, dir_f, light, d),
            "light_castshadow": _set_row(xp, shadow_f, light, shadow),
        }

    def ranges(self):
        p = self.params
        out = {f"light_pos_{a}": (p.pos_low[i], p.pos_high[i]) for i, a in enumerate("xyz")}
        out["light_dir_angle_deg"] = (0.0, p.max_dir_angle_deg)
        out["light_castshadow"] = (0.0, 1.0)
        return out

    def measure(self, model, fields):
        xp = namespace(fields["light_pos"])
        i = model.id("light", self.params.light)
        pos = fields["light_pos"][:, i]
        aim = xp.asarray(self.params.target, dtype=pos.dtype) - pos
        out = {f"light_pos_{a}": pos[:, k] for k, a in enumerate("xyz")}
        out["light_dir_angle_deg"] = G.vector_angle(aim, fields["light_dir"][:, i]) * (180.0 / math.pi)
        out["light_castshadow"] = xp.astype(fields["light_castshadow"][:, i], pos.dtype)
        return out


# -- appearance -----------------------------------------------------------------------------

#: uniforms reserved for per-geom robot colours (a Panda has about 40 visible geoms)
MAX_ROBOT_GEOMS = 128


class AppearanceParams(RandomizerParams):
    kind: Literal["appearance"] = "appearance"
    box_geom: str = Field("box", description="The cuboid geom.")
    box_red: UnitRange = Field((0.7, 1.0), description="Cuboid colour (U(lo, hi), 0, 0, 1) (reference 0.7-1; upstream 0.5-1).")
    robot_grey: UnitRange = Field((0.6, 1.0), description="Grey level U(lo, hi) of each visible robot geom.")
    robot_tint: float = Field(0.05, ge=0, le=0.5, description="Warm off-white tint U(0, v) per world: rgb = g (1, 1 - t/2, 1 - t).")
    robot_groups: tuple[int, ...] = Field((0, 1, 2), description="Geom groups that count as visible (the renderer's groups).")


class Appearance(_ModelRandomizer):
    name = "appearance"
    Params = AppearanceParams
    num_uniforms = 2 + MAX_ROBOT_GEOMS  # box red, tint, one grey per robot geom

    def robot_geoms(self, model) -> list[int]:
        """Visible geoms on the robot (bodies under ``link0``)."""
        root = model.id("body", "link0")
        if root < 0:
            raise ConfigError(f"randomizers.{self.name}: the model has no body 'link0' (the robot root)")
        bodyid, rootid, group = model.base("geom_bodyid"), model.base("body_rootid"), model.base("geom_group")
        geoms = [g for g in range(len(bodyid)) if rootid[bodyid[g]] == root and int(group[g]) in self.params.robot_groups]
        if len(geoms) > MAX_ROBOT_GEOMS:
            raise ConfigError(f"randomizers.{self.name}: the robot has {len(geoms)} visible geoms, more than {MAX_ROBOT_GEOMS}")
        return geoms

    def model_fields(self, model, u):
        xp = namespace(u)
        p = self.params
        box = _require(model, "geom", p.box_geom, self.name)
        geoms = self.robot_geoms(model)
        n = u.shape[0]
        rgba = model.world("geom_rgba", n, xp)
        zero, one = xp.zeros_like(u[:, 0]), xp.ones_like(u[:, 0])
        box_rgba = xp.stack([_scale(u[:, 0], p.box_red), zero, zero, one], axis=-1)
        tint = p.robot_tint * u[:, 1:2]  # (N, 1)
        grey = _scale(u[:, 2:2 + len(geoms)], p.robot_grey)  # (N, G)
        robot = xp.stack([grey, grey * (1.0 - 0.5 * tint), grey * (1.0 - tint), xp.ones_like(grey)], axis=-1)
        rgba = _set_row(xp, rgba, box, box_rgba)
        return {"geom_rgba": _set_rows(xp, rgba, geoms, robot)}

    def ranges(self):
        p = self.params
        return {"box_red": p.box_red, "robot_grey": p.robot_grey, "robot_tint": (0.0, p.robot_tint)}

    def measure(self, model, fields):
        xp = namespace(fields["geom_rgba"])
        box = model.id("geom", self.params.box_geom)
        geoms = self.robot_geoms(model)
        rgba = fields["geom_rgba"]
        robot = xp.stack([rgba[:, g] for g in geoms], axis=1)  # (N, G, 4)
        tint = 1.0 - robot[..., 2] / robot[..., 0]
        return {"box_red": rgba[:, box, 0], "robot_grey": robot[..., 0], "robot_tint": tint}


# -- actuator gains ---------------------------------------------------------------------------


class ActuatorGainsParams(RandomizerParams):
    kind: Literal["actuator_gains"] = "actuator_gains"
    scale: ScaleRange = Field((0.9, 1.1), description="One scale U(lo, hi) per world on kp/kv of every actuator with a nonzero gain (0 < lo <= hi).")


class ActuatorGains(_ModelRandomizer):
    name = "actuator_gains"
    Params = ActuatorGainsParams
    num_uniforms = 1

    def _actuators(self, model):
        return [i for i, g in enumerate(model.base("actuator_gainprm")[:, 0]) if g != 0]

    def model_fields(self, model, u):
        xp = namespace(u)
        n = u.shape[0]
        gain = model.world("actuator_gainprm", n, xp)
        bias = model.world("actuator_biasprm", n, xp)
        acts = self._actuators(model)
        s = xp.astype(_scale(u[:, 0], self.params.scale), gain.dtype)
        k = xp.arange(gain.shape[-1])
        sel = xp.reshape(xp.asarray([i in acts for i in range(gain.shape[1])]), (1, -1, 1))
        gain_cols = xp.reshape(k == 0, (1, 1, -1))
        bias_cols = xp.reshape((k == 1) | (k == 2), (1, 1, -1))
        s3 = xp.reshape(s, (-1, 1, 1))
        return {
            "actuator_gainprm": xp.where(sel & gain_cols, gain * s3, gain),
            "actuator_biasprm": xp.where(sel & bias_cols, bias * s3, bias),
        }

    def ranges(self):
        return {"gain_scale": self.params.scale, "bias_scale": self.params.scale}

    def measure(self, model, fields):
        xp = namespace(fields["actuator_gainprm"])
        g0, b0 = model.base("actuator_gainprm"), model.base("actuator_biasprm")
        gain, bias = fields["actuator_gainprm"], fields["actuator_biasprm"]
        acts = self._actuators(model)
        g = [gain[:, a, 0] / float(g0[a, 0]) for a in acts]
        b = [bias[:, a, c] / float(b0[a, c]) for a in acts for c in (1, 2) if b0[a, c] != 0]
        return {"gain_scale": xp.stack(g, axis=1), "bias_scale": xp.stack(b or g, axis=1)}


# -- push task: cuboid dynamics, base appearance ----------------------------------------------


class CuboidDynamicsParams(RandomizerParams):
    kind: Literal["cuboid_dynamics"] = "cuboid_dynamics"
    geom: str = Field("box", description="The cuboid geom (friction).")
    body: str = Field("box", description="The cuboid body (mass, inertia).")
    friction_scale: ScaleRange = Field((1.0, 2.0), description="Sliding friction x U(lo, hi) (0 < lo <= hi).")
    mass_scale: ScaleRange = Field((1.0, 1.5), description="Mass and inertia x U(lo, hi) (one factor: a denser box; 0 < lo <= hi).")


class CuboidDynamics(_ModelRandomizer):
    """Friction, mass and inertia of a free cuboid.

    MuJoCo derives two things from the masses at compile time that the step reads:
    ``body_subtreemass`` (the divisor of each tree's centre of mass, the point the com-based
    dynamics are expressed about) and the inverse weights ``body_invweight0`` /
    ``dof_invweight0`` (the scale of each contact's regularization). Left at the base
    model's values, as Playground's ``domain_randomize`` and the reference code leave them,
    a cuboid made up to 1.5x heavier has its centre of mass computed up to 1.5x too far out;
    pressed between a finger and the floor it then sinks in and is shot away (7 of 8
    scripted pushes, up to 33 m in one 40 ms step on MJX-Warp:
    ``benchmarks/probes/push_contact_probe.py --stale-derived-masses``). For a
    free body with no children both scale exactly with the mass factor (mass and inertia
    share it), so they are written here too: the result equals what ``mj_setConst`` gives
    for the scaled model (``tests/test_randomization.py``), and the same scripted pushes
    then run without a single ejection. A deviation from the reference, docs/deviations.md.
    """

    name = "cuboid_dynamics"
    Params = CuboidDynamicsParams
    num_uniforms = 2  # friction, mass

    def model_fields(self, model, u):
        xp = namespace(u)
        p = self.params
        g = _require(model, "geom", p.geom, self.name)
        b = _require(model, "body", p.body, self.name)
        mj = model.mj
        adr, num = int(mj.body_dofadr[b]), int(mj.body_dofnum[b])
        free_leaf = (int(mj.body_parentid[b]) == 0 and int(mj.body_jntnum[b]) == 1 and num == 6
                     and not any(int(mj.body_parentid[i]) == b for i in range(mj.nbody)))
        if not free_leaf:
            raise ConfigError(f"randomizers.{self.name}: body {p.body!r} is not a free body without children "
                              "(one free joint on the world); its derived masses would not scale with its mass")
        n = u.shape[0]
        fr = model.world("geom_friction", n, xp)
        mass = model.world("body_mass", n, xp)
        inertia = model.world("body_inertia", n, xp)
        sub = model.world("body_subtreemass", n, xp)
        iw = model.world("body_invweight0", n, xp)
        dof_iw = model.world("dof_invweight0", n, xp)
        f = xp.astype(_scale(u[:, 0], p.friction_scale), fr.dtype)
        m = xp.astype(_scale(u[:, 1], p.mass_scale), mass.dtype)
        new_fr = xp.concat([fr[:, g, 0:1] * f[:, None], fr[:, g, 1:]], axis=-1)
        dofs = list(range(adr, adr + num))
        return {
            "geom_friction": _set_row(xp, fr, g, new_fr),
            "body_mass": _set_row(xp, mass, b, mass[:, b] * m),
            "body_inertia": _set_row(xp, inertia, b, inertia[:, b] * m[:, None]),
            # the cuboid is its own tree: its subtree is itself; the world's holds every body
            "body_subtreemass": _set_rows(xp, sub, [0, b], xp.stack([sub[:, 0] + mass[:, b] * (m - 1), mass[:, b] * m], axis=1)),
            "body_invweight0": _set_row(xp, iw, b, iw[:, b] / xp.astype(m, iw.dtype)[:, None]),
            "dof_invweight0": _set_rows(xp, dof_iw, dofs, dof_iw[:, adr:adr + num] / xp.astype(m, dof_iw.dtype)[:, None]),
        }

    def ranges(self):
        p = self.params
        return {"friction_scale": p.friction_scale, "mass_scale": p.mass_scale, "inertia_scale": p.mass_scale}

    def measure(self, model, fields):
        g, b = model.id("geom", self.params.geom), model.id("body", self.params.body)
        return {
            "friction_scale": fields["geom_friction"][:, g, 0] / float(model.base("geom_friction")[g, 0]),
            "mass_scale": fields["body_mass"][:, b] / float(model.base("body_mass")[b]),
            "inertia_scale": fields["body_inertia"][:, b, 0] / float(model.base("body_inertia")[b, 0]),
        }


class BaseAppearanceParams(RandomizerParams):
    kind: Literal["base_appearance"] = "base_appearance"
    geom: str = Field("white_base", description="The white base (paper sheet) geom of the push task.")
    grey: UnitRange = Field((0.8, 1.0), description="Base colour grey U(lo, hi) (0 <= lo <= hi <= 1).")
    xy_offset: float = Field(0.02, ge=0, description="Base position offset U(-v, v) in x and y [m] (reference 0.02).")


class BaseAppearance(_ModelRandomizer):
    name = "base_appearance"
    Params = BaseAppearanceParams
    num_uniforms = 3  # grey, dx, dy

    def model_fields(self, model, u):
        xp = namespace(u)
        p = self.params
        g = _require(model, "geom", p.geom, self.name)
        n = u.shape[0]
        rgba = model.world("geom_rgba", n, xp)
        pos = model.world("geom_pos", n, xp)
        grey = _scale(u[:, 0], p.grey)
        color = xp.stack([grey, grey, grey, xp.ones_like(grey)], axis=-1)
        off = _scale(u[:, 1:3], (-p.xy_offset, p.xy_offset))
        new_pos = xp.concat([pos[:, g, 0:2] + xp.astype(off, pos.dtype), pos[:, g, 2:3]], axis=-1)
        return {"geom_rgba": _set_row(xp, rgba, g, color), "geom_pos": _set_row(xp, pos, g, new_pos)}

    def ranges(self):
        p = self.params
        return {"base_grey": p.grey, "base_offset_x": (-p.xy_offset, p.xy_offset), "base_offset_y": (-p.xy_offset, p.xy_offset)}

    def measure(self, model, fields):
        g = model.id("geom", self.params.geom)
        base = model.base("geom_pos")[g]
        return {
            "base_grey": fields["geom_rgba"][:, g, 0],
            "base_offset_x": fields["geom_pos"][:, g, 0] - float(base[0]),
            "base_offset_y": fields["geom_pos"][:, g, 1] - float(base[1]),
        }


# -- observation level ---------------------------------------------------------------------


class ImageColorParams(RandomizerParams):
    kind: Literal["image_color"] = "image_color"
    brightness: FactorRange = Field((0.75, 2.0), description="Multiplicative brightness U(lo, hi), then clip (0 <= lo <= hi).")
    contrast: FactorRange = Field((0.8, 1.2), description="Contrast factor U(lo, hi) around the per-channel image mean (0 <= lo <= hi).")
    saturation: FactorRange = Field((0.8, 1.2), description="Saturation factor U(lo, hi) around the per-pixel gray (0 <= lo <= hi).")


class ImageColor(_ObservationRandomizer):
    name = "image_color"
    Params = ImageColorParams
    num_uniforms = 3  # brightness, contrast, saturation

    def factors(self, u):
        p = self.params
        return _scale(u[..., 0], p.brightness), _scale(u[..., 1], p.contrast), _scale(u[..., 2], p.saturation)

    def pixels(self, images, u):
        return P.color_chain(images, *self.factors(u))

    def ranges(self):
        p = self.params
        return {"brightness": p.brightness, "contrast": p.contrast, "saturation": p.saturation}


class TextureOverlayParams(RandomizerParams):
    kind: Literal["texture_overlay"] = "texture_overlay"
    alpha: float = Field(0.3, ge=0, le=1, description="Blend weight of the texture (reference: 0.3 pick, 0.2 push).")
    rotate: bool = Field(True, description="Random quarter turns of the texture.")
    flip: bool = Field(True, description="Random left-right and up-down flips of the texture.")


class TextureOverlay(_ObservationRandomizer):
    name = "texture_overlay"
    Params = TextureOverlayParams
    num_uniforms = 3  # quarter turns, left-right flip, up-down flip

    def variant(self, u):
        xp = namespace(u)
        p = self.params
        k = u[..., 0] if p.rotate else xp.zeros_like(u[..., 0])
        flips = u[..., 1:3] if p.flip else xp.ones_like(u[..., 1:3])  # u >= 0.5: no flip
        return P.variant_index(xp.concat([k[..., None], flips], axis=-1))

    def pixels(self, images, u):
        return P.overlay_texture(images, self.variant(u), self.params.alpha)

    def ranges(self):
        return {"alpha": (self.params.alpha, self.params.alpha), "variant": (0.0, 15.0)}


ALL: list = [CameraPose, Lighting, Appearance, ActuatorGains, CuboidDynamics, BaseAppearance, ImageColor, TextureOverlay]
