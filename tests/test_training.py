"""Training: the brax shim, PPO parity with brax's own ppo.train, a CPU smoke run on the
real MJX env, checkpoints/export/inference, and a SIGKILL + resume that ends bit-identical.

Compiled work is shared: the real-env runs go through one cached trainer
(``run.get_trainer``, keyed by config hash), so the smoke run and the resumed run
compile once. The persistent XLA cache is ``$ACTIONBENCH_JAX_CACHE`` when set.
"""

from __future__ import annotations

import csv
import functools
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

CACHE = os.environ.get("ACTIONBENCH_JAX_CACHE") or str(Path(tempfile.gettempdir()) / "actionbench-jax-cache")
os.environ.setdefault("ACTIONBENCH_JAX_CACHE", CACHE)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from actionbench.plugins.training.run import configure_jax  # noqa: E402

configure_jax(CACHE)

# -- a tiny stand-in env (brax Env protocol, natively batched, same obs layout) --------


class ToyEnv:
    """Batched toy task: act = target (in ``_prop`` and as the image colour); reward
    1 - mean squared error; success (a metric) when close; 8-step episodes; resets
    finished worlds itself, like MJXEnv. The task is learned from ``_prop``: brax's
    per-image, per-channel LayerNorm turns a flat-coloured image into zeros, so the CNN
    sees (almost) nothing here; tests of the encoders use textured pixels."""

    def __init__(self, num_worlds: int, size: int = 16, action_dim: int = 3, horizon: int = 8):
        self.num_worlds = num_worlds
        self.size = size
        self.a = action_dim
        self.horizon = horizon

    observation_size = property(lambda self: {"pixels/view_0": (self.size, self.size, 3), "_prop": (self.a + 2,)})
    action_size = property(lambda self: self.a)
    backend = "toy"
    unwrapped = property(lambda self: self)

    def _draw(self, keys):
        k = jax.vmap(lambda kk: jax.random.split(kk, 2))(keys)
        target = jax.vmap(lambda kk: jax.random.uniform(kk, (self.a,), minval=-0.8, maxval=0.8))(k[:, 0])
        return target, k[:, 1]

    def _obs(self, target, steps):
        n = target.shape[0]
        colour = 0.5 + 0.5 * target[:, :3]
        pix = jnp.broadcast_to(colour[:, None, None, :], (n, self.size, self.size, 3))
        prop = jnp.concatenate([target, steps[:, None].astype(jnp.float32) / self.horizon, jnp.ones((n, 1))], -1)
        return {"pixels/view_0": pix.astype(jnp.float32), "_prop": prop.astype(jnp.float32)}

    def _metrics(self, n):
        z = jnp.zeros((n,), jnp.float32)
        return {"success": z, "floor_collision": z, "cube_collision": z, "jerk_per_step": z, "ik_failure": z,
                "pushed_distance": z, "reward_match": z}

    def reset(self, keys):
        from brax.envs.base import State

        target, rng = self._draw(keys)
        n = keys.shape[0]
        steps = jnp.zeros((n,), jnp.int32)
        z = jnp.zeros((n,), jnp.float32)
        info = {"rng": rng, "target": target, "steps": steps, "truncation": z,
                "episode_metrics": {"reward": z}, "episode_done": z}
        return State(None, self._obs(target, steps), z, z, self._metrics(n), info)

    def step(self, state, action):
        info = dict(state.info)
        target = info["target"]
        err = jnp.mean((jnp.clip(action, -1, 1) - target) ** 2, axis=-1)
        reward = 1.0 - err
        success = err < 0.01  # a metric only: episodes always last `horizon` steps
        steps = info["steps"] + 1
        timeout = steps >= self.horizon
        done = timeout
        new_target, rng = self._draw(info["rng"])
        target = jnp.where(done[:, None], new_target, target)
        steps = jnp.where(done, 0, steps)
        m = self._metrics(target.shape[0])
        m.update(success=success.astype(jnp.float32), reward_match=reward, jerk_per_step=jnp.abs(action).sum(-1))
        info.update(rng=rng, target=target, steps=steps, truncation=(timeout & ~success).astype(jnp.float32),
                    episode_done=done.astype(jnp.float32))
        return state.replace(obs=self._obs(target, steps), reward=reward, done=done.astype(jnp.float32), metrics=m, info=info)


def toy_ppo_cfg(**kw):
    from actionbench.core.config import PPOConfig

    base = dict(num_timesteps=2 * 4 * 8 * 2 * 2, num_envs=8, num_eval_envs=8, num_evals=3, batch_size=8,
                num_minibatches=2, unroll_length=4, num_updates_per_batch=2, eval_episode_steps=8,
                policy_hidden=(32, 32), value_hidden=(32, 32))
    base.update(kw)
    return PPOConfig(**base)


# -- (a) the device_put_replicated shim -------------------------------------------------


def test_brax_shim_installed_and_exercised():
    from brax.training import pmap

    from actionbench.plugins.training import brax_compat

    assert brax_compat.ensure_brax_compat() in (True, False)
    if brax_compat.shim_installed():
        assert jax.device_put_replicated is brax_compat._device_put_replicated
    # brax's own helper that calls jax.device_put_replicated
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "n": jnp.int32(3)}
    rep = pmap.bcast_local_devices(tree, 1)
    assert rep["w"].shape == (1, 2, 3) and rep["n"].shape == (1,)
    np.testing.assert_array_equal(np.asarray(rep["w"][0]), np.asarray(tree["w"]))
    pmap.assert_is_replicated(rep)


# -- PPO parity with brax's ppo.train (toy env, 1 device) ------------------------------


def _brax_train_params(cfg, seed):
    """brax's own ppo.train (through the shim) on the toy env with the same settings."""
    from brax.training.agents.ppo import networks_vision
    from brax.training.agents.ppo import train as brax_ppo
    from flax import linen

    factory = functools.partial(
        networks_vision.make_ppo_networks_vision,
        policy_hidden_layer_sizes=cfg.policy_hidden, value_hidden_layer_sizes=cfg.value_hidden,
        activation=linen.relu, normalise_channels=True, policy_obs_key="_prop", value_obs_key="_prop",
    )
    snaps = []
    _, params, _ = brax_ppo.train(
        environment=ToyEnv(cfg.num_envs), num_timesteps=cfg.num_timesteps, wrap_env=False, vision=True,
        augment_pixels=cfg.augment_pixels, num_envs=cfg.num_envs, learning_rate=cfg.learning_rate,
        entropy_cost=cfg.entropy_cost, discounting=cfg.discounting, unroll_length=cfg.unroll_length,
        batch_size=cfg.batch_size, num_minibatches=cfg.num_minibatches, num_updates_per_batch=cfg.num_updates_per_batch,
        num_resets_per_eval=1, normalize_observations=True, reward_scaling=cfg.reward_scaling,
        clipping_epsilon=cfg.clipping_epsilon, gae_lambda=cfg.gae_lambda, max_grad_norm=cfg.max_grad_norm,
        network_factory=factory, seed=seed, num_evals=cfg.num_evals, num_eval_envs=cfg.num_eval_envs,
        episode_length=cfg.eval_episode_steps,
        run_evals=False, policy_params_fn=lambda step, mk, p: snaps.append((int(step), jax.device_get(p))),
    )
    return params, snaps


def test_ppo_matches_brax_ppo_train():
    from actionbench.plugins.training.ppo import PPOTrainer

    cfg = toy_ppo_cfg()
    trainer = PPOTrainer(ToyEnv(cfg.num_envs), ToyEnv(cfg.num_eval_envs), cfg)
    state = trainer.init(seed=3)
    steps = []
    while int(state.epoch) < trainer.num_epochs:
        state, m = trainer.run_epoch(state)
        steps.append(state.env_steps)
        assert np.isfinite(m["training/total_loss"])
    ours = jax.device_get(trainer.inference_params(state))
    brax_params, snaps = _brax_train_params(cfg, seed=3)
    assert [s for s, _ in snaps[1:]] == steps
    la, lb = jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(jax.device_get(brax_params))
    assert len(la) == len(lb)
    worst = max(float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)))) for a, b in zip(la, lb))
    if jax.default_backend() == "cpu":  # same computation, same keys: bit-identical on CPU
        assert worst == 0.0, worst
    for a, b in zip(la, lb):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=2e-5)


def test_rollout_keeps_brax_unroll_with_last_next_obs_only():
    """``unroll_keeping_last_next_obs`` is brax's ``generate_unroll`` (same final state,
    observations, actions, rewards, discounts, extras) with ``next_observation`` kept for
    the last step only; on a toy env whose episodes end inside the unroll."""
    from brax.training import acting

    from actionbench.plugins.training.ppo import PPOTrainer, unroll_keeping_last_next_obs

    cfg = toy_ppo_cfg(unroll_length=6)
    trainer = PPOTrainer(ToyEnv(cfg.num_envs, horizon=4), None, cfg)
    core = trainer.init(seed=4).core
    policy = trainer.make_policy((core.normalizer_params, core.params.policy, core.params.value))
    env = trainer.env
    start = trainer.reset_envs(trainer.init(seed=4).key_envs)
    key = jax.random.PRNGKey(9)
    fields = ("truncation",)
    # both compiled, as in the trainer (op by op, the two differ in the last bit of some actions)
    want_state, want = jax.jit(lambda s, k: acting.generate_unroll(env, s, policy, k, 6, extra_fields=fields))(start, key)
    got_state, got = jax.jit(lambda s, k: unroll_keeping_last_next_obs(env, s, policy, k, 6, extra_fields=fields))(start, key)
    if jax.default_backend() == "cpu":
        eq = np.testing.assert_array_equal
    else:  # other fusions elsewhere may differ in the last bit
        def eq(a, b):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6)
    jax.tree_util.tree_map(eq, got_state.obs, want_state.obs)
    for name in ("observation", "action", "reward", "discount", "extras"):
        jax.tree_util.tree_map(eq, getattr(got, name), getattr(want, name))
    jax.tree_util.tree_map(lambda g, w: eq(g, w[-1:]), got.next_observation, want.next_observation)
    assert float(jnp.min(want.discount)) == 0.0  # an episode ended (and reset) inside the unroll


def test_progress_callback_sees_every_step_in_order_and_changes_nothing():
    """``run_epoch(on_step=...)`` reports each training step once, in order, with the env
    steps done so far (it reports a step while the next one is already queued), and the
    epoch's result is the same as without the callback."""
    from actionbench.plugins.training.ppo import PPOTrainer

    cfg = toy_ppo_cfg(num_evals=2)
    trainer = PPOTrainer(ToyEnv(cfg.num_envs), None, cfg)
    seen = []
    with_cb, _ = trainer.run_epoch(trainer.init(seed=2), on_step=lambda i, done: seen.append((i, done)))
    without, _ = trainer.run_epoch(trainer.init(seed=2))
    per = trainer.env_step_per_training_step
    assert seen == [(i, (i + 1) * per) for i in range(trainer.steps_per_epoch)] and len(seen) >= 2
    for a, b in zip(jax.tree_util.tree_leaves(with_cb.core.params), jax.tree_util.tree_leaves(without.core.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _differing_leaves(a, b) -> list[int]:
    """Indices of the leaves where two pytrees differ (shape, dtype or any bit)."""
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    return [i for i, (x, y) in enumerate(zip(la, lb))
            if np.asarray(x).shape != np.asarray(y).shape or not np.array_equal(np.asarray(x), np.asarray(y))]


def test_batched_seeds_train_as_their_own_runs():
    """``PPOTrainer(num_seeds=2)`` on one env of 2 x num_envs worlds: after two epochs each
    seed's whole state (params, optimizer, normalizer, keys) is bit for bit the state of
    its own single-seed run, and so are its evaluations and loss terms; the rollout sums
    are each seed's (summed in another order: float rounding only)."""
    from actionbench.plugins.training.ppo import PPOTrainer

    cfg = toy_ppo_cfg()
    single = PPOTrainer(ToyEnv(cfg.num_envs), ToyEnv(cfg.num_eval_envs), cfg)
    batched = PPOTrainer(ToyEnv(2 * cfg.num_envs), ToyEnv(cfg.num_eval_envs), cfg, num_seeds=2)
    with pytest.raises(ValueError, match="expected num_envs \\* 2 seeds"):
        PPOTrainer(ToyEnv(cfg.num_envs), None, cfg, num_seeds=2)
    seeds = [3, 7]
    both = batched.init_seeds(seeds)
    alone = [single.init(s) for s in seeds]
    for _ in range(2):
        both, got = batched.run_epoch(both)
        for i in range(2):
            alone[i], want = single.run_epoch(alone[i])
            for k, v in want.items():
                if k.startswith("training/") and k.endswith("loss"):
                    assert got[i][k] == v, k
                elif k.startswith("train/"):
                    np.testing.assert_allclose(got[i][k], v, rtol=1e-5, err_msg=k)
            assert got[i]["training/sps_process"] == 2 * got[i]["training/sps"]
    evals = batched.evaluate_seeds(both)
    for i in range(2):
        assert not _differing_leaves(batched.seed_state(both, i), alone[i]), f"seed {seeds[i]} left its own run"
        assert evals[i] == {**single.evaluate(alone[i]), "eval/epoch_eval_time": evals[i]["eval/epoch_eval_time"],
                            "eval/sps": evals[i]["eval/sps"]}
    assert _differing_leaves(alone[0].core.params, alone[1].core.params)  # two seeds, two different runs


def test_resume_groups_start_seeds_together_from_an_epoch_they_all_hold(tmp_path):
    from actionbench.plugins.training.checkpoints import checkpoint_name
    from actionbench.plugins.training.run import resume_groups

    held = {0: [3, 4], 1: [3], 2: [], 3: [1, 2], 4: [4, 5]}  # seed -> epochs of its checkpoints
    dirs = {}
    for s, epochs in held.items():
        dirs[s] = tmp_path / f"seed{s}" / "checkpoints"
        dirs[s].mkdir(parents=True)
        for e in epochs:
            (dirs[s] / checkpoint_name(e, 80 * e)).write_bytes(b"")
        (dirs[s] / ".ckpt_0009.tmp").write_bytes(b"")  # a killed writer's temporary: ignored
    groups = [[(s, p.name if p else None) for s, p in g] for g in resume_groups(dirs)]
    assert groups == [
        [(2, None)],  # fresh
        [(3, checkpoint_name(2, 160))],
        [(0, checkpoint_name(3, 240)), (1, checkpoint_name(3, 240))],  # seed 0 one epoch back, with seed 1
        [(4, checkpoint_name(5, 400))],
    ]


def test_ppo_learns_toy_task():
    from actionbench.plugins.training.ppo import PPOTrainer

    n = 16
    cfg = toy_ppo_cfg(num_envs=n, num_eval_envs=n, batch_size=n, num_minibatches=4, unroll_length=8,
                      num_updates_per_batch=4, num_evals=5, num_timesteps=n * 8 * 4 * 4 * 4, entropy_cost=1e-3,
                      learning_rate=1e-3, reward_scaling=1.0, augment_pixels=False)
    trainer = PPOTrainer(ToyEnv(n, size=8), ToyEnv(n, size=8), cfg)
    state = trainer.init(seed=0)
    first = trainer.evaluate(state)["eval/episode_reward"]  # ~6.3 of at most 8
    while int(state.epoch) < trainer.num_epochs:
        state, _ = trainer.run_epoch(state)
    last = trainer.evaluate(state)["eval/episode_reward"]
    assert last > first + 1.0, (first, last)


def test_bfloat16_convolutions_train_in_mixed_precision():
    """``ppo.conv_dtype=bfloat16``: the convolutions run in bf16, everything the optimizer
    sees stays float32, the networks still learn the toy task, and an exported network
    description rebuilds the same bf16 network (policies keep their setting on CPU)."""
    from actionbench.plugins.training.ppo import PPOTrainer, make_networks

    n = 16
    cfg = toy_ppo_cfg(num_envs=n, num_eval_envs=n, batch_size=n, num_minibatches=4, unroll_length=8,
                      num_updates_per_batch=4, num_evals=5, num_timesteps=n * 8 * 4 * 4 * 4, entropy_cost=1e-3,
                      learning_rate=1e-3, reward_scaling=1.0, augment_pixels=False, conv_dtype="bfloat16")
    trainer = PPOTrainer(ToyEnv(n, size=8), ToyEnv(n, size=8), cfg)
    assert trainer.netcfg["conv_dtype"] == "bfloat16"
    state = trainer.init(seed=0)
    obs = ToyEnv(n, size=8).reset(jax.random.split(jax.random.PRNGKey(1), n)).obs
    apply = trainer.ppo_network.policy_network.apply
    convs = [e for e in _jaxpr_eqns(jax.make_jaxpr(apply)(state.core.normalizer_params, state.core.params.policy, obs).jaxpr)
             if e.primitive.name == "conv_general_dilated"]
    dtypes = [[str(v.aval.dtype) for v in e.invars + e.outvars] for e in convs]  # image, kernel, output
    assert len(convs) == 3 and all(d == ["bfloat16"] * 3 for d in dtypes), dtypes
    f32 = make_networks({**trainer.netcfg, "conv_dtype": "float32"}).policy_network.apply
    a = apply(state.core.normalizer_params, state.core.params.policy, obs)
    b = f32(state.core.normalizer_params, state.core.params.policy, obs)
    assert a.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=0.05)
    first = trainer.evaluate(state)["eval/episode_reward"]
    while int(state.epoch) < trainer.num_epochs:
        state, m = trainer.run_epoch(state)
        assert np.isfinite(m["training/total_loss"])
    assert {str(x.dtype) for x in jax.tree_util.tree_leaves(state.core.params)} == {"float32"}
    assert {str(x.dtype) for x in jax.tree_util.tree_leaves(state.core.optimizer_state) if jnp.issubdtype(x.dtype, jnp.floating)} == {"float32"}
    last = trainer.evaluate(state)["eval/episode_reward"]
    assert last > first + 1.0, (first, last)
    with pytest.raises(ValueError, match="conv_dtype"):
        make_networks({**trainer.netcfg, "conv_dtype": "float16"})


@pytest.mark.parametrize("shape,k,s", [((2, 64, 64, 3), 8, 4), ((3, 63, 61, 2), 8, 4), ((2, 16, 16, 5), 4, 2),
                                       ((2, 9, 10, 1), 6, 3), ((1, 8, 8, 3), 8, 4)])
def test_space_to_depth_conv_is_the_strided_conv(shape, k, s):
    """The block rearrangement computes XLA's SAME strided convolution, odd sizes included."""
    from actionbench.plugins.training.encoders import space_to_depth_conv

    kx, kk, kb = jax.random.split(jax.random.PRNGKey(0), 3)
    x = jax.random.normal(kx, shape)
    kernel = jax.random.normal(kk, (k, k, shape[-1], 7))
    bias = jax.random.normal(kb, (7,))
    want = jax.lax.conv_general_dilated(x, kernel, (s, s), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")) + bias
    got = space_to_depth_conv(x, kernel, bias, s)
    assert got.shape == want.shape
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match="divisible"):
        space_to_depth_conv(x, jax.random.normal(kk, (5, 5, shape[-1], 7)), None, 2)


def _jaxpr_eqns(jaxpr):
    """Every equation of a jaxpr, those of nested jaxprs (pjit, custom_jvp, scan) included."""
    for e in jaxpr.eqns:
        yield e
        for p in e.params.values():
            for sub in p if isinstance(p, (list, tuple)) else (p,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    yield from _jaxpr_eqns(inner)


def assert_grads_match(got, want, rtol, every_param_moves=True):
    """Each leaf of gradient tree ``got`` within ``rtol`` of ``want``'s, relative to that
    leaf's largest entry; with ``every_param_moves`` each of ``want``'s leaves is nonzero."""
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(got), jax.tree_util.tree_leaves(want)):
        scale = float(jnp.max(jnp.abs(y)))
        if every_param_moves:
            assert scale > 0, jax.tree_util.keystr(path)  # every parameter gets a gradient
        err = float(jnp.max(jnp.abs(x - y))) / max(scale, 1e-12)
        assert err < rtol, (jax.tree_util.keystr(path), err)


@pytest.mark.parametrize("conv_dtype", ["float32", "bfloat16"])
def test_space_to_depth_first_conv_is_the_same_network(conv_dtype):
    """``ppo.conv1_space_to_depth``: brax's parameters unchanged, no strided convolution
    left in the network (NatureCNN's 8x8/4 and 4x4/2 both become 2x2 stride-1 ones), outputs and gradients equal to brax's own network with the same
    conv dtype (float32: to 1e-5; bf16: within bf16 rounding), recorded in the network
    description. Textured random pixels: the toy env's flat-coloured images are all zero
    after brax's per-image LayerNorm, which leaves the CNN without gradient in any variant."""
    from actionbench.plugins.training.ppo import PPOTrainer, make_networks

    n = 4
    cfg = toy_ppo_cfg(num_envs=n, num_eval_envs=n, batch_size=n, num_minibatches=2, unroll_length=4,
                      conv_dtype=conv_dtype, conv1_space_to_depth=True)
    env = ToyEnv(n, size=16)
    trainer = PPOTrainer(env, None, cfg)
    assert trainer.netcfg["conv1_space_to_depth"] is True
    state = trainer.init(seed=0)
    obs = dict(env.reset(jax.random.split(jax.random.PRNGKey(1), n)).obs)
    obs.update({k: jax.random.uniform(jax.random.PRNGKey(2), v.shape) for k, v in obs.items() if k.startswith("pixels/")})
    norm, pol, val = state.core.normalizer_params, state.core.params.policy, state.core.params.value
    s2d = trainer.ppo_network
    ref = make_networks({**trainer.netcfg, "conv1_space_to_depth": False})
    # (window strides, kernel shape) of every convolution the network runs; the jaxpr's
    # equations, not its text, whose parameters sit on later lines than the primitive's name
    convs = [(e.params["window_strides"], tuple(e.invars[1].aval.shape))
             for e in _jaxpr_eqns(jax.make_jaxpr(s2d.policy_network.apply)(norm, pol, obs).jaxpr)
             if e.primitive.name == "conv_general_dilated"]
    assert convs == [((1, 1), (2, 2, 48, 32)), ((1, 1), (2, 2, 128, 64)), ((1, 1), (3, 3, 64, 64))], convs
    plain = [e.params["window_strides"] for e in _jaxpr_eqns(jax.make_jaxpr(ref.policy_network.apply)(norm, pol, obs).jaxpr)
             if e.primitive.name == "conv_general_dilated"]
    assert plain == [(4, 4), (2, 2), (1, 1)], plain  # the check above can tell the two apart
    f32 = conv_dtype == "float32"
    for net in ("policy_network", "value_network"):
        p = pol if net == "policy_network" else val
        a = getattr(s2d, net).apply(norm, p, obs)
        b = getattr(ref, net).apply(norm, p, obs)
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5 if f32 else 0.02)
        ga = jax.grad(lambda q: jnp.sum(getattr(s2d, net).apply(norm, q, obs)))(p)
        gb = jax.grad(lambda q: jnp.sum(getattr(ref, net).apply(norm, q, obs)))(p)
        assert_grads_match(ga, gb, 1e-4 if f32 else 0.1)


MULTI_DEVICE_SCRIPT = r"""
import os, sys, json
sys.path.insert(0, os.path.dirname(sys.argv[1]))
import jax, numpy as np
from test_training import ToyEnv, toy_ppo_cfg
from actionbench.plugins.training.ppo import PPOTrainer
assert jax.local_device_count() == 2, jax.devices()
res = {}
for fusion in ("none", "block_diagonal"):  # the fused loss under pmap too
    cfg = toy_ppo_cfg(num_devices=2, encoder_fusion=fusion)
    tr = PPOTrainer(ToyEnv(cfg.num_envs // 2), ToyEnv(cfg.num_eval_envs), cfg)
    st = tr.init(0)
    while int(st.epoch) < tr.num_epochs:
        st, m = tr.run_epoch(st)  # asserts the state stays replicated across devices
    ev = tr.evaluate(st)
    res[fusion] = {"steps": st.env_steps, "loss": m["training/total_loss"], "reward": ev["eval/episode_reward"]}
print(json.dumps(res))
"""


@pytest.mark.parametrize("seed", [0, 7])
def test_gather_pixel_shift_is_brax_pixel_shift(seed):
    """``shift_pixels_gather`` (one gather, no padded copy) returns exactly brax's
    ``_random_translate_pixels``: two views of different sizes and channels (brax draws
    their offsets in sorted key order), B x T sequences, proprioception untouched."""
    from brax.training.agents.ppo.train import _random_translate_pixels as brax_shift

    from actionbench.plugins.training.ppo import shift_pixels_gather

    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(100 + seed), 3)
    obs = {"pixels/view_1": jax.random.uniform(k1, (16, 3, 64, 64, 3)),
           "pixels/view_0": jax.random.uniform(k2, (16, 3, 24, 40, 1)),
           "_prop": jax.random.normal(k3, (16, 3, 5))}
    key = jax.random.PRNGKey(seed)
    want, got = brax_shift(obs, key), shift_pixels_gather(obs, key)
    assert set(got) == set(want)
    for name in want:
        assert got[name].shape == want[name].shape and got[name].dtype == want[name].dtype
        np.testing.assert_array_equal(np.asarray(got[name]), np.asarray(want[name]), err_msg=name)
    assert not np.array_equal(np.asarray(want["pixels/view_1"]), np.asarray(obs["pixels/view_1"]))


def test_multi_device_data_parallel(tmp_path):
    """pmap over 2 (fake) CPU devices: grads/normalizer pmean'ed, state stays replicated; with
    and without the fused encoders in the loss."""
    script = tmp_path / "multi.py"
    script.write_text(MULTI_DEVICE_SCRIPT)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, str(script), str(Path(__file__))], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    import json

    res = json.loads(out.stdout.strip().splitlines()[-1])
    for r in res.values():
        assert r["steps"] == toy_ppo_cfg().num_timesteps and np.isfinite(r["loss"])
    # the fused loss is the same function: the same training up to float rounding
    np.testing.assert_allclose(res["block_diagonal"]["loss"], res["none"]["loss"], rtol=1e-3, atol=1e-5)


# -- real MJX env: smoke run, checkpoints, export, resume after SIGKILL ----------------

ACTION_SPACE = "joint_velocity"
# Small: on a 2-core CPU one batched MJX step takes ~0.25 s at 1, 4 or 8 worlds alike, so
# these runs cost what their number of sequential env steps does (3 x 10 to train, 6 x 5 to
# evaluate); three epochs leave a kill or a time limit a run half done to resume.
EVAL_STEPS = 5
TINY = [
    "ppo.batch_size=4", "ppo.num_minibatches=2", "ppo.unroll_length=5", "ppo.num_updates_per_batch=2",
    "ppo.num_evals=4", f"ppo.eval_episode_steps={EVAL_STEPS}",
]
NUM_ENVS, STEPS = 4, 120  # 40 env steps per training step, 1 per epoch, 3 epochs
EVAL_ROW_STEPS = [0, 40, 80, 120]  # metrics.csv's "step" column: the step-0 evaluation and one per epoch


def _cli_args(out: Path) -> list[str]:
    args = ["train", "fig-pick-sim", "--action-space", ACTION_SPACE, "--seed", "0", "--out", str(out),
            "--num-envs", str(NUM_ENVS), "--steps", str(STEPS)]
    for s in TINY:
        args += ["--set", s]
    return args


def _train_in_process(out: Path):
    from actionbench.plugins.training.run import train_command

    return train_command("fig-pick-sim", ACTION_SPACE, [0], out, NUM_ENVS, STEPS, TINY)[0]


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    t = time.perf_counter()
    r = _train_in_process(out)
    r["test_wall_s"] = time.perf_counter() - t
    return r


def _read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_smoke_training_real_env(reference_run):
    import json

    from actionbench.core.results import METRIC_COLUMNS
    from actionbench.plugins.training.checkpoints import latest_checkpoint, list_checkpoints, load_train_state
    from actionbench.plugins.training.run import get_trainer, resolve_train_config

    r = reference_run
    run = Path(r["run_dir"])
    assert r["done"] and not r["skipped"] and r["env_steps"] == STEPS
    for name in ("metrics.csv", "manifest.json", "DONE", "policy.npz", "final_eval.json"):
        assert (run / name).is_file(), name
    fe = json.loads((run / "final_eval.json").read_text())  # two reset keys, one episode per eval world each
    assert fe["pooled"]["episodes"] == 2 * NUM_ENVS and fe["pooled"]["guided_starts"] == 0
    assert [k["episodes"] for k in fe["per_key"]] == [NUM_ENVS, NUM_ENVS] and fe["seed"] == 0
    assert 0 <= fe["pooled"]["success"]["rate"] <= 1 and fe["pooled"]["metrics"]["episode_length"]["mean"] > 0
    assert list(run.glob("events.out.tfevents.*"))
    rows = _read_rows(run / "metrics.csv")
    assert len(rows) == 4  # initial eval + 3 epochs
    header = list(rows[0])
    assert header[: len(METRIC_COLUMNS)] == list(METRIC_COLUMNS)
    for col in ("training/total_loss", "training/policy_loss", "training/v_loss", "training/entropy_loss",
                "train/reward_per_step", "train/reward_gripper_box_per_step", "eval/episode_reward"):
        assert col in header, col
    assert [int(float(x["step"])) for x in rows] == EVAL_ROW_STEPS
    for x in rows[1:]:
        assert np.isfinite(float(x["training/total_loss"])) and np.isfinite(float(x["train/reward_per_step"]))
        assert float(x["sps"]) > 0
    assert all(float(x["eval/episode_length"]) == EVAL_STEPS for x in rows)

    man = json.loads((run / "manifest.json").read_text())
    assert man["card"] and man["seeds"] == [0] and man["wall_time_s"] > 0 and man["config_hash"]
    assert man["status"] == "done" and man["env_steps"] == STEPS
    # checkpoints reload into the trainer's state structure
    cfg, _ = resolve_train_config("fig-pick-sim", NUM_ENVS, STEPS, TINY)
    trainer = get_trainer(cfg, ACTION_SPACE)
    ckpts = list_checkpoints(run / "checkpoints")
    assert 1 <= len(ckpts) <= 2
    state, meta = load_train_state(latest_checkpoint(run / "checkpoints"), trainer.init(0))
    assert state.env_steps == STEPS and int(state.epoch) == 3 and len(meta["rows"]) == 4
    # the same command again skips the finished run
    again = _train_in_process(Path(r["run_dir"]).parents[3])
    assert again["skipped"]


@pytest.mark.slow
def test_another_seed_reuses_the_compiled_trainer(reference_run, tmp_path):
    """fig-pick-sim randomizes the model per seed; seed 1 trains with the trainer seed 0
    compiled (same envs, no new compilation of reset, step or evaluation), in seed 1's
    own worlds (training and held-out evaluation ones)."""
    from actionbench.plugins.randomizers.model_dr import dr_key, randomized_fields
    from actionbench.plugins.training.run import EVAL_DR_OFFSET, get_trainer, resolve_train_config, train_command

    cfg, _ = resolve_train_config("fig-pick-sim", NUM_ENVS, STEPS, TINY)
    trainer = get_trainer(cfg, ACTION_SPACE, 0)
    env = trainer.env.unwrapped
    assert env.model_fields, "fig-pick-sim has model-level randomizers"
    compiled = [f._cache_size() for f in (trainer._train_step, trainer._reset, trainer._eval)]
    seed0 = {k: np.asarray(v) for k, v in env.model_fields.items()}
    r = train_command("fig-pick-sim", ACTION_SPACE, [1], tmp_path, NUM_ENVS, STEPS, TINY)[0]
    assert r["done"] and r["env_steps"] == STEPS
    assert get_trainer(cfg, ACTION_SPACE, 1) is trainer
    assert [f._cache_size() for f in (trainer._train_step, trainer._reset, trainer._eval)] == compiled
    for e, key in ((env, dr_key(1)), (trainer.eval_env, dr_key(1 + EVAL_DR_OFFSET))):
        want = randomized_fields(e._mj, e._base_mx, e.spec.randomizers, key, e.num_worlds)
        for k, v in want.items():
            np.testing.assert_array_equal(np.asarray(e.model_fields[k]), np.asarray(v), err_msg=k)
    assert any(not np.array_equal(seed0[k], np.asarray(env.model_fields[k])) for k in seed0)
    get_trainer(cfg, ACTION_SPACE, 0)  # back to seed 0's worlds for the tests after this one
    np.testing.assert_array_equal(np.asarray(env.model_fields[next(iter(seed0))]), seed0[next(iter(seed0))])


@pytest.mark.slow
def test_trainer_evaluation_env_draws_no_guided_start(reference_run):
    """Evaluations measure the task from free starts (pick's eval_guided_reset_prob = 0),
    while the training env keeps the reference's 5 % guided starts."""
    import jax

    from actionbench.plugins.training.run import get_trainer, resolve_train_config

    cfg, _ = resolve_train_config("fig-pick-sim", NUM_ENVS, STEPS, TINY)
    trainer = get_trainer(cfg, ACTION_SPACE)
    keys = jax.random.split(jax.random.PRNGKey(5), 4096)
    train_guided = np.asarray(jax.jit(trainer.env.unwrapped._reset_fields)(keys)[0].guided)
    eval_guided = np.asarray(jax.jit(trainer.eval_env._reset_fields)(keys)[0].guided)
    assert 150 < int(train_guided.sum()) < 260
    assert int(eval_guided.sum()) == 0


@pytest.mark.slow
def test_resume_refuses_other_settings(reference_run, tmp_path):
    import shutil

    from actionbench.core.errors import ConfigError
    from actionbench.plugins.training.run import resolve_train_config, run_training, training_hash

    src = Path(reference_run["run_dir"])
    dst = tmp_path / "fig-pick-sim" / "train" / ACTION_SPACE / "seed0"
    shutil.copytree(src / "checkpoints", dst / "checkpoints")  # an unfinished run (no DONE)
    cfg, _ = resolve_train_config("fig-pick-sim", NUM_ENVS, STEPS, TINY + ["ppo.learning_rate=1e-4"])
    with pytest.raises(ConfigError, match="other settings"):
        run_training(cfg, ACTION_SPACE, 0, tmp_path, progress=False)
    # the seed list and the evaluation section are not part of a run's identity
    same, _ = resolve_train_config("fig-pick-sim", NUM_ENVS, STEPS, TINY)
    other_seeds, _ = resolve_train_config("fig-pick-sim", NUM_ENVS, STEPS, TINY + ["seeds=[0]"])
    assert training_hash(same, ACTION_SPACE) == training_hash(other_seeds, ACTION_SPACE)


class TexturedToyEnv(ToyEnv):
    """ToyEnv whose images carry a fixed random texture, so a pixel shift changes them
    (a flat-coloured image is the same under any shift)."""

    def _obs(self, target, steps):
        obs = super()._obs(target, steps)
        tex = jax.random.uniform(jax.random.PRNGKey(5), (self.size, self.size, 1))
        return {**obs, "pixels/view_0": obs["pixels/view_0"] * tex}


@pytest.mark.parametrize("fusion", ["grouped", "block_diagonal"])
@pytest.mark.parametrize("conv_dtype,s2d", [("float32", False), ("float32", True), ("bfloat16", True)])
def test_fused_encoders_are_both_networks(fusion, conv_dtype, s2d):
    """``encoders.fused_policy_value``: the policy's and the value's outputs and their
    gradients (every parameter) of brax's two networks with the same description, over
    ``[T, B]`` observations as brax's loss passes them; float32 to 1e-5, bf16 within its
    rounding. The fused pass runs one convolution per layer, not two."""
    from actionbench.plugins.training import encoders
    from actionbench.plugins.training.ppo import PPOTrainer

    n = 4
    cfg = toy_ppo_cfg(num_envs=n, num_eval_envs=n, batch_size=n, num_minibatches=2, unroll_length=4,
                      conv_dtype=conv_dtype, conv1_space_to_depth=s2d)
    env = ToyEnv(n, size=16)
    trainer = PPOTrainer(env, None, cfg)
    state = trainer.init(seed=0)
    obs = dict(env.reset(jax.random.split(jax.random.PRNGKey(1), n)).obs)
    obs = {k: jnp.stack([v] * 3) for k, v in obs.items()}  # [T=3, B=4, ...]
    obs.update({k: jax.random.uniform(jax.random.PRNGKey(2), v.shape) for k, v in obs.items() if k.startswith("pixels/")})
    norm, params = state.core.normalizer_params, state.core.params
    both = encoders.fused_policy_value(trainer.netcfg, fusion)
    nets = trainer.ppo_network
    f32 = conv_dtype == "float32"

    def fused(p):
        return both(norm, p.policy, p.value, obs)

    def plain(p):
        return nets.policy_network.apply(norm, p.policy, obs), nets.value_network.apply(norm, p.value, obs)

    for a, b in zip(fused(params), plain(params)):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5 if f32 else 0.02)
    weights = jnp.linspace(0.5, 1.5, 16 * 3 * 4).reshape(3, 4, -1)[..., : nets.parametric_action_distribution.param_size]

    def scalar(fn):
        return lambda p: jnp.sum(fn(p)[0] * weights) + jnp.sum(jnp.cos(fn(p)[1]))

    ga, gb = jax.grad(scalar(fused))(params), jax.grad(scalar(plain))(params)
    assert_grads_match(ga, gb, 1e-4 if f32 else 0.1)
    convs = [e for e in _jaxpr_eqns(jax.make_jaxpr(fused)(params).jaxpr) if e.primitive.name == "conv_general_dilated"]
    assert len(convs) == 3, len(convs)
    groups = [e.params["feature_group_count"] for e in convs]
    assert groups == ([1, 2, 2] if fusion == "grouped" else [1, 1, 1]), groups
    with pytest.raises(ValueError, match="encoder fusion"):
        encoders.fused_policy_value(trainer.netcfg, "none")


def test_fused_encoders_with_two_views():
    """Two pixel views: brax's VisionMLP runs CNN_0, CNN_1 over the views in sorted key order
    (its jax.tree.map sorts the dict), whatever order the observation dict has; the fused
    pass maps each view to the same CNN (outputs equal to brax's, for both dict orders)."""
    from actionbench.plugins.training import encoders
    from actionbench.plugins.training.ppo import make_networks, network_config, normalizer_template

    size = {"pixels/view_0": (16, 16, 3), "pixels/view_1": (16, 16, 3), "_prop": (5,)}
    netcfg = network_config(size, 3, toy_ppo_cfg())
    nets = make_networks(netcfg)
    k = jax.random.split(jax.random.PRNGKey(0), 5)
    pp, vp = nets.policy_network.init(k[0]), nets.value_network.init(k[1])
    obs = {"pixels/view_0": jax.random.uniform(k[2], (2, 3, 16, 16, 3)),
           "pixels/view_1": jax.random.uniform(k[3], (2, 3, 16, 16, 3)) ** 3, "_prop": jax.random.normal(k[4], (2, 3, 5))}
    norm = normalizer_template(size)
    got = encoders.fused_policy_value(netcfg, "block_diagonal")(norm, pp, vp, obs)
    want = nets.policy_network.apply(norm, pp, obs), nets.value_network.apply(norm, vp, obs)
    for a, b in zip(got, want):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)
    reordered = {"_prop": obs["_prop"], "pixels/view_1": obs["pixels/view_1"], "pixels/view_0": obs["pixels/view_0"]}
    got2 = encoders.fused_policy_value(netcfg, "block_diagonal")(norm, pp, vp, reordered)
    for a, b in zip(got2, want):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)
    # the check can fail: the views swapped give other outputs
    swapped = {**obs, "pixels/view_0": obs["pixels/view_1"], "pixels/view_1": obs["pixels/view_0"]}
    assert not np.allclose(np.asarray(got[0]), np.asarray(nets.policy_network.apply(norm, pp, swapped)), atol=1e-5)


@pytest.mark.parametrize("fusion", ["grouped", "block_diagonal"])
def test_fused_encoder_loss_is_brax_loss(fusion):
    """``ppo.encoder_fusion``: the trainer's loss (brax's ``compute_ppo_loss``, fed by the
    fused pass) gives brax's loss, metrics and gradients on the same minibatch of rollout
    data, runs fewer convolutions, and one epoch trains to the same parameters up to
    float32 rounding."""
    from actionbench.plugins.training.ppo import PPOTrainer

    def trainer_for(f):
        cfg = toy_ppo_cfg(num_evals=2, encoder_fusion=f)
        return PPOTrainer(TexturedToyEnv(cfg.num_envs), None, cfg)

    plain, fused = trainer_for("none"), trainer_for(fusion)
    state = plain.init(seed=1)
    env_state = plain.reset_envs(state.key_envs)
    _, data, _ = jax.jit(plain._rollout)(state.core, env_state, jax.random.PRNGKey(3))
    data = jax.tree_util.tree_map(lambda x: x[: plain.cfg.batch_size], data)  # one minibatch
    args = (state.core.params, state.core.normalizer_params, data, jax.random.PRNGKey(4))
    (la, ma), ga = jax.value_and_grad(fused.loss_fn, has_aux=True)(*args)
    (lb, mb), gb = jax.value_and_grad(plain.loss_fn, has_aux=True)(*args)
    np.testing.assert_allclose(float(la), float(lb), rtol=1e-5, atol=1e-6)
    for k in mb:
        np.testing.assert_allclose(np.asarray(ma[k]), np.asarray(mb[k]), rtol=1e-4, atol=1e-6, err_msg=k)
    assert_grads_match(ga, gb, 1e-4, every_param_moves=False)

    def n_convs(tr):
        jaxpr = jax.make_jaxpr(lambda *a: tr.loss_fn(*a)[0])(*args).jaxpr
        return sum(e.primitive.name == "conv_general_dilated" for e in _jaxpr_eqns(jaxpr))

    assert (n_convs(plain), n_convs(fused)) == (9, 6)  # policy + value + bootstrap value; fused + bootstrap
    a, _ = plain.run_epoch(plain.init(seed=1))
    b, _ = fused.run_epoch(fused.init(seed=1))
    for x, y in zip(jax.tree_util.tree_leaves(a.core.params), jax.tree_util.tree_leaves(b.core.params)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-3, atol=1e-5)


def test_pixel_shift_gather_trains_bit_identical_to_brax_shift():
    """``ppo.pixel_shift`` is wired into the SGD step and changes nothing but speed: one
    epoch with the default gather gives exactly the parameters of one with brax's shift on
    CPU, and the shift does act (without it the parameters differ)."""
    from actionbench.plugins.training.ppo import PPOTrainer

    def params(**kw):
        cfg = toy_ppo_cfg(num_evals=2, **kw)
        trainer = PPOTrainer(TexturedToyEnv(cfg.num_envs), None, cfg)
        state, _ = trainer.run_epoch(trainer.init(seed=1))
        return [np.asarray(x) for x in jax.tree_util.tree_leaves(jax.device_get(state.core.params))]

    brax, gather, unshifted = params(pixel_shift="brax"), params(), params(augment_pixels=False)
    for a, b in zip(brax, gather):
        if jax.default_backend() == "cpu":
            np.testing.assert_array_equal(a, b)
        else:
            np.testing.assert_allclose(a, b, rtol=2e-4, atol=2e-5)
    assert any(not np.array_equal(a, c) for a, c in zip(brax, unshifted))


def test_hashes_are_stable_across_added_fields():
    """A run recorded before ``ppo.conv_dtype`` (or ``ppo.encoder_fusion``) existed keeps its
    training hash (so it would resume) and its config hash; setting the new field away from its
    default changes both."""
    import json

    from actionbench.core.config import config_hash, validate_dict
    from actionbench.plugins.training.run import training_hash

    root = Path(__file__).resolve().parents[1] / "docs" / "runs" / "superseded" / "stale-mass-dr-2026-12-13" / "fig-push-sim" / "train" / "joint_velocity" / "seed0"
    m = json.loads((root / "manifest.json").read_text())
    assert "conv_dtype" not in m["config"]["ppo"]  # recorded before the field existed
    cfg = validate_dict(m["config"], str(root / "manifest.json"))
    assert training_hash(cfg, m["action_space"]) == m["training_hash"]
    assert config_hash(cfg) == m["config_hash"]
    bf16 = validate_dict({**m["config"], "ppo": {**m["config"]["ppo"], "conv_dtype": "bfloat16"}}, "bf16")
    assert training_hash(bf16, m["action_space"]) != m["training_hash"]
    assert config_hash(bf16) != m["config_hash"]
    # the exact rewrites (ppo.encoder_fusion, ppo.conv1_space_to_depth: the paper's function
    # up to the order of the sums) say how, not what: every choice keeps the recorded hashes
    from actionbench.plugins.training.run import _trainer_key

    for field, value in (("encoder_fusion", "none"), ("encoder_fusion", "grouped"), ("encoder_fusion", "block_diagonal"),
                         ("conv1_space_to_depth", True), ("conv1_space_to_depth", False)):
        f = validate_dict({**m["config"], "ppo": {**m["config"]["ppo"], field: value}}, f"{field}={value}")
        assert training_hash(f, m["action_space"]) == m["training_hash"], (field, value)
        assert config_hash(f) == m["config_hash"], (field, value)
        if getattr(cfg.ppo, field) != value:  # ... yet they build other functions
            assert _trainer_key(f, m["action_space"]) != _trainer_key(cfg, m["action_space"]), (field, value)
    # result-neutral fields (ppo.pixel_shift: the same images either way) never enter a hash
    assert "pixel_shift" not in m["config"]["ppo"]
    for how in ("gather", "brax"):
        other = validate_dict({**m["config"], "ppo": {**m["config"]["ppo"], "pixel_shift": how}}, how)
        assert config_hash(other) == m["config_hash"]
        assert training_hash(other, m["action_space"]) == m["training_hash"]
    # ... but the compiled-trainer cache tells them apart (they build different functions)
    a = validate_dict({**m["config"], "ppo": {**m["config"]["ppo"], "pixel_shift": "brax"}}, "brax")
    assert _trainer_key(a, m["action_space"]) != _trainer_key(cfg, m["action_space"])
    # a run recorded with brax's shift (2026-12-14, when that was the default) keeps its hashes
    rec = (Path(__file__).resolve().parents[1] / "docs" / "runs" / "superseded" / "revision1-2026-12-25" / "fig-pick-sim"
           / "train" / "ee_pose_velocity" / "seed0" / "manifest.json")
    r = json.loads(rec.read_text())
    assert r["config"]["ppo"]["pixel_shift"] == "brax"
    rcfg = validate_dict(r["config"], str(rec))
    assert rcfg.ppo.pixel_shift == "brax"
    assert config_hash(rcfg) == r["config_hash"]
    # ... and trained under the pick task's revision 0 (a guided start could only fail), so
    # its checkpoints would not resume under revision 1 (Task.revision enters the training hash)
    assert "task_revision" not in r
    assert training_hash(rcfg, r["action_space"]) != r["training_hash"]


@pytest.mark.slow
def test_export_and_inference(reference_run, tmp_path):
    from actionbench.plugins.training.checkpoints import export_policy, latest_checkpoint, load_inference_fn, read_meta
    from actionbench.plugins.training.run import get_trainer, resolve_train_config

    run = Path(reference_run["run_dir"])
    out = export_policy(run, tmp_path / "p.npz")
    assert out.stat().st_size < 1_500_000  # float16 policy (paper-size net: ~0.5 MB)
    meta = read_meta(out)
    assert meta["kind"] == "policy" and meta["dtype"] == "float16"
    cfg, _ = resolve_train_config("fig-pick-sim", NUM_ENVS, STEPS, TINY)
    trainer = get_trainer(cfg, ACTION_SPACE)
    obs_size = trainer.observation_size
    rng = np.random.default_rng(0)
    obs = {k: rng.uniform(0, 1, size=v).astype(np.float32) for k, v in obs_size.items()}
    a16 = load_inference_fn(out)(obs)
    assert a16.shape == (trainer.action_size,) and np.all(np.abs(a16) <= 1)
    # the full checkpoint (float32) and the run folder give (nearly) the same action
    a32 = load_inference_fn(latest_checkpoint(run / "checkpoints"))(obs)
    np.testing.assert_allclose(a16, a32, atol=0.05)
    np.testing.assert_array_equal(load_inference_fn(run)(obs), load_inference_fn(run / "policy.npz")(obs))
    # deterministic policy: same obs -> same action; stochastic differs between calls
    fn = load_inference_fn(out)
    np.testing.assert_array_equal(fn(obs), fn(obs))
    sfn = load_inference_fn(out, deterministic=False)
    assert not np.array_equal(sfn(obs), sfn(obs))
    with pytest.raises(ValueError):
        fn({"_prop": obs["_prop"]})
    # the CheckpointPolicy plugin loads it
    from actionbench.plugins.policies.checkpoint import CheckpointParams, CheckpointPolicy

    pol = CheckpointPolicy(CheckpointParams(path=str(out)), task=None, action_space=None)
    np.testing.assert_array_equal(pol.act(obs, {}), a16)
    # a batch of observations in one call gives each observation's own action
    obs2 = {k: rng.uniform(0, 1, size=v).astype(np.float32) for k, v in obs_size.items()}
    both = pol.act_batch({k: np.stack([obs[k], obs2[k]]) for k in obs})
    assert both.shape == (2, trainer.action_size)
    np.testing.assert_allclose(both, np.stack([a16, fn(obs2)]), atol=1e-5)
    with pytest.raises(ValueError, match="expects"):
        fn.batch(obs)  # unbatched


@pytest.mark.slow
def test_time_limit_then_sigkill_then_resume_is_bit_identical(reference_run, tmp_path):
    """One run stopped twice, then finished, ends exactly as the uninterrupted reference run.

    ``--time-limit`` first: with the deadline already passed, a run's first epoch still runs
    (nothing to estimate the next by) and the next one does not start: the run stops
    checkpointed and not DONE; with an epoch estimate it stops before its first epoch;
    ``train_command`` does not start a run after the deadline. Then the same command in a
    process of its own resumes and is killed with SIGKILL after its next checkpoint; run again
    without a limit it resumes from the newest checkpoint and finishes with the reference run's
    parameters and metrics, its manifest naming the three segments."""
    from actionbench.core.errors import ConfigError
    from actionbench.plugins.training.checkpoints import checkpoint_epoch, checkpoint_name, latest_checkpoint, read_npz
    from actionbench.plugins.training.run import resolve_train_config, run_training, train_command

    out = tmp_path / "stopped"
    run = out / "fig-pick-sim" / "train" / ACTION_SPACE / "seed0"
    with pytest.raises(ConfigError, match="--time-limit"):
        train_command("fig-pick-sim", ACTION_SPACE, [0], out, NUM_ENVS, STEPS, TINY, time_limit_s=0)
    cfg, _ = resolve_train_config("fig-pick-sim", NUM_ENVS, STEPS, TINY)
    r0 = run_training(cfg, ACTION_SPACE, 0, out, progress=False, deadline=time.perf_counter())
    assert r0["stopped"] == "time_limit" and not r0["done"] and r0["epoch"] == 1 and r0["last_epoch_s"] > 0
    assert not (run / "DONE").exists() and latest_checkpoint(run / "checkpoints").name.startswith("ckpt_0001_")
    assert len(_read_rows(run / "metrics.csv")) == 2  # initial eval + the one epoch
    again = run_training(cfg, ACTION_SPACE, 0, out, progress=False, deadline=time.perf_counter(), epoch_estimate_s=1.0)
    assert again["stopped"] == "time_limit" and again["epoch"] == 1 and len(_read_rows(run / "metrics.csv")) == 2
    (r1,) = train_command("fig-pick-sim", ACTION_SPACE, [1], out, NUM_ENVS, STEPS, TINY, time_limit_s=1e-9)
    assert r1.get("not_started") and not Path(r1["run_dir"]).exists()

    env = dict(os.environ, ACTIONBENCH_JAX_CACHE=CACHE, JAX_PLATFORMS="cpu")
    log = open(tmp_path / "killed.log", "wb")  # a file, not a pipe: a full pipe would stall the child
    proc = subprocess.Popen([sys.executable, "-m", "actionbench.core.cli", *_cli_args(out)], env=env,
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.time() + 400
        while time.time() < deadline and proc.poll() is None:
            if (run / "checkpoints" / checkpoint_name(2, EVAL_ROW_STEPS[2])).exists():
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the training process ended before it could be killed: " + (tmp_path / "killed.log").read_text()[-2000:]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        log.close()
    assert proc.returncode == -signal.SIGKILL
    assert not (run / "DONE").exists()
    killed_at = latest_checkpoint(run / "checkpoints")
    assert killed_at is not None and checkpoint_epoch(killed_at) == 2

    r = _train_in_process(out)  # the same command again, no limit: resumes and finishes
    assert r["resumed_from"] == killed_at.name and r["done"] and (run / "DONE").exists()
    a, _ = read_npz(latest_checkpoint(Path(reference_run["run_dir"]) / "checkpoints"))
    b, meta = read_npz(latest_checkpoint(run / "checkpoints"))
    # the manifest and the checkpoint name every process, each from the env step it began at
    segments = json.loads((run / "manifest.json").read_text())["segments"]
    assert [s["from_env_step"] for s in segments] == [0, EVAL_ROW_STEPS[1], EVAL_ROW_STEPS[2]] and meta["segments"] == segments
    assert all(s["card"] == r["card"] for s in segments)
    assert sorted(a) == sorted(b)
    diff = [k for k in a if not np.array_equal(a[k], b[k])]
    assert not diff, f"{len(diff)} leaves differ, e.g. {diff[:3]}"
    ra = _read_rows(Path(reference_run["run_dir"]) / "metrics.csv")
    rb = _read_rows(run / "metrics.csv")
    assert len(ra) == len(rb) == 4
    for x, y in zip(ra, rb):
        for col in ("step", "eval/episode_reward", "eval/episode_success", "training/total_loss", "train/reward_per_step"):
            assert x.get(col) == y.get(col), col


@pytest.mark.slow
def test_a_resumed_run_traces_its_programs_in_a_fresh_runs_order(reference_run, tmp_path, monkeypatch):
    """MJX-Warp numbers its FFI calls in the order a process traces them, and the number is
    part of each program's persistent-cache key (``PPOTrainer.trace_evaluation``): a resumed
    process traces the evaluation before the env reset and the training step, as a fresh run
    does with its step-0 evaluation, so that it loads what the fresh run compiled."""
    from actionbench.plugins.training.run import get_trainer, resolve_train_config, run_training

    cfg, _ = resolve_train_config("fig-pick-sim", NUM_ENVS, STEPS, TINY)
    trainer = get_trainer(cfg, ACTION_SPACE, [0])  # the reference run's, compiled
    used = []

    class Recorder:
        def __init__(self, name, fn):
            self.name, self.fn = name, fn

        def __call__(self, *args, **kwargs):
            used.append(self.name)
            return self.fn(*args, **kwargs)

        def trace(self, *args, **kwargs):
            used.append(self.name)
            return self.fn.trace(*args, **kwargs)

    for name in ("_eval", "_reset", "_train_step"):
        monkeypatch.setattr(trainer, name, Recorder(name, getattr(trainer, name)))
    out = tmp_path / "order"
    first = run_training(cfg, ACTION_SPACE, 0, out, progress=False, stop_after_epochs=1)
    fresh, used[:] = list(used), []
    again = run_training(cfg, ACTION_SPACE, 0, out, progress=False, stop_after_epochs=1)
    assert not first["resumed_from"] and again["resumed_from"], (first, again)
    in_order = ["_eval", "_reset", "_train_step"]
    assert list(dict.fromkeys(fresh)) == list(dict.fromkeys(used)) == in_order, (fresh, used)


@pytest.mark.slow
def test_batched_seeds_real_env_match_single_runs_and_resume(reference_run, tmp_path):
    """Batched seeds on the MJX env (seeds 0 and 1, 8 worlds), each seed in its own
    randomized worlds: two epochs in one process leave seed 0 bit for bit at the reference
    single-seed run's epoch-2 state. Killed there with seed 1's newest checkpoint lost (a
    kill between the seeds' checkpoint writes), ``actionbench train --batch-seeds 2``
    resumes both from the epoch they share and seed 0 ends bit for bit as the reference
    run; each seed gets its own DONE, policy and manifest."""
    from actionbench.core.cli import main
    from actionbench.plugins.randomizers.model_dr import dr_key, randomized_fields
    from actionbench.plugins.training.checkpoints import checkpoint_epoch, latest_checkpoint, list_checkpoints, read_npz
    from actionbench.plugins.training.run import get_trainer, resolve_train_config, run_training_seeds

    import json

    from click.testing import CliRunner

    ref = {checkpoint_epoch(p): p for p in list_checkpoints(Path(reference_run["run_dir"]) / "checkpoints")}
    want_rows = _read_rows(Path(reference_run["run_dir"]) / "metrics.csv")
    out = tmp_path / "batched"

    def run_dir(s):
        return out / "fig-pick-sim" / "train" / ACTION_SPACE / f"seed{s}"

    def same_params(ckpt, want_ckpt):
        want, _ = read_npz(want_ckpt)
        got, _ = read_npz(ckpt)
        diff = [k for k in want if not np.array_equal(want[k], got[k])]
        assert sorted(got) == sorted(want) and not diff, f"{len(diff)} leaves differ, e.g. {diff[:3]}"

    cfg, _ = resolve_train_config("fig-pick-sim", NUM_ENVS, STEPS, TINY)
    first = run_training_seeds(cfg, ACTION_SPACE, [0, 1], out, progress=False, stop_after_epochs=2)
    assert [r["epoch"] for r in first] == [2, 2] and not any(r["done"] for r in first)
    assert first[0]["seed_batch"] == [0, 1]
    same_params(latest_checkpoint(run_dir(0) / "checkpoints"), ref[2])
    trainer = get_trainer(cfg, ACTION_SPACE, [0, 1])
    env = trainer.env.unwrapped
    assert trainer.num_seeds == 2 and env.num_worlds == 2 * NUM_ENVS
    for i, s in enumerate((0, 1)):  # each block of worlds is that seed's own draw
        own = randomized_fields(env._mj, env._base_mx, env.spec.randomizers, dr_key(s), NUM_ENVS)
        for k, v in own.items():
            np.testing.assert_array_equal(np.asarray(env.model_fields[k])[i * NUM_ENVS:(i + 1) * NUM_ENVS], np.asarray(v))
    lost = latest_checkpoint(run_dir(1) / "checkpoints")
    assert checkpoint_epoch(lost) == 2
    lost.unlink()

    res = CliRunner().invoke(main, _cli_args(out) + ["--seed", "1", "--batch-seeds", "2"])
    assert res.exit_code == 0, res.output
    assert "seed0:" in res.output and "seed1:" in res.output
    same_params(latest_checkpoint(run_dir(0) / "checkpoints"), ref[3])
    for x, y in zip(want_rows, _read_rows(run_dir(0) / "metrics.csv"), strict=True):
        for col in ("step", "eval/episode_reward", "eval/episode_success", "training/total_loss"):
            assert x.get(col) == y.get(col), col
    for s in (0, 1):
        man = json.loads((run_dir(s) / "manifest.json").read_text())
        assert (run_dir(s) / "DONE").is_file() and (run_dir(s) / "policy.npz").is_file()
        assert man["seed_batch"] == [0, 1] and man["seed"] == s and man["status"] == "done"
        assert man["resumed_from"].startswith("ckpt_0001_"), man["resumed_from"]  # the epoch both still held
        # each process that trained it: its seeds and the run's wall time when it began
        assert [seg["seed_batch"] for seg in man["segments"]] == [[0, 1], [0, 1]]
        assert man["segments"][0]["from_wall_s"] == 0.0 < man["segments"][1]["from_wall_s"] <= man["wall_time_s"]
        assert man["segments"][0]["started"] < man["segments"][1]["started"] <= man["created"]  # UTC ISO times
    a, _ = read_npz(latest_checkpoint(run_dir(1) / "checkpoints"))
    want, _ = read_npz(ref[3])
    assert any(not np.array_equal(a[k], want[k]) for k in want)  # seed 1 is a run of its own
    assert len(list_checkpoints(run_dir(0) / "checkpoints")) == 2


def test_a_run_keeps_the_seed_batch_it_trained_in(tmp_path):
    """The manifest's ``seed_batch`` is the batch of the segment that trained the most env steps
    (a run resumed for its final evaluation alone, with other seeds, keeps its batch); a
    checkpoint's segment from before segments kept their batch takes the run manifest's."""
    import json

    from actionbench.plugins.training.run import _manifest_seed_batch, training_seed_batch

    trained = {"from_env_step": 0, "seed_batch": [0, 1, 2]}
    assert training_seed_batch([trained, {"from_env_step": 100, "seed_batch": [1, 2]}], 100) == [0, 1, 2]
    assert training_seed_batch([trained, {"from_env_step": 30, "seed_batch": [1, 2]}], 100) == [1, 2]
    assert training_seed_batch([trained, {"from_env_step": 50, "seed_batch": [1, 2]}], 100) == [0, 1, 2]  # equal: the earlier
    assert training_seed_batch([{"from_env_step": 0}], 100) == []
    assert _manifest_seed_batch(tmp_path, 4) == [4]  # no manifest
    (tmp_path / "manifest.json").write_text(json.dumps({"seed_batch": [3, 4]}))
    assert _manifest_seed_batch(tmp_path, 4) == [3, 4]


def test_train_config_overrides():
    from actionbench.core.errors import ConfigError
    from actionbench.plugins.training.run import resolve_train_config

    cfg, _ = resolve_train_config("fig-pick-sim", 8, 1000, ["ppo.learning_rate=3e-4"])
    assert (cfg.ppo.num_envs, cfg.ppo.num_eval_envs, cfg.ppo.num_timesteps, cfg.ppo.learning_rate) == (8, 8, 1000, 3e-4)
    cfg, _ = resolve_train_config("fig-pick-sim", 8, None, ["ppo.num_eval_envs=16"])
    assert cfg.ppo.num_eval_envs == 16
    with pytest.raises(ConfigError, match="valid:"):
        resolve_train_config("fig-pick-sim", None, None, ["ppo.learning_rat=1"])


@pytest.mark.gpu
def test_gpu_device_kind():
    if jax.default_backend() != "gpu":
        pytest.skip("needs a CUDA device")
    from actionbench.plugins.training.run import card_name

    assert card_name()
