"""Contract tests parametrized over the registry: every action space and task that is
registered, a third party's too, is checked the moment it registers."""

from __future__ import annotations

import numpy as np
import pytest

from actionbench.core import ArmState, RobotSpec
from actionbench.core.registry import get_registry
from actionbench.tasks.scene import LOW_HOME, Q_MAX, Q_MIN, QD_MAX

REG = get_registry()
ROBOT = RobotSpec(tuple(Q_MIN), tuple(Q_MAX), tuple(QD_MAX), 0.04)


def test_public_robot_spec_is_the_backends():
    """``actionbench.tasks.panda.ROBOT_SPEC`` (docs/writing-a-plugin.md) is what the backends build spaces with."""
    from actionbench.tasks.panda import ROBOT_SPEC, panda_robot_spec

    assert ROBOT_SPEC == ROBOT and panda_robot_spec(0.02).ctrl_dt == 0.02


def consistent_state(xp, batch=3, seed=0):
    """A batch of states where the last targets equal the measured configuration."""
    from actionbench.tasks.panda.kinematics import forward_kinematics

    rng = np.random.default_rng(seed)
    q = np.asarray(LOW_HOME)[None] + rng.uniform(-0.15, 0.15, (batch, 7))
    pos, rot = forward_kinematics(q)
    arrs = [q, np.zeros_like(q), pos, rot, q, pos, rot]
    return ArmState(*[xp.asarray(a, dtype=xp.float32) for a in arrs])


def make_space(name):
    cls = REG.get("action_space", name)
    return cls(cls.Params(), ROBOT)


@pytest.mark.parametrize("name", REG.names("action_space"))
def test_zero_action_holds_still(name):
    """Increments and velocities: a zero action keeps the arm where it is. Not demanded of an
    absolute space (``absolute = True``: its zero action is a definite target); its command
    must still have the right shapes and finite values."""
    space = make_space(name)
    st = consistent_state(np)
    cmd = space.command(np.zeros((3, 7), np.float32), st)
    assert cmd.target.shape == (3, 7) and cmd.ik_failed.shape == (3,)
    if getattr(space, "absolute", False):
        assert np.all(np.isfinite(cmd.target)) and np.all(np.isfinite(cmd.joint_target))
        pytest.skip(f"{name} is absolute (absolute = True): a zero action is a target, not 'hold still'")
    assert not np.any(cmd.ik_failed)
    np.testing.assert_allclose(cmd.joint_target, st.q, atol=2e-4)
    if space.actuator == "velocity":
        np.testing.assert_allclose(cmd.target, 0.0, atol=5e-3)


@pytest.mark.parametrize("name", REG.names("action_space"))
def test_numpy_and_jax_agree(name):
    import jax
    import jax.numpy as jnp

    space = make_space(name)
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, (3, 7)).astype(np.float32)
    out_np = space.command(a, consistent_state(np))
    out_jax = jax.jit(space.command)(jnp.asarray(a), consistent_state(jnp))
    for x, y in zip(out_np, out_jax):
        np.testing.assert_allclose(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), atol=2e-4)


@pytest.mark.parametrize("name", REG.names("action_space"))
def test_targets_respect_limits(name):
    space = make_space(name)
    rng = np.random.default_rng(2)
    st = consistent_state(np, batch=64, seed=3)
    a = rng.uniform(-1, 1, (64, 7)).astype(np.float32) * 50  # far outside [-1, 1]
    cmd = space.command(np.clip(a, -1, 1), st)
    lo, hi = np.asarray(Q_MIN) + ROBOT.joint_margin, np.asarray(Q_MAX) - ROBOT.joint_margin
    assert np.all(cmd.joint_target >= lo - 1e-6) and np.all(cmd.joint_target <= hi + 1e-6)
    if space.actuator == "velocity":
        assert np.all(np.abs(cmd.target) <= np.asarray(QD_MAX) + 1e-6)


# -- torque action spaces: ActionSpace.torque, fed with the arm's dynamics from MuJoCo C -----

TORQUE_SPACES = [n for n in REG.names("action_space") if REG.get("action_space", n).actuator == "torque"]
_PANDA: dict = {}


def panda_model():
    """The scene's MuJoCo C model (this project's Panda, ``gravcomp=1``) and its ids, built once."""
    if not _PANDA:
        from actionbench.core.experiments import load_experiment
        from actionbench.plugins.backends.env_spec import make_env_spec

        cfg, _ = load_experiment("fig-pick-sim")
        spec = make_env_spec(cfg, "joint_position_increment")
        _PANDA.update(m=spec.mj_model, ids=spec.ids)
    return _PANDA["m"], _PANDA["ids"]


def mujoco_dynamics(q, qd):
    """A batch of :class:`DynamicsState` at joint positions/velocities (n, 7) from MuJoCo C
    (``mj_forward``, ``mj_fullM``, ``mj_jacSite``, ``qfrc_bias - qfrc_gravcomp``), float64."""
    import mujoco

    from actionbench.core import DynamicsState

    m, ids = panda_model()
    d = mujoco.MjData(m)
    qa, va, tcp = ids["qpos_arm"], ids["qvel_arm"], ids["tcp_site"]
    full, jp, jr = np.zeros((m.nv, m.nv)), np.zeros((3, m.nv)), np.zeros((3, m.nv))
    out = {k: [] for k in DynamicsState._fields}
    for qi, qdi in zip(np.asarray(q, float), np.asarray(qd, float)):
        d.qpos[qa], d.qvel[:] = qi, 0.0
        d.qvel[va] = qdi
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, full)
        mujoco.mj_jacSite(m, d, jp, jr, tcp)
        for k, v in (("q", qi), ("qd", qdi), ("ee_pos", d.site_xpos[tcp]), ("ee_rot", d.site_xmat[tcp].reshape(3, 3)),
                     ("jac", np.concatenate([jp[:, va], jr[:, va]])), ("mass", full[np.ix_(va, va)]),
                     ("bias", (d.qfrc_bias - d.qfrc_gravcomp)[va])):
            out[k].append(np.array(v, dtype=float))
    return DynamicsState(*[np.stack(out[k]) for k in DynamicsState._fields])


def states_at(q, qd):
    """(ArmState, DynamicsState) at (q, qd), the last targets equal to the measured pose."""
    dyn = mujoco_dynamics(q, qd)
    return ArmState(dyn.q, dyn.qd, dyn.ee_pos, dyn.ee_rot, dyn.q, dyn.ee_pos, dyn.ee_rot), dyn


def _cast(tup, xp, dtype):
    return type(tup)(*[xp.asarray(x, dtype=dtype) if np.asarray(x).dtype != bool else xp.asarray(x) for x in tup])


@pytest.mark.parametrize("name", TORQUE_SPACES)
def test_torque_zero_action_at_rest_commands_only_the_compensation(name):
    """A zero action at rest, with the last targets at the measured pose: no feedback torque,
    only the bias (Coriolis and any gravity the model does not compensate; ~0 at rest)."""
    space = make_space(name)
    q = np.asarray(LOW_HOME)[None] + np.random.default_rng(4).uniform(-0.1, 0.1, (8, 7))
    st, dyn = states_at(q, np.zeros_like(q))
    tau = space.torque(space.command(np.zeros((8, 7)), st), dyn)
    assert tau.shape == (8, 7)
    np.testing.assert_allclose(tau, dyn.bias, atol=1e-6)


@pytest.mark.parametrize("name", TORQUE_SPACES)
def test_torque_numpy_and_jax_agree(name):
    """The torque law on NumPy float64 (the twin) and jitted JAX float32 (MJX)."""
    import jax
    import jax.numpy as jnp

    space = make_space(name)
    rng = np.random.default_rng(5)
    q = np.asarray(LOW_HOME)[None] + rng.uniform(-0.3, 0.3, (16, 7))
    st, dyn = states_at(q, rng.uniform(-1, 1, (16, 7)))
    st = st._replace(prev_ee_pos=st.prev_ee_pos + rng.uniform(-0.03, 0.03, (16, 3)), prev_joint_target=st.q + rng.uniform(-0.1, 0.1, (16, 7)))
    a = rng.uniform(-1, 1, (16, 7))
    tau_np = space.torque(space.command(a, st), dyn)
    fn = jax.jit(lambda a, st, dyn: space.torque(space.command(a, st), dyn))
    tau_jax = np.asarray(fn(jnp.asarray(a, jnp.float32), _cast(st, jnp, jnp.float32), _cast(dyn, jnp, jnp.float32)))
    assert np.abs(tau_np).max() > 1.0  # something to compare, not only zeros
    np.testing.assert_allclose(tau_jax, tau_np, atol=2e-2, rtol=1e-3)


@pytest.mark.parametrize("name", TORQUE_SPACES)
def test_fuzzed_actions_give_finite_torques_within_limits(name):
    """10,000 actions (uniform, the corners of [-1, 1]^7, zeros) at 100 states drawn over the
    whole joint range (singular poses included: q4 near its upper limit straightens the
    elbow) with velocities up to the limits and last targets off the arm: every torque
    finite and within the torque limits, on NumPy and in jitted JAX."""
    import jax
    import jax.numpy as jnp

    space = make_space(name)
    rng = np.random.default_rng(6)
    lo, hi, qdm = np.asarray(Q_MIN), np.asarray(Q_MAX), np.asarray(QD_MAX)
    q = rng.uniform(lo, hi, (100, 7))
    q[:10, 3] = hi[3] - 1e-3  # elbow straight: a singular pose
    st, dyn = states_at(q, rng.uniform(-qdm, qdm, (100, 7)))
    rep = lambda t: type(t)(*[np.repeat(x, 100, axis=0) for x in t])  # noqa: E731 - 100 actions per state
    st, dyn = rep(st), rep(dyn)
    st = st._replace(prev_ee_pos=st.prev_ee_pos + rng.uniform(-0.5, 0.5, (10_000, 3)), prev_joint_target=rng.uniform(lo, hi, (10_000, 7)))
    a = rng.uniform(-1, 1, (10_000, 7))
    a[:128] = np.where(rng.uniform(size=(128, 7)) < 0.5, -1.0, 1.0)
    a[128:256] = 0.0
    lim = np.asarray(ROBOT.tau_max)
    tau_np = space.torque(space.command(a, st), dyn)
    fn = jax.jit(lambda a, st, dyn: space.torque(space.command(a, st), dyn))
    tau_jax = np.asarray(fn(jnp.asarray(a, jnp.float32), _cast(st, jnp, jnp.float32), _cast(dyn, jnp, jnp.float32)))
    for tau in (tau_np, tau_jax):
        assert tau.shape == (10_000, 7) and np.all(np.isfinite(tau))
        assert np.all(np.abs(tau) <= lim + 1e-5)
    assert np.abs(tau_np).max() > 0.5 * lim.min()  # the fuzz reaches large torques


@pytest.mark.parametrize("name", REG.names("task"))
def test_task_reset_distribution_in_bounds(name):
    cls = REG.get("task", name)
    task = cls(cls.Params())
    u = np.random.default_rng(0).uniform(size=(1000, task.reset_uniforms))
    r = task.sample_reset(u)
    assert r.ee_pos.shape == (1000, 3) and r.box_pos.shape == (1000, 3) and r.box_quat.shape == (1000, 4)
    np.testing.assert_allclose(np.linalg.norm(r.box_quat, axis=-1), 1.0, atol=1e-9)
    assert np.all(r.box_pos[:, 2] > 0)  # resting on the floor, not inside it
    # independent draws: the start TCP and the cuboid offsets are uncorrelated
    c = np.corrcoef(r.ee_pos[:, 1], r.box_pos[:, 1])[0, 1]
    assert abs(c) < 0.15


@pytest.mark.parametrize("name", REG.names("task"))
def test_task_scene_compiles_with_each_actuator(name):
    from actionbench.core.config import validate_dict
    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.backends.env_spec import make_env_spec

    exp = "fig-pick-sim" if name == "PandaPickCuboid" else "fig-push-sim"
    cfg, _ = load_experiment(exp)
    for space in ("joint_velocity", "joint_position_increment"):
        spec = make_env_spec(cfg, space)
        assert spec.mj_model.nu == 8 and spec.mj_model.ncam >= 1
        assert spec.ids["camera"] >= 0 and spec.ids["tcp_site"] >= 0
    for space in TORQUE_SPACES:  # the motor actuators: ctrl is the joint torque [N m], within the torque limits
        data = cfg.model_dump(mode="json", exclude_none=True)
        data["action_spaces"] = [{"kind": space}]
        m = make_env_spec(validate_dict(data, f"{exp} + {space}"), space).mj_model
        assert m.nu == 8 and m.actuator_gainprm[0, 0] == 1.0 and not m.actuator_biasprm[:7].any()
        np.testing.assert_allclose(m.actuator_ctrlrange[:7, 1], ROBOT.tau_max)
        np.testing.assert_allclose(m.actuator_forcerange[:7, 1], ROBOT.tau_max)


def experiment_listing(name: str) -> str | None:
    """The first registered training experiment that lists action space ``name``, if any."""
    from actionbench.core.experiments import load_experiment

    for exp in REG.names("experiment"):
        cfg, _ = load_experiment(exp)
        if cfg.kind == "training" and any(a.kind == name for a in cfg.action_spaces):
            return exp
    return None


def _config_with(name: str):
    """An experiment config that lists action space ``name`` (the registered experiment
    that has it, else fig-pick-sim with it appended), so any plugin can be stepped."""
    from actionbench.core.config import validate_dict
    from actionbench.core.experiments import load_experiment

    exp = experiment_listing(name)
    if exp is not None:
        return load_experiment(exp)[0]
    cfg, path = load_experiment("fig-pick-sim")
    data = cfg.model_dump(mode="json", exclude_none=True)
    data["action_spaces"] = [{"kind": name}]
    return validate_dict(data, f"{path} + {name}")


@pytest.mark.slow
@pytest.mark.parametrize("name", REG.names("action_space"))
def test_action_space_steps_the_mjx_env(name, env_factory):
    """Every registered action space, a third party's too, runs through the same env step
    (the session's env of a registered experiment where one lists the space: the torque
    spaces' other MJX tests, tests/test_torque_spaces.py, reuse its compiled step)."""
    import jax
    import jax.numpy as jnp

    from actionbench.plugins.backends.env_spec import make_env_spec
    from actionbench.plugins.backends.mjx_env import MJXEnv

    exp = experiment_listing(name)
    env = env_factory(exp, name, 2, False) if exp is not None else MJXEnv(make_env_spec(_config_with(name), name), 2, render=False)
    st = env._reset_jit(jax.random.split(jax.random.PRNGKey(0), 2))
    q0 = np.asarray(st.pipeline_state.qpos[:, env.ids["qpos_arm"]])
    a = jnp.zeros((2, env.action_size)).at[:, 0].set(0.5)
    for _ in range(2):
        st = env._step_jit(st, a)
    q = np.asarray(st.pipeline_state.qpos[:, env.ids["qpos_arm"]])
    assert np.all(np.isfinite(q)) and np.abs(q - q0).max() > 1e-4  # the arm moved under the action
    assert np.all(np.asarray(st.metrics["nan_action"]) == 0)


def _experiment_for_task(task: str) -> str:
    from actionbench.core.experiments import load_experiment

    for exp in REG.names("experiment"):
        cfg, _ = load_experiment(exp)
        if cfg.kind == "training" and cfg.task.kind == task and any(a.kind == "joint_position_increment" for a in cfg.action_spaces):
            return exp
    pytest.skip(f"no training experiment registered for task {task}")


@pytest.mark.slow
@pytest.mark.parametrize("task", REG.names("task"))
def test_task_rollout_is_deterministic(task, env_factory):
    """Same seed, same rollout bit for bit (physics, pixels, rewards); another seed differs."""
    import jax
    import jax.numpy as jnp

    exp = _experiment_for_task(task)
    env = env_factory(exp, "joint_position_increment", 2, True)

    def roll(seed):
        st = env._reset_jit(jax.random.split(jax.random.PRNGKey(seed), 2))
        out = [st]
        a = jnp.tile(jnp.linspace(-0.3, 0.3, env.action_size)[None], (2, 1))
        for _ in range(3):
            st = env._step_jit(st, a)
            out.append(st)
        return out

    a, b, c = roll(5), roll(5), roll(6)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x.pipeline_state.qpos), np.asarray(y.pipeline_state.qpos))
        np.testing.assert_array_equal(np.asarray(x.obs["pixels/view_0"]), np.asarray(y.obs["pixels/view_0"]))
        np.testing.assert_array_equal(np.asarray(x.reward), np.asarray(y.reward))
    assert not np.array_equal(np.asarray(a[0].pipeline_state.qpos), np.asarray(c[0].pipeline_state.qpos))
