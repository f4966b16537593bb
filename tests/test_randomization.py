"""Domain randomization (issue 5): keys, ranges, both backends, the wiring into MJXEnv.

The model-level checks run the randomizer functions directly (no physics compile); the
image checks share two 16-world pick envs (MJX-Warp physics + batch renderer on CPU)
across the module, so the whole file compiles three envs.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from actionbench.core.errors import ConfigError
from actionbench.core.experiments import load_experiment
from actionbench.core.registry import get_registry
from actionbench.plugins.backends.env_spec import make_env_spec
from actionbench.plugins.randomizers import builtin as B
from actionbench.plugins.randomizers import model_dr as D
from actionbench.plugins.randomizers import pixel_ops as P

N_DRAWS = 1000
NAMES = ["camera_pose", "lighting", "appearance", "actuator_gains", "cuboid_dynamics", "base_appearance",
         "image_color", "texture_overlay"]


@pytest.fixture(scope="module")
def push_spec():
    cfg, _ = load_experiment("fig-push-sim")
    return make_env_spec(cfg, "joint_velocity")


@pytest.fixture(scope="module")
def pick_spec():
    cfg, _ = load_experiment("fig-pick-sim")
    return make_env_spec(cfg, "joint_position_increment")


def all_randomizers(**overrides):
    return [cls(cls.Params(**overrides.get(cls.name, {}))) for cls in B.ALL]


def fresh_model(spec):
    m = mujoco.MjModel.from_xml_string(spec.xml)
    m.opt.timestep = spec.mj_model.opt.timestep
    return m


def model_arrays(m) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(m):
        if name.startswith("_"):
            continue
        try:
            v = getattr(m, name)
        except Exception:  # noqa: BLE001 - some attributes raise on access
            continue
        if isinstance(v, np.ndarray):
            out[name] = v.copy()
    return out


# -- registry and configs ---------------------------------------------------------------------


def test_registered_and_in_the_paper_configs():
    reg = get_registry()
    assert set(NAMES) <= set(reg.names("randomizer"))
    pick, _ = load_experiment("fig-pick-sim")
    push, _ = load_experiment("fig-push-sim")
    assert [r.kind for r in pick.randomizers] == ["camera_pose", "lighting", "appearance", "actuator_gains", "image_color", "texture_overlay"]
    assert [r.kind for r in push.randomizers] == ["camera_pose", "lighting", "appearance", "actuator_gains", "cuboid_dynamics",
                                                    "base_appearance", "image_color", "texture_overlay"]
    assert pick.randomizers[-1].alpha == 0.3 and push.randomizers[-1].alpha == 0.2
    for r in push.randomizers:
        assert r.enabled


def test_reference_ranges_are_the_defaults():
    r = {cls.name: cls(cls.Params()).ranges() for cls in B.ALL}
    assert r["camera_pose"] == {"cam_pos_offset": (-0.01, 0.01), "cam_angle_deg": (0.0, 0.2)}
    assert (r["lighting"]["light_pos_x"], r["lighting"]["light_pos_y"], r["lighting"]["light_pos_z"]) == ((1.5, 3.0), (-0.2, 0.2), (0.8, 1.5))
    assert r["lighting"]["light_dir_angle_deg"] == (0.0, 20.0)
    assert r["appearance"]["box_red"] == (0.7, 1.0)
    assert r["actuator_gains"]["gain_scale"] == (0.9, 1.1)
    assert r["cuboid_dynamics"] == {"friction_scale": (1.0, 2.0), "mass_scale": (1.0, 1.5), "inertia_scale": (1.0, 1.5)}
    assert r["base_appearance"]["base_grey"] == (0.8, 1.0) and r["base_appearance"]["base_offset_x"] == (-0.02, 0.02)
    assert r["image_color"] == {"brightness": (0.75, 2.0), "contrast": (0.8, 1.2), "saturation": (0.8, 1.2)}


def test_bad_params_are_refused():
    with pytest.raises(ValueError):
        B.ImageColorParams(brightness=(2.0, 1.0))
    with pytest.raises(ValueError):
        B.TextureOverlayParams(alpha=1.5)
    with pytest.raises(ValueError):
        B.LightingParams(pos_low=(3, 0, 0), pos_high=(1, 1, 1))


# -- keys ----------------------------------------------------------------------------------


def test_seeds_differ_and_one_seed_repeats(push_spec):
    m = push_spec.mj_model
    rs = all_randomizers()
    a = D.draw_model_fields(m, rs, D.dr_key(0), 8)
    a2 = D.draw_model_fields(m, rs, D.dr_key(0), 8)
    b = D.draw_model_fields(m, rs, D.dr_key(1), 8)
    assert set(a) == {"cam_pos", "cam_quat", "light_pos", "light_dir", "light_castshadow", "geom_rgba",
                      "actuator_gainprm", "actuator_biasprm", "geom_friction", "body_mass", "body_inertia", "geom_pos",
                      "body_subtreemass", "body_invweight0", "dof_invweight0"}
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(a2[k]), err_msg=k)
        if k != "light_castshadow":  # a bool of 8 worlds may coincide
            assert not np.array_equal(np.asarray(a[k]), np.asarray(b[k])), k
    # worlds differ from each other too
    assert not np.allclose(np.asarray(a["cam_pos"][0]), np.asarray(a["cam_pos"][1]))


def test_a_randomizer_draws_do_not_depend_on_the_others(push_spec):
    m = push_spec.mj_model
    alone = D.draw_model_fields(m, [B.CameraPose(B.CameraPoseParams())], D.dr_key(3), 8)
    with_others = D.draw_model_fields(m, all_randomizers(), D.dr_key(3), 8)
    np.testing.assert_array_equal(np.asarray(alone["cam_pos"]), np.asarray(with_others["cam_pos"]))


def test_quantities_are_drawn_independently(push_spec):
    """The reference drew correlated values from one key (EE start, box start): here each
    quantity has its own uniform, so different quantities are uncorrelated."""
    m = push_spec.mj_model
    rs = all_randomizers()
    f = D.draw_model_fields(m, rs, D.dr_key(5), N_DRAWS)
    view = D.ModelView(m)
    meas = {}
    for r in rs:
        if r.level == "model":
            for k, v in r.measure(view, f).items():
                v = np.asarray(v, dtype=np.float64).reshape(N_DRAWS, -1)
                for j in range(v.shape[1]):
                    meas[f"{r.name}.{k}[{j}]"] = v[:, j]
    # one scale per world scales every gain: those columns are the same quantity
    # (and one tint per world tints every robot geom)
    keys = [k for k in meas if not k.startswith(("actuator_gains", "cuboid_dynamics.inertia", "appearance.robot_tint"))]
    keys += ["actuator_gains.gain_scale[0]", "appearance.robot_tint[0]"]
    # 1000 draws: |r| of independent columns is < 0.15 with overwhelming probability
    for a, b in itertools.combinations(keys, 2):
        if np.std(meas[a]) == 0 or np.std(meas[b]) == 0:
            continue
        r = np.corrcoef(meas[a], meas[b])[0, 1]
        assert abs(r) < 0.15, (a, b, r)


# -- ranges, both backends --------------------------------------------------------------------


def _check_ranges(r, meas, tag):
    for k, (lo, hi) in r.ranges().items():
        v = np.asarray(meas[k], dtype=np.float64)
        tol = 1e-5 * max(1.0, abs(lo), abs(hi))
        assert v.min() >= lo - tol and v.max() <= hi + tol, (tag, r.name, k, v.min(), v.max(), lo, hi)
        if hi > lo:  # 1000 draws cover the range
            span = hi - lo
            assert v.min() < lo + 0.05 * span and v.max() > hi - 0.05 * span, (tag, r.name, k, v.min(), v.max())


@pytest.mark.parametrize("name", [n for n in NAMES if B.ALL[NAMES.index(n)].level == "model"])
def test_model_fields_stay_in_range_on_both_backends_and_agree(push_spec, name):
    cls = next(c for c in B.ALL if c.name == name)
    r = cls(cls.Params())
    m = push_spec.mj_model
    view = D.ModelView(m)
    jax_f = D.draw_model_fields(m, [r], D.dr_key(11), N_DRAWS)
    np_f = D.draw_model_fields_numpy(m, [r], np.random.default_rng(11), N_DRAWS)
    jm, nm = r.measure(view, jax_f), r.measure(view, np_f)
    _check_ranges(r, jm, "jax")
    _check_ranges(r, nm, "numpy")
    for k, (lo, hi) in r.ranges().items():  # same distribution: means agree
        span = max(hi - lo, 1e-9)
        assert abs(float(np.mean(np.asarray(jm[k]))) - float(np.mean(np.asarray(nm[k])))) < 0.06 * span, (name, k)
    # same uniforms -> same fields in both namespaces (one function serves both)
    u = np.random.default_rng(2).random((16, r.num_uniforms))
    fj = D.model_fields_from_uniforms(m, [r], {name: jnp.asarray(u, jnp.float32)})
    fn = D.model_fields_from_uniforms(m, [r], {name: u})
    for k in fn:
        np.testing.assert_allclose(np.asarray(fj[k], np.float64), np.asarray(fn[k], np.float64), rtol=2e-5, atol=2e-6, err_msg=k)
    # only the targeted rows change (axis 1: geom / body / camera / light / actuator)
    single = {"cam_pos", "cam_quat", "light_pos", "light_dir", "geom_friction", "body_mass", "body_inertia", "geom_pos"}
    for k, v in np_f.items():
        base = np.asarray(getattr(m, k))
        diff = np.asarray(v) != base
        rows = np.any(diff.reshape(diff.shape[0], diff.shape[1], -1), axis=(0, 2)).sum()
        assert rows >= 1 and (k not in single or rows == 1), (name, k, rows)


def test_gain_scale_is_one_per_world(push_spec):
    r = B.ActuatorGains(B.ActuatorGainsParams())
    f = D.draw_model_fields_numpy(push_spec.mj_model, [r], np.random.default_rng(0), 50)
    meas = r.measure(D.ModelView(push_spec.mj_model), f)
    s = np.concatenate([meas["gain_scale"], meas["bias_scale"]], axis=1)
    np.testing.assert_allclose(s, np.broadcast_to(s[:, :1], s.shape), rtol=1e-6)
    assert s.shape[1] == 8 + 7 + 2  # 8 gains; arm kv (biasprm[2]); gripper kp, kv (biasprm[1], [2])


@pytest.mark.parametrize("name", ["image_color", "texture_overlay"])
def test_pixel_factors_in_range(name):
    cls = next(c for c in B.ALL if c.name == name)
    r = cls(cls.Params())
    u = np.random.default_rng(0).random((N_DRAWS, r.num_uniforms))
    if name == "image_color":
        vals = dict(zip(["brightness", "contrast", "saturation"], r.factors(u)))
        vals_j = dict(zip(["brightness", "contrast", "saturation"], r.factors(jnp.asarray(u, jnp.float32))))
        for k in vals:
            np.testing.assert_allclose(np.asarray(vals_j[k]), vals[k], rtol=1e-6)
    else:
        vals = {"variant": r.variant(u), "alpha": np.full(N_DRAWS, r.params.alpha)}
        np.testing.assert_array_equal(np.asarray(r.variant(jnp.asarray(u, jnp.float32))), vals["variant"])
        assert set(np.unique(vals["variant"]).tolist()) == set(range(16))
    _check_ranges(r, vals, "numpy")


# -- disabled: bit-identical ----------------------------------------------------------------


def test_disabled_randomizers_leave_the_model_bit_identical(push_spec):
    rs = all_randomizers(**{c.name: {"enabled": False} for c in B.ALL})
    m = fresh_model(push_spec)
    before = model_arrays(m)
    written = D.apply_to_mjmodel(m, rs, np.random.default_rng(0))
    assert written == {}
    after = model_arrays(m)
    for k in before:
        np.testing.assert_array_equal(before[k], after[k], err_msg=k)
    assert D.draw_model_fields(m, rs, D.dr_key(0), 4) == {}


def test_disabling_one_leaves_its_fields_alone(push_spec):
    rs = all_randomizers(appearance={"enabled": False}, base_appearance={"enabled": False})
    m = fresh_model(push_spec)
    base = model_arrays(m)
    written = D.apply_to_mjmodel(m, rs, np.random.default_rng(1))
    assert "geom_rgba" not in written and "cam_pos" in written
    np.testing.assert_array_equal(m.geom_rgba, base["geom_rgba"])
    assert not np.array_equal(m.cam_pos, base["cam_pos"])


def test_disabled_in_config_is_dropped_from_the_env(tmp_path):
    from actionbench.core.config import load_config
    import tomli_w

    cfg, _ = load_experiment("fig-push-sim")
    data = cfg.model_dump(mode="json", exclude_none=True)
    for r in data["randomizers"]:
        r["enabled"] = r["kind"] != "lighting"
    p = tmp_path / "x.toml"
    p.write_text(tomli_w.dumps(data))
    spec = make_env_spec(load_config(p), "joint_velocity")
    assert "lighting" not in [r.name for r in spec.randomizers]


def test_mjx_model_unchanged_without_model_randomizers(pick_spec):
    from mujoco import mjx

    mx = mjx.put_model(pick_spec.mj_model, impl="warp")
    out, axes = D.randomize_model(pick_spec.mj_model, mx, [B.ImageColor(B.ImageColorParams())], D.dr_key(0), 4)
    assert out is mx
    assert all(a is None for a in jax.tree_util.tree_leaves(axes, is_leaf=lambda x: x is None))
    out, axes = D.randomize_model(pick_spec.mj_model, mx, all_randomizers(cuboid_dynamics={"enabled": False},
                                                                          base_appearance={"enabled": False}), D.dr_key(0), 4)
    assert out.geom_rgba.shape == (4,) + mx.geom_rgba.shape and axes.geom_rgba == 0 and axes.geom_size is None
    np.testing.assert_array_equal(np.asarray(out.geom_size), np.asarray(mx.geom_size))


# -- twin backend --------------------------------------------------------------------------


def test_twin_apply_repeats_with_a_seed_and_does_not_compound(push_spec):
    rs = all_randomizers()
    base = fresh_model(push_spec)
    m1, m2 = fresh_model(push_spec), fresh_model(push_spec)
    w1 = D.apply_to_mjmodel(m1, rs, np.random.default_rng(7), base=base)
    w2 = D.apply_to_mjmodel(m2, rs, np.random.default_rng(7))
    for k in w1:
        np.testing.assert_array_equal(w1[k], w2[k])
        np.testing.assert_array_equal(getattr(m1, k), getattr(m2, k))
    # re-randomizing from the pristine base each episode stays in range
    for _ in range(3):
        D.apply_to_mjmodel(m1, rs, np.random.default_rng(), base=base)
    box = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, "box")
    assert base.body_mass[box] <= m1.body_mass[box] <= 1.5 * base.body_mass[box] + 1e-12
    d = mujoco.MjData(m1)
    for _ in range(20):
        mujoco.mj_step(m1, d)
    assert np.all(np.isfinite(d.qpos))


# -- pixel ops -----------------------------------------------------------------------------


@pytest.mark.parametrize("xp_name", ["numpy", "jax"])
def test_pixel_ops_keep_unit_range(xp_name):
    rng = np.random.default_rng(0)
    imgs = np.concatenate([np.zeros((2, 64, 64, 3)), np.ones((2, 64, 64, 3)), rng.random((4, 64, 64, 3))]).astype(np.float32)
    u = np.concatenate([np.zeros((4, 3)), np.full((4, 3), 1 - 1e-7)]).astype(np.float32)
    conv = (lambda a: jnp.asarray(a)) if xp_name == "jax" else (lambda a: a)
    rs = [B.ImageColor(B.ImageColorParams(brightness=(0.0, 5.0), contrast=(0.0, 3.0), saturation=(0.0, 3.0))),
          B.TextureOverlay(B.TextureOverlayParams(alpha=0.3))]
    for r in rs:
        out = np.asarray(r.pixels(conv(imgs), conv(u)))
        assert out.shape == imgs.shape and out.min() >= 0.0 and out.max() <= 1.0, r.name
    out = np.asarray(D.apply_pixels(conv(imgs), rs, {r.name: conv(u) for r in rs}))
    assert out.min() >= 0.0 and out.max() <= 1.0


def test_pixel_ops_match_the_reference_formulas_and_agree_across_namespaces():
    rng = np.random.default_rng(1)
    x = rng.random((3, 8, 8, 3)).astype(np.float32)
    b, c, s = np.array([1.5, 0.8, 1.0], np.float32), np.array([1.2, 0.8, 1.0], np.float32), np.array([0.8, 1.2, 1.0], np.float32)
    y = np.clip(x * b[:, None, None, None], 0, 1)
    mean = y.mean(axis=(1, 2), keepdims=True)
    y = np.clip(mean + c[:, None, None, None] * (y - mean), 0, 1)
    gray = (y * np.array(P.LUMA, np.float32)).sum(-1, keepdims=True)
    y = np.clip(gray + s[:, None, None, None] * (y - gray), 0, 1)
    np.testing.assert_allclose(P.color_chain(x, b, c, s), y, atol=1e-6)
    np.testing.assert_allclose(np.asarray(P.color_chain(jnp.asarray(x), jnp.asarray(b), jnp.asarray(c), jnp.asarray(s))), y, atol=1e-5)
    # identity factors keep the image
    np.testing.assert_allclose(P.color_chain(x, np.ones(3), np.ones(3), np.ones(3)), x, atol=1e-6)
    # overlay: alpha blend with the chosen texture orientation
    idx = np.array([0, 5, 15])
    tex = P.texture_variants(8, 8)
    np.testing.assert_allclose(P.overlay_texture(x, idx, 0.3), np.clip(0.7 * x + 0.3 * tex[idx], 0, 1), atol=1e-6)
    np.testing.assert_allclose(np.asarray(P.overlay_texture(jnp.asarray(x), jnp.asarray(idx), 0.3)), P.overlay_texture(x, idx, 0.3), atol=1e-6)


def test_texture_is_deterministic_and_its_orientations_differ():
    t = P.wood_texture(64, 64)
    assert t.shape == (64, 64, 3) and t.dtype == np.float32 and 0 <= t.min() and t.max() <= 1
    np.testing.assert_array_equal(t, P.wood_texture.__wrapped__(64, 64))
    v = P.texture_variants(64, 64)
    assert v.shape == (16, 64, 64, 3)
    # 8 distinct orientations (the dihedral group of the square); the 16 indices cover them
    distinct = {v[i].tobytes() for i in range(16)}
    assert len(distinct) == 8
    np.testing.assert_array_equal(v[4 * 1], np.rot90(t, 1))


# -- the env: wiring, images, grid ------------------------------------------------------------

_ENVS: dict = {}


def pick_env(seed: int):
    if seed not in _ENVS:
        from actionbench.plugins.backends.mjx_env import MJXEnv

        cfg, _ = load_experiment("fig-pick-sim")
        _ENVS[seed] = MJXEnv(make_env_spec(cfg, "joint_position_increment"), 16, dr_key=D.dr_key(seed))
    return _ENVS[seed]


def images_after_reset(env, seed):
    from actionbench.plugins.randomizers.grid import randomized_images

    return randomized_images("fig-pick-sim", seed, env=env)[0]


@pytest.mark.slow
def test_env_carries_the_batched_model():
    env = pick_env(0)
    assert env.mx.actuator_gainprm.shape == (16,) + env._mj.actuator_gainprm.shape
    assert env.mx_axes.actuator_gainprm == 0 and env.mx_axes.geom_size is None
    g = np.asarray(env.mx.actuator_gainprm)[:, 0, 0] / env._mj.actuator_gainprm[0, 0]
    assert len(np.unique(g)) == 16 and g.min() >= 0.9 - 1e-6 and g.max() <= 1.1 + 1e-6
    assert env.rc is not None  # shadows on: the lighting randomizer asks for them


@pytest.mark.slow
def test_grid_images_differ_and_repeat_and_seeds_differ(tmp_path):
    from actionbench.plugins.randomizers.grid import grid_image, write_png

    env0 = pick_env(0)
    a = images_after_reset(env0, 0)
    assert a.shape == (16, 64, 64, 3) and a.min() >= 0 and a.max() <= 1
    for i, j in itertools.combinations(range(16), 2):
        assert np.abs(a[i] - a[j]).mean() > 1e-3, (i, j)
    np.testing.assert_array_equal(a, images_after_reset(env0, 0))  # one seed repeats exactly
    b = images_after_reset(pick_env(1), 1)
    assert np.abs(a - b).mean(axis=(1, 2, 3)).min() > 1e-3  # another seed: every image differs
    out = tmp_path / "grid.png"
    write_png(out, grid_image(a))
    import cv2

    png = cv2.imread(str(out))
    assert png.shape == (4 * 128 + 5 * 2, 4 * 128 + 5 * 2, 3)


def test_cuboid_mass_keeps_the_derived_masses_consistent(push_spec):
    """A heavier cuboid gets the subtree mass and inverse weights MuJoCo's own
    ``mj_setConst`` computes for it (stale ones make pressed cuboids explode, see
    ``test_pressed_heavy_cuboids_stay_on_the_floor``); a body that is not a free leaf is refused."""
    r = B.CuboidDynamics(B.CuboidDynamicsParams())
    u = np.array([[0.3, 0.0], [0.7, 0.5], [0.1, 1.0]])
    fields = D.model_fields_from_uniforms(push_spec.mj_model, [r], {r.name: u})
    b = push_spec.ids["box_body"]
    for w in range(len(u)):
        ours = fresh_model(push_spec)
        for name, v in fields.items():
            getattr(ours, name)[...] = np.asarray(v[w])
        ref = fresh_model(push_spec)
        ref.body_mass[b], ref.body_inertia[b] = ours.body_mass[b], ours.body_inertia[b]
        mujoco.mj_setConst(ref, mujoco.MjData(ref))
        for name in ("body_subtreemass", "body_invweight0", "dof_invweight0"):
            np.testing.assert_allclose(getattr(ours, name), getattr(ref, name), rtol=1e-6, err_msg=f"world {w}: {name}")
    assert float(fields["body_mass"][2, b]) == pytest.approx(1.5 * push_spec.mj_model.body_mass[b])
    with pytest.raises(ConfigError, match="not a free body"):
        B.CuboidDynamics(B.CuboidDynamicsParams(body="hand", geom="box")).model_fields(D.ModelView(push_spec.mj_model), u)


@pytest.mark.slow
def test_pressed_heavy_cuboids_stay_on_the_floor():
    """Regression (MJX-Warp, push, every randomizer on, seed 0's worlds): the scripted
    press-and-push of ``benchmarks/probes/push_contact_probe.py`` presses the cuboid between the
    fingers and the floor, then sweeps into it. With the derived masses stale 7 of these 8
    worlds ended, the cuboid moving up to 33 m in one step (``--stale-derived-masses``);
    now none ends, no step moves it more than 5 cm, and every cuboid is pushed."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "probes"))
    from push_contact_probe import press_and_push

    from actionbench.plugins.backends.mjx_env import MJXEnv

    cfg, _ = load_experiment("fig-push-sim")
    r = press_and_push(MJXEnv(make_env_spec(cfg, "ee_pose_increment"), 8, render=False, dr_key=D.dr_key(0)), seed=0)
    assert not r["ended"].any(), r
    assert r["largest_step_displacement"].max() < 0.05 and r["worst_step_reward"].min() > -0.5, r
    assert (r["moved"] > 0.015).all() and (r["pushed_in_base"] > 0.01).all(), r  # 2-9 cm, 2-4 cm of it in the base


@pytest.mark.slow
def test_randomized_push_worlds_step():
    """Physics reads the batched friction, mass, inertia and gains (push): two worlds reset
    from the same key and given the same action differ only through their models."""
    from actionbench.plugins.backends.mjx_env import MODEL_KEY, MJXEnv

    cfg, _ = load_experiment("fig-push-sim")
    env = MJXEnv(make_env_spec(cfg, "joint_velocity"), 2, render=False, dr_key=D.dr_key(0))
    assert env.mx.body_mass.shape[0] == 2 and env.mx_axes.geom_friction == 0
    k = jax.random.PRNGKey(0)
    s = env._reset_jit(jnp.stack([k, k]))
    np.testing.assert_array_equal(np.asarray(s.pipeline_state.qpos[0]), np.asarray(s.pipeline_state.qpos[1]))
    s = env._step_jit(s, jnp.full((2, env.action_size), 0.3))
    qvel = np.asarray(s.pipeline_state.qvel)
    assert np.all(np.isfinite(qvel))
    arm = env.ids["qvel_arm"]
    assert np.abs(qvel[0, arm] - qvel[1, arm]).max() > 1e-4  # the gain scales differ per world

    # Another seed's worlds are an argument of the compiled reset and step, not constants
    # in them: the same programs run them (no retrace, same lowered text, so also a
    # persistent-cache hit in a new process) and give what an env built for that seed gives.
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    act = jnp.full((2, env.action_size), -0.4)
    text0 = env._reset_compiled.lower(keys, None, env.model_fields).as_text()
    q0 = np.asarray(env._step_jit(env._reset_jit(keys), act).pipeline_state.qvel)
    env.set_dr_key(D.dr_key(1))
    assert env._reset_compiled.lower(keys, None, env.model_fields).as_text() == text0
    s1 = env._step_jit(env._reset_jit(keys), act)
    assert env._reset_compiled._cache_size() == 1 and env._step_jit._cache_size() == 1
    fresh = MJXEnv(make_env_spec(cfg, "joint_velocity"), 2, render=False, dr_key=D.dr_key(1))
    for k in fresh.model_fields:
        np.testing.assert_array_equal(np.asarray(s1.info[MODEL_KEY][k]), np.asarray(fresh.model_fields[k]), err_msg=k)
    f1 = fresh._step_jit(fresh._reset_jit(keys), act)
    q1 = np.asarray(s1.pipeline_state.qvel)
    np.testing.assert_array_equal(q1, np.asarray(f1.pipeline_state.qvel))
    assert np.abs(q1 - q0).max() > 1e-4  # and the seeds' worlds differ
