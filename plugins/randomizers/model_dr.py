"""Model-level domain randomization on both backends, and the pixel path of the twin.

Sim (MJX-Warp): :func:`randomize_model` draws one set of uniforms per randomizer from the
run's key, turns them into per-world model fields ``(num_worlds, ...)`` and returns the
batched ``mjx.Model`` with its vmap axes (0 on the randomized fields, ``None``
elsewhere, as in Playground's ``domain_randomize``). MJX-Warp reads batched model
fields per world (``field[worldid % field.shape[0]]``) in physics and in the batch
renderer; the fields that may carry a world axis are mujoco_warp's ``_BATCH_DIM``
(geom_rgba, mat_rgba, cam_pos/quat, light_pos/dir/castshadow, actuator_gainprm/biasprm,
geom_friction, geom_pos, body_mass/inertia, ...). The env then vmaps with
``in_axes=(model_axes, 0)`` (:func:`vmap_model`).

Twin (MuJoCo C): :func:`apply_to_mjmodel` runs the same randomizer functions on NumPy
uniforms from a seeded ``numpy.random.Generator`` and writes world 0 into an
``MjModel``; :func:`draw_pixel_uniforms` and :func:`apply_pixels` do the same for the
observation-level randomizers. The NumPy path does not reproduce JAX's numbers (different
generators), it reproduces their distribution: same functions, same ranges.

Keys: each randomizer draws from ``fold_in(key, crc32(name))``, so its draws do not
depend on which other randomizers are on, and each column of its ``(N, k)`` uniforms
feeds one quantity (independent draws). Derived model quantities that MuJoCo computes at
compile time are written by the randomizer that changes their inputs where the step
depends on them (``cuboid_dynamics``: the cuboid's subtree mass and inverse weights; stale
ones make a pressed heavier cuboid explode) and otherwise left as the base model has them
(``actuator_acc0``), on both backends alike, so both see the same model.
"""

from __future__ import annotations

import zlib
from typing import Any, Iterable

import numpy as np

_OBJ = {
    "geom": "mjOBJ_GEOM", "body": "mjOBJ_BODY", "camera": "mjOBJ_CAMERA", "light": "mjOBJ_LIGHT",
    "material": "mjOBJ_MATERIAL", "actuator": "mjOBJ_ACTUATOR",
}

#: stream of the model-level draws inside a run's key (see :func:`dr_key`)
MODEL_STREAM = zlib.crc32(b"actionbench/model_dr")


class ModelView:
    """What a model-level randomizer reads: the base ``MjModel`` plus per-world fields
    already produced by the randomizers before it (so two randomizers may write
    different rows of one field, e.g. ``geom_rgba``)."""

    def __init__(self, mj_model, fields: dict[str, Any] | None = None):
        self.mj = mj_model
        self.fields: dict[str, Any] = dict(fields or {})

    def id(self, obj: str, name: str) -> int:
        import mujoco

        return int(mujoco.mj_name2id(self.mj, getattr(mujoco.mjtObj, _OBJ[obj]), name))

    def base(self, name: str) -> np.ndarray:
        """The base model's field (NumPy, unbatched)."""
        return np.asarray(getattr(self.mj, name))

    def world(self, name: str, n: int, xp):
        """Field ``name`` with a leading world axis of ``n``, in namespace ``xp``."""
        if name in self.fields:
            return self.fields[name]
        base = self.base(name)
        if name == "light_castshadow":
            base = base.astype(bool)
        a = xp.asarray(base)
        return xp.broadcast_to(xp.expand_dims(a, axis=0), (n,) + tuple(a.shape))


def enabled(randomizers: Iterable, level: str) -> list:
    return [r for r in randomizers if r.level == level and getattr(r.params, "enabled", True)]


def randomizer_key(key, name: str):
    import jax

    return jax.random.fold_in(key, zlib.crc32(name.encode()) & 0x7FFFFFFF)


def dr_key(seed: int):
    """The key of a run's model-level draws: its own stream of ``PRNGKey(seed)``."""
    import jax

    return jax.random.fold_in(jax.random.PRNGKey(int(seed)), MODEL_STREAM & 0x7FFFFFFF)


def model_fields_from_uniforms(mj_model, randomizers, uniforms: dict[str, Any]) -> dict[str, Any]:
    """Run the model-level randomizers in order on given ``uniforms[name]`` ``(N, k)``."""
    view = ModelView(mj_model)
    for r in enabled(randomizers, "model"):
        view.fields.update(r.model_fields(view, uniforms[r.name]))
    return view.fields


_DRAW_CACHE: dict = {}


def _draw_fn(mj_model, rs: list, num_worlds: int):
    """The jitted draw for one (model, randomizer set, world count), compiled once."""
    import jax

    key = (id(mj_model), tuple((type(r), r.params) for r in rs), int(num_worlds))
    hit = _DRAW_CACHE.get(key)
    if hit is not None and hit[0] is mj_model:
        return hit[1]

    def draw(k):
        u = {r.name: jax.random.uniform(randomizer_key(k, r.name), (num_worlds, r.num_uniforms)) for r in rs}
        return model_fields_from_uniforms(mj_model, rs, u)

    fn = jax.jit(draw)
    if len(_DRAW_CACHE) >= 16:
        _DRAW_CACHE.pop(next(iter(_DRAW_CACHE)))
    _DRAW_CACHE[key] = (mj_model, fn)  # holds the model: its id stays unique while cached
    return fn


def draw_model_fields(mj_model, randomizers, key, num_worlds: int) -> dict[str, Any]:
    """Per-world fields ``(num_worlds, ...)`` (jax arrays) from the run's ``key`` (jitted)."""
    rs = enabled(randomizers, "model")
    if not rs:
        return {}
    return _draw_fn(mj_model, rs, num_worlds)(key)


def model_axes(mx, fields: dict[str, Any]):
    """vmap ``in_axes`` for ``mx``: 0 on the batched ``fields``, ``None`` elsewhere."""
    import jax

    axes = jax.tree_util.tree_map(lambda _: None, mx)
    return axes.replace(**{k: 0 for k in fields}) if fields else axes


def randomize_model(mj_model, mx, randomizers, key, num_worlds: int):
    """``(batched mjx.Model, in_axes)`` with the model-level randomizers applied.

    With no enabled model-level randomizer, ``mx`` comes back unchanged and ``in_axes``
    is all ``None`` (the unbatched model, bit-identical).
    """
    batched = randomized_fields(mj_model, mx, randomizers, key, num_worlds)
    return (mx.replace(**batched) if batched else mx), model_axes(mx, batched)


def randomized_fields(mj_model, mx, randomizers, key, num_worlds: int) -> dict[str, Any]:
    """The per-world fields of :func:`randomize_model`, in ``mx``'s dtypes, checked for
    shape ``(num_worlds, *field.shape)``; ``{}`` with no enabled model-level randomizer."""
    import jax.numpy as jnp

    fields = draw_model_fields(mj_model, randomizers, key, num_worlds)
    batched = {}
    for name, value in fields.items():
        ref = getattr(mx, name)
        value = jnp.asarray(value, dtype=ref.dtype)
        if value.shape != (num_worlds,) + tuple(ref.shape):
            raise ValueError(f"randomized field {name}: shape {value.shape}, expected {(num_worlds,) + tuple(ref.shape)}")
        batched[name] = value
    return batched


def vmap_model(fn, axes, *rest_axes):
    """``jax.vmap(fn, in_axes=(axes, *rest_axes))``: ``fn(model, data, ...)`` over worlds."""
    import jax

    return jax.vmap(fn, in_axes=(axes, *rest_axes))


def needs_shadows(randomizers) -> bool:
    """Whether a render context should have shadows on for these randomizers."""
    return any(getattr(r.params, "shadow_probability", 0.0) > 0 for r in enabled(randomizers, "model"))


# -- NumPy (twin backend) -----------------------------------------------------------------


def draw_model_fields_numpy(mj_model, randomizers, rng: np.random.Generator, num_worlds: int = 1) -> dict[str, np.ndarray]:
    """Per-world fields ``(num_worlds, ...)`` as NumPy arrays, from ``rng``.

    Randomizers are drawn in config order, each ``rng.random((num_worlds, k))``.
    """
    u = {r.name: rng.random((num_worlds, r.num_uniforms)) for r in enabled(randomizers, "model")}
    return model_fields_from_uniforms(mj_model, randomizers, u)


def apply_to_mjmodel(mj_model, randomizers, rng: np.random.Generator, base=None) -> dict[str, np.ndarray]:
    """Randomize a MuJoCo C ``MjModel`` in place (one world); return the written fields.

    ``base``: the unrandomized model to draw from (default: ``mj_model`` itself). Pass
    the pristine model when re-randomizing the same ``mj_model`` every episode, so the
    perturbations do not compound.
    """
    src = base if base is not None else mj_model
    fields = draw_model_fields_numpy(src, randomizers, rng, 1)  # new arrays: safe to write below
    for name, value in fields.items():
        getattr(mj_model, name)[...] = np.asarray(value[0]).astype(getattr(mj_model, name).dtype)
    return {k: np.asarray(v[0]) for k, v in fields.items()}


def draw_pixel_uniforms(randomizers, rng: np.random.Generator, num_images: int | None = None) -> dict[str, np.ndarray]:
    """Per-episode uniforms of the observation-level randomizers (``(k,)`` or ``(n, k)``)."""
    shape = () if num_images is None else (num_images,)
    return {r.name: rng.random(shape + (r.num_uniforms,)) for r in enabled(randomizers, "observation")}


def apply_pixels(images, randomizers, uniforms: dict[str, Any]):
    """The observation-level randomizers in order, then a final clip (both backends)."""
    from actionbench.core.arrays import namespace

    xp = namespace(images)
    for r in enabled(randomizers, "observation"):
        images = r.pixels(images, xp.asarray(uniforms[r.name], dtype=images.dtype))
    return xp.clip(images, 0.0, 1.0)
