"""PPO with brax's vision networks, as an epoch loop that resumes bit-exactly.

brax's ``ppo.train`` restores network params from a checkpoint but not the optimizer
state, the env-step counter or the PRNG streams, so a restarted run diverges. This
module rebuilds brax 0.14.2's training loop (``brax/training/agents/ppo/train.py``)
from brax's own pieces, without copying brax files:

- networks: ``networks_vision.make_ppo_networks_vision`` (NatureCNN encoders, one for
  the policy and one for the value function, ``normalise_channels=True``, MLPs from
  ``ppo.policy_hidden`` / ``ppo.value_hidden``, ReLU, ``policy_obs_key = value_obs_key =
  "_prop"``, tanh-squashed Gaussian);
- loss: ``losses.compute_ppo_loss`` (GAE, clipped surrogate, value and entropy terms;
  with ``ppo.encoder_fusion`` fed by one fused pass of both encoders, :func:`fused_encoder_loss`);
- update: ``gradients.gradient_update_fn`` with ``optax.chain(clip_by_global_norm,
  adam)`` (brax's ``max_grad_norm`` semantics);
- rollouts: ``acting.actor_step`` scanned as ``acting.generate_unroll`` does, keeping
  ``next_observation`` for each unroll's last step only (:func:`unroll_keeping_last_next_obs`);
  observation statistics:
  ``acme.running_statistics`` over ``_prop`` only (pixels are removed before the update,
  as brax's ``_remove_pixels`` does);
- pixel augmentation: brax's ``_random_translate_pixels`` (edge pad 4 px, one shift per
  sequence, the same over the unroll, drawn per SGD pass), computed as one gather by
  default (:func:`shift_pixels_gather`, the same images).

The control flow and every PRNG split mirror brax's ``train``: the same key derivation
from the seed (``global_key`` for the networks, ``local_key -> key_env, eval_key``),
``training_step`` = ``batch_size * num_minibatches // num_envs`` unrolls of
``unroll_length`` steps, a normalizer update, then ``num_updates_per_batch`` SGD passes
over ``num_minibatches`` shuffled minibatches; ``num_training_steps_per_epoch =
ceil(num_timesteps / ((num_evals - 1) * batch_size * unroll_length * num_minibatches))``;
envs are reset at every epoch boundary from a key advanced per epoch (brax's
``num_resets_per_eval = 1``). Because the env state at an epoch boundary is a pure
function of that key, :class:`TrainState` (params, optimizer state, normalizer, env
steps, keys, epoch) is everything a restart needs.

Differences from ``ppo.train`` (documented, deliberate): the environment is natively
batched (its ``reset``/``step`` take ``(N, ...)`` arrays, so nothing is ``vmap``-ed),
each jitted call runs one training step (the loop over an epoch is in Python, for a
progress bar), and evaluation is :meth:`PPOTrainer.evaluate` (deterministic policy, one
episode per eval env over ``ppo.eval_episode_steps`` steps, counting each env's first
episode only, like brax's ``EvalWrapper``), because the env resets finished worlds
itself and brax's ``EvalWrapper`` would read the reset step counter.

Data parallel: with ``num_devices > 1`` the env batch is split over local devices
(each device's env holds ``num_envs / num_devices`` worlds), the training step is
``jax.pmap``-ed, gradients and normalizer statistics are ``pmean``-ed over the device
axis (brax's ``pmap_axis_name``), and the state is replicated with brax's
``pmap.bcast_local_devices`` (which goes through the ``device_put_replicated`` shim).
With one device the step is a plain ``jax.jit`` and no collective runs.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, Callable, Mapping, Optional

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import encoders
from .brax_compat import ensure_brax_compat
from .rollout import first_episode_unroll

ensure_brax_compat()

from brax.envs.base import Wrapper  # noqa: E402
from brax.training import acting, gradients, pmap, types  # noqa: E402
from brax.training.acme import running_statistics, specs  # noqa: E402
from brax.training.agents.ppo import losses as ppo_losses  # noqa: E402
from brax.training.agents.ppo import networks as ppo_networks  # noqa: E402
from brax.training.agents.ppo import networks_vision  # noqa: E402
from brax.training.agents.ppo.train import TrainingState  # noqa: E402

try:  # brax 0.14.2 private helpers; the fallbacks below are line-for-line equivalents
    from brax.training.agents.ppo.train import _random_translate_pixels as _brax_translate
except ImportError:  # pragma: no cover - other brax versions
    _brax_translate = None
try:
    from brax.training.agents.ppo.train import _remove_pixels
except ImportError:  # pragma: no cover

    def _remove_pixels(obs):
        if not isinstance(obs, Mapping):
            return obs
        return {k: v for k, v in obs.items() if not k.startswith("pixels/")}


AXIS = "i"  # brax's _PMAP_AXIS_NAME
STEP_METRICS = "step_metrics"
PIXEL_SHIFT = 4
PROP_KEY = "_prop"


def random_translate_pixels(obs, key):
    """Random shift of every ``pixels/*`` view of ``B x T x H x W x C`` observations.

    brax's ``_random_translate_pixels`` when available; otherwise the same thing,
    bit for bit: :func:`shift_pixels_gather` (edge pad by 4 px, crop back at a random
    offset in [0, 8]^2, one offset per sequence and view, the same over the T axis).
    """
    if _brax_translate is not None:
        return _brax_translate(obs, key)
    return shift_pixels_gather(obs, key)  # pragma: no cover - other brax versions


def shift_pixels_gather(obs, key):
    """:func:`random_translate_pixels` computed without materialising the padded images:
    the same offsets from the same keys (one per sequence and view, in the sorted view
    order brax's ``vmap`` over the observation dict sees), then one gather per view
    that reads ``img[clip(y + oy - 4), clip(x + ox - 4)]``, which is what edge padding by
    4 px and cropping at ``(oy, ox)`` returns. Bit-identical to brax's
    (``tests/test_training.py``); ``benchmarks/encoder_variants.py`` and the breakdown's
    ``learn_brax`` phase time both. The trainer's default (``ppo.pixel_shift=gather``): on
    an H100 it takes the shift's cost inside a training step from 6.9-7.9 ms to ~0-1 ms
    (breakdown, 2026-12-14); ``ppo.pixel_shift=brax`` calls brax's."""
    views = sorted(k for k in obs if k.startswith("pixels/"))
    b = next(iter(obs.values())).shape[0]

    def offsets(k):
        out = []
        for _ in views:
            k, ks = jax.random.split(k)
            out.append(jax.random.randint(ks, (2,), 0, 2 * PIXEL_SHIFT + 1))
        return jnp.stack(out)

    off = jax.vmap(offsets)(jax.random.split(key, b))  # B x views x 2
    out = dict(obs)
    for i, name in enumerate(views):
        img = obs[name]  # B x T x H x W x C
        h, w = img.shape[-3], img.shape[-2]
        rows = jnp.clip(jnp.arange(h)[None] + off[:, i, :1] - PIXEL_SHIFT, 0, h - 1)  # B x H
        cols = jnp.clip(jnp.arange(w)[None] + off[:, i, 1:] - PIXEL_SHIFT, 0, w - 1)  # B x W
        bi = jnp.arange(b)[:, None, None]
        # advanced indices on axes 0, 2, 3 (separated by the T slice) go first: B x H x W x T x C
        out[name] = jnp.moveaxis(img[bi, :, rows[:, :, None], cols[:, None, :]], 3, 1)
    return out


def split_seed_keys(keys):
    """``jax.random.split(key)`` of each seed's key, for a stack of keys ``(S, 2)``:
    ``(first, second)``, each ``(S, 2)``, seed ``i``'s pair the one its own run would draw."""
    ks = jax.vmap(jax.random.split)(keys)
    return ks[:, 0], ks[:, 1]


def unroll_keeping_last_next_obs(env, env_state, policy, key, unroll_length, extra_fields=(), split=jax.random.split):
    """brax's ``acting.generate_unroll`` (the same keys, actions and transitions), except
    that ``next_observation`` is stored for the unroll's last step only, as a time axis of
    length 1: ``next_observation[t]`` is ``observation[t + 1]`` up to the last step, and the
    loss reads it only there (the bootstrap value). Storing every step's next images as
    well was a second copy of all pixels written during the rollout, transposed after it,
    and shuffled and shifted by every SGD pass. The training result is the same: the pixel
    shift is one offset per sequence, drawn from the same key, so the kept step is shifted
    as it was in the full sequence (``tests/test_training.py`` checks this unroll against
    brax's, and the trainer against brax's ``ppo.train``). ``split``: how the key is split
    per step (:func:`split_seed_keys` for a stack of batched seeds' keys)."""

    def f(carry, unused_t):
        state, current_key = carry
        current_key, next_key = split(current_key)
        nstate, tr = acting.actor_step(env, state, policy, current_key, extra_fields=extra_fields)
        return (nstate, next_key), tr._replace(next_observation=())

    (final_state, _), data = jax.lax.scan(f, (env_state, key), (), length=unroll_length)
    return final_state, data._replace(next_observation=jax.tree_util.tree_map(lambda x: x[None], final_state.obs))


def strip_weak_type(tree):
    """Give every leaf a concrete dtype (brax's ``_strip_weak_type``): a restored
    checkpoint then has exactly the avals of a fresh state and reuses the compiled step."""

    def f(leaf):
        leaf = jnp.asarray(leaf)
        return jnp.astype(leaf, leaf.dtype)

    return jax.tree_util.tree_map(f, tree)


class StepMetricsInInfo(Wrapper):
    """Copies each step's ``metrics`` into ``info`` so ``generate_unroll`` can collect them."""

    def reset(self, rng, **kwargs):
        s = self.env.reset(rng, **kwargs)
        return s.replace(info={**s.info, STEP_METRICS: dict(s.metrics)})

    def step(self, state, action):
        info = {k: v for k, v in state.info.items() if k != STEP_METRICS}
        s = self.env.step(state.replace(info=info), action)
        return s.replace(info={**s.info, STEP_METRICS: dict(s.metrics)})


def seed_keys(seed: int):
    """(global_key, local_key, key_env, eval_key) of a seed, derived as brax ``ppo.train``
    derives them (single process); ``eval_key`` seeds every evaluation of the seed's run."""
    global_key, local_key = jax.random.split(jax.random.PRNGKey(seed))
    local_key = jax.random.fold_in(local_key, jax.process_index())
    local_key, key_env, eval_key = jax.random.split(local_key, 3)
    return global_key, local_key, key_env, eval_key


# -- networks -------------------------------------------------------------------------


def network_config(observation_size: Mapping[str, tuple], action_size: int, ppo_cfg) -> dict:
    """JSON-able description that :func:`make_networks` rebuilds the networks from."""
    return {
        "factory": "brax.training.agents.ppo.networks_vision.make_ppo_networks_vision",
        "observation_size": {k: [int(x) for x in v] for k, v in observation_size.items()},
        "action_size": int(action_size),
        "policy_hidden_layer_sizes": [int(x) for x in ppo_cfg.policy_hidden],
        "value_hidden_layer_sizes": [int(x) for x in ppo_cfg.value_hidden],
        "activation": "relu",
        "normalise_channels": True,
        "policy_obs_key": PROP_KEY,
        "value_obs_key": PROP_KEY,
        "normalize_observations": bool(ppo_cfg.normalize_observations),
        "conv_dtype": str(getattr(ppo_cfg, "conv_dtype", "float32")),
        "conv1_space_to_depth": bool(getattr(ppo_cfg, "conv1_space_to_depth", False)),
    }


def make_networks(netcfg: Mapping[str, Any]):
    from flax import linen

    normalize = running_statistics.normalize if netcfg.get("normalize_observations", True) else (lambda x, y: x)
    act = {"relu": linen.relu, "swish": linen.swish, "tanh": linen.tanh}[netcfg.get("activation", "relu")]
    nets = networks_vision.make_ppo_networks_vision(
        observation_size={k: tuple(v) for k, v in netcfg["observation_size"].items()},
        action_size=int(netcfg["action_size"]),
        preprocess_observations_fn=normalize,
        policy_hidden_layer_sizes=tuple(netcfg["policy_hidden_layer_sizes"]),
        value_hidden_layer_sizes=tuple(netcfg["value_hidden_layer_sizes"]),
        activation=act,
        normalise_channels=bool(netcfg.get("normalise_channels", True)),
        policy_obs_key=netcfg.get("policy_obs_key", PROP_KEY),
        value_obs_key=netcfg.get("value_obs_key", PROP_KEY),
    )
    dtype = netcfg.get("conv_dtype", "float32")
    if dtype not in ("float32", "bfloat16"):
        raise ValueError(f"network conv_dtype must be 'float32' or 'bfloat16', got {dtype!r}")
    for wanted, wrap in ((dtype == "bfloat16", encoders.bf16_convs),
                         (bool(netcfg.get("conv1_space_to_depth", False)), encoders.space_to_depth_first_conv)):
        if wanted:
            nets = nets.replace(policy_network=wrap(nets.policy_network), value_network=wrap(nets.value_network))
    return nets


def fused_encoder_loss(loss_fn, ppo_network, both):
    """brax's ``compute_ppo_loss`` (``loss_fn``, its other arguments bound except
    ``ppo_network``) with the policy logits and value baseline of the minibatch computed
    in one fused pass, ``both(normalizer, policy_params, value_params, obs)``
    (:func:`encoders.fused_policy_value`).

    brax's loss asks its networks for ``policy(obs)``, ``value(obs)`` and
    ``value(terminal_obs)``, where ``obs`` is the minibatch's ``[T, B]`` observations after
    its own time-major swap. Here both outputs come from ``both`` on the same swap of the
    same data, and the networks handed to brax return them: the policy for the ``[T, B]``
    observation, the value likewise, while the bootstrap ``value(terminal_obs)`` (``[B]``,
    one step) goes to the real value network. A call of any other shape raises at trace
    time, so a brax whose loss asked for something else would fail loudly, not train on
    stale outputs. Gradients flow through ``both`` as through brax's networks."""

    def loss(params, normalizer_params, data, rng):
        obs = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), data.observation)  # brax's swap
        logits, baseline = both(normalizer_params, params.policy, params.value, obs)
        lead = jax.tree_util.tree_leaves(obs)[0].shape[:2]

        def leading(o):
            return jax.tree_util.tree_leaves(o)[0].shape[:2]

        def policy_apply(norm, p, o):
            if leading(o) != lead:
                raise RuntimeError(f"fused encoders: brax's loss asked the policy for observations {leading(o)}, expected {lead}")
            return logits

        def value_apply(norm, p, o):
            first = jax.tree_util.tree_leaves(o)[0]
            if first.ndim == jax.tree_util.tree_leaves(obs)[0].ndim and leading(o) == lead:
                return baseline
            if first.shape[:1] != lead[1:]:
                raise RuntimeError(f"fused encoders: brax's loss asked the value for observations {first.shape}, "
                                   f"expected {lead} or {lead[1:]} (the bootstrap)")
            return ppo_network.value_network.apply(norm, p, o)

        nets = ppo_network.replace(policy_network=dataclasses.replace(ppo_network.policy_network, apply=policy_apply),
                                   value_network=dataclasses.replace(ppo_network.value_network, apply=value_apply))
        return loss_fn(params, normalizer_params, data, rng, ppo_network=nets)

    return loss


def normalizer_template(observation_size: Mapping[str, tuple]):
    obs_spec = {k: specs.Array(tuple(v)[-1:], jnp.dtype("float32")) for k, v in observation_size.items()}
    return running_statistics.init_state(_remove_pixels(obs_spec))


# -- state ----------------------------------------------------------------------------


@flax.struct.dataclass
class TrainState:
    """Everything a restart needs (host or single-device arrays, never replicated)."""

    core: TrainingState  # brax's: optimizer_state, params, normalizer_params, env_steps
    local_key: jax.Array  # (2,) epoch key stream (brax's local_key)
    key_envs: jax.Array  # (devices, envs per device, 2): keys of the next epoch's env reset
    eval_key: jax.Array  # (2,) held-out stream for evaluations
    epoch: jax.Array  # () int32, completed training epochs

    @property
    def env_steps(self) -> int:
        return int(self.core.env_steps)


# -- trainer --------------------------------------------------------------------------


class PPOTrainer:
    """Compiled PPO pieces for one env pair and one config; seeds are runtime inputs.

    ``env``: training env with ``num_envs / num_devices`` worlds; ``eval_env``: the
    evaluation env with ``num_eval_envs`` worlds (None: no evaluation). Both follow
    brax's ``Env`` protocol on batched arrays.

    ``num_seeds > 1`` trains that many seeds in one process (batched seeds): ``env`` then
    holds ``num_seeds * num_envs`` worlds, seed ``i``'s the ``i``-th block of ``num_envs``,
    and every step all the worlds step together, which is where the time goes to at 1024
    worlds. The state is the seeds' :class:`TrainState` stacked on a leading axis; each
    seed's policy acts on its own block and each seed learns from its own transitions with
    ``lax.map`` (one seed after another inside the compiled step, each through the very
    program a single seed runs), so every seed follows the run it would have alone:
    the same keys, worlds, transitions and updates (``tests/test_training.py`` checks the
    parameters against single-seed runs). One device only.
    """

    def __init__(self, env, eval_env, ppo_cfg, *, num_devices: Optional[int] = None, num_seeds: int = 1):
        ensure_brax_compat()
        c = ppo_cfg
        self.cfg = c
        self.num_devices = int(num_devices or c.num_devices)
        if self.num_devices > jax.local_device_count():
            raise ValueError(f"ppo.num_devices={self.num_devices} but only {jax.local_device_count()} local devices")
        if c.num_envs % self.num_devices:
            raise ValueError(f"num_envs {c.num_envs} must divide over {self.num_devices} devices")
        if (c.batch_size * c.num_minibatches) % c.num_envs:
            raise ValueError("batch_size * num_minibatches must be a multiple of num_envs")
        self.num_seeds = int(num_seeds)
        if self.num_seeds < 1:
            raise ValueError(f"num_seeds={num_seeds}: must be at least 1")
        if self.num_seeds > 1 and self.num_devices > 1:
            raise ValueError(f"batched seeds (num_seeds={self.num_seeds}) run on one device, not ppo.num_devices={self.num_devices}")
        self.envs_per_device = c.num_envs // self.num_devices
        nw = getattr(env, "num_worlds", None)
        if nw is not None and nw != self.envs_per_device * self.num_seeds:
            want = "num_envs / num_devices" if self.num_seeds == 1 else f"num_envs * {self.num_seeds} seeds"
            raise ValueError(f"training env has {nw} worlds, expected {want} = {self.envs_per_device * self.num_seeds}")
        if eval_env is not None:
            nw = getattr(eval_env, "num_worlds", None)
            if nw is not None and nw != c.num_eval_envs:
                raise ValueError(f"eval env has {nw} worlds, expected ppo.num_eval_envs = {c.num_eval_envs}")
        self.env = StepMetricsInInfo(env)
        self.eval_env = eval_env
        self.observation_size = {k: tuple(v) for k, v in env.observation_size.items()}
        self.action_size = int(env.action_size)
        self.netcfg = network_config(self.observation_size, self.action_size, c)
        self.ppo_network = make_networks(self.netcfg)
        self.make_policy = ppo_networks.make_inference_fn(self.ppo_network)

        self.env_step_per_training_step = c.batch_size * c.unroll_length * c.num_minibatches
        self.num_evals_after_init = max(c.num_evals - 1, 1)
        self.steps_per_epoch = int(np.ceil(c.num_timesteps / (self.num_evals_after_init * self.env_step_per_training_step)))
        self.num_epochs = self.num_evals_after_init
        self.total_env_steps = self.num_epochs * self.steps_per_epoch * self.env_step_per_training_step
        self.unrolls_per_step = c.batch_size * c.num_minibatches // c.num_envs

        self.optimizer = optax.chain(optax.clip_by_global_norm(c.max_grad_norm), optax.adam(learning_rate=c.learning_rate))
        loss_fn = functools.partial(
            ppo_losses.compute_ppo_loss,
            ppo_network=self.ppo_network,
            entropy_cost=c.entropy_cost,
            discounting=c.discounting,
            reward_scaling=c.reward_scaling,
            gae_lambda=c.gae_lambda,
            clipping_epsilon=c.clipping_epsilon,
            normalize_advantage=getattr(c, "normalize_advantage", True),
            vf_coefficient=getattr(c, "vf_loss_coefficient", 0.5),
            clipping_epsilon_value=None,
        )
        fusion = getattr(c, "encoder_fusion", "none")
        if fusion != "none":
            loss_fn = fused_encoder_loss(loss_fn, self.ppo_network, encoders.fused_policy_value(self.netcfg, fusion))
        self.axis = AXIS if self.num_devices > 1 else None
        self.loss_fn = loss_fn  # brax's loss with this config's arguments (tests compare the fused and plain ones)
        self._update = gradients.gradient_update_fn(loss_fn, self.optimizer, pmap_axis_name=self.axis, has_aux=True)

        if self.num_devices > 1:
            self._train_step = jax.pmap(self._training_step, axis_name=AXIS, donate_argnums=(1,))
            self._reset = jax.pmap(self._env_reset, axis_name=AXIS, in_axes=(0, None))
        else:
            step = self._training_step if self.num_seeds == 1 else self._training_step_seeds
            self._train_step = jax.jit(step, donate_argnums=(1,))
            self._reset = jax.jit(self._env_reset)
        self._eval = jax.jit(self._eval_unroll) if eval_env is not None else None

    # -- init -------------------------------------------------------------------------
    def init(self, seed: int) -> TrainState:
        """Fresh state; the key derivation is brax ``ppo.train``'s (single process)."""
        global_key, local_key, key_env, eval_key = seed_keys(seed)
        key_policy, key_value = jax.random.split(global_key)
        params = ppo_losses.PPONetworkParams(
            policy=self.ppo_network.policy_network.init(key_policy),
            value=self.ppo_network.value_network.init(key_value),
        )
        core = TrainingState(
            optimizer_state=self.optimizer.init(params),
            params=params,
            normalizer_params=normalizer_template(self.observation_size),
            env_steps=types.UInt64(hi=0, lo=0),
        )
        key_envs = jax.random.split(key_env, self.cfg.num_envs)
        key_envs = jnp.reshape(key_envs, (self.num_devices, -1) + key_envs.shape[1:])
        state = TrainState(core=core, local_key=local_key, key_envs=key_envs, eval_key=eval_key, epoch=jnp.int32(0))
        return strip_weak_type(state)

    # -- batched seeds: a stack of single-seed states ------------------------------------
    def stack_states(self, states):
        """The trainer's state from one :class:`TrainState` per seed (``num_seeds`` of
        them; with one seed, that seed's state as it is)."""
        states = list(states)
        if len(states) != self.num_seeds:
            raise ValueError(f"{len(states)} states for a trainer of {self.num_seeds} seeds")
        if self.num_seeds == 1:
            return states[0]
        return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)

    def seed_state(self, state, i: int) -> TrainState:
        """Seed ``i``'s :class:`TrainState` (what its checkpoint holds)."""
        return state if self.num_seeds == 1 else jax.tree_util.tree_map(lambda x: x[i], state)

    def init_seeds(self, seeds) -> TrainState:
        return self.stack_states([self.init(s) for s in seeds])

    # -- one training step (brax's training_step) ------------------------------------
    def _minibatch_step(self, carry, data, normalizer_params):
        optimizer_state, params, key = carry
        key, key_loss = jax.random.split(key)
        (_, metrics), params, optimizer_state = self._update(
            params, normalizer_params, data, key_loss, optimizer_state=optimizer_state
        )
        return (optimizer_state, params, key), metrics

    def _sgd_step(self, carry, unused_t, data, normalizer_params):
        c = self.cfg
        optimizer_state, params, key = carry
        key, key_perm, key_grad = jax.random.split(key, 3)
        if c.augment_pixels:
            key, key_rt = jax.random.split(key)
            shift = random_translate_pixels if c.pixel_shift == "brax" else shift_pixels_gather
            data = types.Transition(
                observation=shift(data.observation, key_rt),
                action=data.action,
                reward=data.reward,
                discount=data.discount,
                next_observation=shift(data.next_observation, key_rt),
                extras=data.extras,
            )

        def convert_data(x):
            x = jax.random.permutation(key_perm, x)
            return jnp.reshape(x, (c.num_minibatches, -1) + x.shape[1:])

        shuffled = jax.tree_util.tree_map(convert_data, data)
        (optimizer_state, params, _), metrics = jax.lax.scan(
            functools.partial(self._minibatch_step, normalizer_params=normalizer_params),
            (optimizer_state, params, key_grad),
            shuffled,
            length=c.num_minibatches,
        )
        return (optimizer_state, params, key), metrics

    def _training_step(self, core: TrainingState, env_state, key):
        key_sgd, key_generate_unroll, new_key = jax.random.split(key, 3)
        env_state, data, rollout = self._rollout(core, env_state, key_generate_unroll)
        new_core, loss_metrics = self._learn(core, data, key_sgd)
        return new_core, env_state, new_key, {"loss": loss_metrics, "rollout": rollout}

    def _training_step_seeds(self, core: TrainingState, env_state, key):
        """:meth:`_training_step` of ``num_seeds`` stacked seeds (``core`` and ``key`` with a
        leading seed axis) on their shared env: each seed's keys split as its own step's."""
        ks = jax.vmap(lambda k: jax.random.split(k, 3))(key)
        key_sgd, key_generate_unroll, new_key = ks[:, 0], ks[:, 1], ks[:, 2]
        env_state, data, rollout = self._rollout(core, env_state, key_generate_unroll)
        new_core, loss_metrics = jax.lax.map(lambda a: self._learn(*a), (core, data, key_sgd))
        return new_core, env_state, new_key, {"loss": loss_metrics, "rollout": rollout}

    def _seed_policy(self, core: TrainingState):
        """The acting policy of stacked seeds on their shared env: seed ``i``'s policy
        (its params, its key) on the ``i``-th block of ``num_envs`` worlds."""
        s, n = self.num_seeds, self.envs_per_device

        def policy(obs, keys):
            blocks = jax.tree_util.tree_map(lambda x: jnp.reshape(x, (s, n) + x.shape[1:]), obs)

            def one(a):
                c, o, k = a
                return self.make_policy((c.normalizer_params, c.params.policy, c.params.value))(o, k)

            out = jax.lax.map(one, (core, blocks, keys))
            return jax.tree_util.tree_map(lambda x: jnp.reshape(x, (s * n,) + x.shape[2:]), out)

        return policy

    def _rollout(self, core: TrainingState, env_state, key):
        """The acting half of a training step: ``unrolls_per_step`` unrolls of every env
        with the current policy; returns the env state, the transitions (leading dims
        ``batch_size * num_minibatches [/ devices], unroll_length``) and rollout sums."""
        c = self.cfg
        seeds = self.num_seeds
        if seeds == 1:
            policy, split = self.make_policy((core.normalizer_params, core.params.policy, core.params.value)), jax.random.split
        else:  # key: (seeds, 2), each seed's key stream split as in its own run
            policy, split = self._seed_policy(core), split_seed_keys

        def f(carry, unused_t):
            current_state, current_key = carry
            current_key, next_key = split(current_key)
            next_state, data = unroll_keeping_last_next_obs(
                self.env, current_state, policy, current_key, c.unroll_length,
                extra_fields=("truncation", STEP_METRICS), split=split,
            )
            return (next_state, next_key), data

        (env_state, _), data = jax.lax.scan(f, (env_state, key), (), length=self.unrolls_per_step)
        if seeds == 1:
            data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 1, 2), data)
            data = jax.tree_util.tree_map(lambda x: jnp.reshape(x, (-1,) + x.shape[2:]), data)
            total = jnp.sum
        else:  # (unrolls, T, seeds * envs, ...) -> (seeds, unrolls * envs, T, ...): each seed's own layout
            n = self.envs_per_device

            def per_seed(x):
                x = jnp.reshape(x, x.shape[:2] + (seeds, n) + x.shape[3:])
                x = jnp.swapaxes(jnp.moveaxis(x, 2, 0), 2, 3)
                return jnp.reshape(x, (seeds, -1) + x.shape[3:])

            data = jax.tree_util.tree_map(per_seed, data)

            def total(x):  # each seed's sum (in another order than its own run sums: the last float digit may differ)
                return jnp.sum(jnp.reshape(x, (seeds, -1)), axis=1)

        step_metrics = data.extras["state_extras"][STEP_METRICS]
        rollout = {
            "reward_sum": total(data.reward),
            "done_sum": total(1.0 - data.discount),
            "transitions": jnp.full((seeds,) if seeds > 1 else (), data.reward.size // seeds, jnp.float32),
            **{f"{k}_sum": total(v) for k, v in step_metrics.items()},
        }
        if self.axis is not None:
            rollout = jax.lax.psum(rollout, axis_name=self.axis)
        data = data._replace(extras={
            "policy_extras": data.extras["policy_extras"],
            "state_extras": {"truncation": data.extras["state_extras"]["truncation"]},
        })
        return env_state, data, rollout

    def _learn(self, core: TrainingState, data, key):
        """The learning half: normalizer update, then ``num_updates_per_batch`` SGD passes."""
        c = self.cfg
        normalizer_params = running_statistics.update(
            core.normalizer_params, _remove_pixels(data.observation), pmap_axis_name=self.axis
        )
        # data.next_observation holds each unroll's last step only (the rollout's
        # unroll_keeping_last_next_obs), the one step brax's loss reads
        (optimizer_state, params, _), loss_metrics = jax.lax.scan(
            functools.partial(self._sgd_step, data=data, normalizer_params=normalizer_params),
            (core.optimizer_state, core.params, key),
            (),
            length=c.num_updates_per_batch,
        )
        loss_metrics = jax.tree_util.tree_map(jnp.mean, loss_metrics)
        new_core = TrainingState(
            optimizer_state=optimizer_state,
            params=params,
            normalizer_params=normalizer_params,
            env_steps=core.env_steps + self.env_step_per_training_step,
        )
        return new_core, loss_metrics

    # -- epochs -----------------------------------------------------------------------
    # An env with model-level DR (MJXEnv) holds its worlds' randomized fields in
    # ``model_fields``; they go into reset as an argument and stay in the state, so the
    # compiled reset, training step and evaluation do not capture one seed's draw: the
    # next seed (``env.set_dr_key``) runs them unchanged (see run.get_trainer).
    @staticmethod
    def _model_fields(env):
        return getattr(getattr(env, "unwrapped", env), "model_fields", None)

    @staticmethod
    def _reset_with(env, keys, model_fields):
        """``env.reset`` with the worlds' fields when the env has them (a plain brax env
        takes only keys)."""
        return env.reset(keys) if model_fields is None else env.reset(keys, model_fields=model_fields)

    def _env_reset(self, keys, model_fields):
        return self._reset_with(self.env, keys, model_fields)

    def reset_envs(self, key_envs):
        # The training step donates the env state, model fields included: hand reset a copy
        # so that no output forwarded from its input could take the env's own arrays along
        # (CPU ignores donation, so only a GPU would show it).
        fields = self._model_fields(self.env)
        fields = None if fields is None else jax.tree_util.tree_map(jnp.copy, fields)
        if self.num_seeds > 1:  # (seeds, 1, envs, 2): seed i's keys reset its block of worlds
            return self._reset(jnp.reshape(key_envs, (-1,) + key_envs.shape[3:]), fields)
        return self._reset(key_envs if self.num_devices > 1 else key_envs[0], fields)

    def _next_epoch_keys(self, state: TrainState):
        """(epoch's training-step key, next local_key, next epoch's env-reset keys) of one
        seed's state: brax's per-epoch splits."""
        epoch_key, local_key = jax.random.split(state.local_key)
        keys = jax.random.split(epoch_key, self.num_devices)
        key_envs = jax.vmap(lambda x, s: jax.random.split(x[0], s), in_axes=(0, None))(state.key_envs, state.key_envs.shape[1])
        return keys, local_key, key_envs

    def run_epoch(self, state: TrainState, on_step: Optional[Callable[[int, float], None]] = None):
        """One training epoch (``steps_per_epoch`` training steps) from an env reset.

        Returns ``(new_state, metrics)``; ``metrics`` has ``training/sps``, the epoch's
        mean loss terms (``training/<name>``) and rollout statistics (``train/...``); with
        batched seeds it is a list of such dicts, one per seed. ``on_step(i,
        env_steps_done_in_epoch)`` is called after each step finishes (one seed's env steps).
        """
        multi = self.num_devices > 1
        t0 = time.perf_counter()
        env_state = self.reset_envs(state.key_envs)
        if self.num_seeds > 1:
            keys, local_key, key_envs = jax.vmap(self._next_epoch_keys)(state)
            key = keys[:, 0]
        else:
            keys, local_key, key_envs = self._next_epoch_keys(state)
            key = keys if multi else keys[0]
        core = pmap.bcast_local_devices(state.core, self.num_devices) if multi else state.core
        if on_step is not None:
            jax.block_until_ready(env_state.reward)
        t_reset = time.perf_counter() - t0
        out = []
        t1 = time.perf_counter()
        for i in range(self.steps_per_epoch):
            core, env_state, key, m = self._train_step(core, env_state, key)
            out.append(m)
            if on_step is not None and i > 0:
                # report step i-1 once it is done, with step i already queued behind it: the
                # progress bar lags one step, the device never waits for Python's dispatch
                jax.block_until_ready(out[i - 1]["loss"]["total_loss"])
                on_step(i - 1, i * self.env_step_per_training_step)
        if on_step is not None and out:
            jax.block_until_ready(out[-1]["loss"]["total_loss"])
            on_step(len(out) - 1, len(out) * self.env_step_per_training_step)
        core = strip_weak_type(core)
        jax.block_until_ready(core)
        dt = time.perf_counter() - t1
        del env_state
        if multi:
            pmap.assert_is_replicated(core, "PPO state diverged across devices")
            core = jax.tree_util.tree_map(lambda x: x.addressable_shards[0].data.squeeze(0), core)
        new_state = strip_weak_type(TrainState(core=core, local_key=local_key, key_envs=key_envs, eval_key=state.eval_key,
                                               epoch=state.epoch + 1))
        if self.num_seeds == 1:
            return new_state, self._epoch_metrics(out, dt, t_reset)
        host = jax.device_get(out)
        pick = [jax.tree_util.tree_map(lambda x, i=i: np.asarray(x)[i], host) for i in range(self.num_seeds)]
        return new_state, [self._epoch_metrics(p, dt, t_reset) for p in pick]

    def _epoch_metrics(self, out, dt, t_reset):
        """An epoch's metrics of one seed (``out``: its training steps' outputs). With
        batched seeds, ``training/sps`` is each seed's own rate and
        ``training/sps_process`` all of them together."""
        host = jax.device_get(out)
        loss = {k: float(np.mean([np.mean(h["loss"][k]) for h in host])) for k in host[0]["loss"]}
        roll = {k: float(np.sum([np.asarray(h["rollout"][k]).reshape(-1)[0] for h in host])) for k in host[0]["rollout"]}
        n = max(roll.pop("transitions"), 1.0)
        done = roll.pop("done_sum")
        steps = self.steps_per_epoch * self.env_step_per_training_step
        m = {
            "training/sps": steps / max(dt, 1e-9),
            "training/epoch_s": dt,
            "training/reset_s": t_reset,
            **{f"training/{k}": v for k, v in loss.items()},
            "train/reward_per_step": roll.pop("reward_sum") / n,
            "train/episodes": done,
        }
        if self.num_seeds > 1:
            m["training/sps_process"] = self.num_seeds * m["training/sps"]
        succ = roll.get("success_sum")
        if succ is not None:
            m["train/episode_success"] = succ / max(done, 1.0)
        for k, v in roll.items():
            name = k[:-4]
            m[f"train/{name}" if name.endswith("per_step") else f"train/{name}_per_step"] = v / n
        return m

    # -- evaluation -------------------------------------------------------------------
    def _eval_unroll(self, normalizer_params, policy_params, key, model_fields):
        unroll = first_episode_unroll(self.eval_env, self.make_policy, self.cfg.num_eval_envs, self.cfg.eval_episode_steps)
        return unroll(normalizer_params, policy_params, key, model_fields)

    def evaluate(self, state: TrainState, index: Optional[int] = None, model_fields=None) -> dict:
        """Deterministic evaluation on held-out keys: ``fold_in(eval_key, index)``
        (``index`` defaults to the number of completed epochs) of one seed's state, in
        the eval env's worlds or in ``model_fields`` (another seed's held-out worlds)."""
        if self._eval is None:
            return {}
        t = time.perf_counter()
        acc = jax.device_get(self._eval(*self._eval_args(state, index, model_fields)))
        dt = time.perf_counter() - t
        return summarize_eval(acc, dt, self.cfg.num_eval_envs * self.cfg.eval_episode_steps)

    def _eval_args(self, state: TrainState, index: Optional[int], model_fields) -> tuple:
        idx = int(state.epoch) if index is None else int(index)
        key = jax.random.fold_in(state.eval_key, idx)
        fields = self._model_fields(self.eval_env) if model_fields is None else model_fields
        return state.core.normalizer_params, state.core.params.policy, key, fields

    def trace_evaluation(self, state: TrainState, eval_fields=None) -> None:
        """Trace the evaluation program of one seed of ``state`` now, before any training step.

        MJX-Warp's FFI calls number themselves in the order a process traces them (warp's
        ``FfiCallable.call_id``), and the number is part of the program, so of its
        persistent-cache key. A fresh run traces its step-0 evaluation before the training
        step; a resumed one would trace the training step first and miss every entry the
        fresh run compiled. Tracing the evaluation first in both keeps the order, so a resumed
        process loads what the first one compiled. The later call reuses this trace."""
        if self._eval is None:
            return
        fields = None if eval_fields is None else eval_fields[0]
        self._eval.trace(*self._eval_args(self.seed_state(state, 0), None, fields))

    def evaluate_seeds(self, state, eval_fields=None) -> list[dict]:
        """:meth:`evaluate` of each seed of a (stacked) state, one after another with the
        same compiled evaluation; ``eval_fields[i]``: seed ``i``'s held-out worlds (None:
        the eval env's)."""
        fields = list(eval_fields) if eval_fields is not None else [None] * self.num_seeds
        return [self.evaluate(self.seed_state(state, i), model_fields=fields[i]) for i in range(self.num_seeds)]

    # -- parameters -------------------------------------------------------------------
    def inference_params(self, state: TrainState):
        return (state.core.normalizer_params, state.core.params.policy, state.core.params.value)


def summarize_eval(acc: dict, dt: float, steps: int) -> dict:
    """Per-episode aggregates of an evaluation (brax ``Evaluator`` conventions: metric
    sums over the episode, ``*per_step`` metrics divided by the episode length)."""
    length = np.maximum(np.asarray(acc["steps"], np.float64), 1.0)
    # guided starts (pick's guided exploration, drawn only where the config asks for them
    # in evaluations) are counted apart: success and episode length are the free starts'
    guided = np.asarray(acc["metrics"].get("guided_start", np.zeros_like(length)), np.float64) > 0.5
    free = ~guided if (~guided).any() else np.ones_like(guided)
    out = {
        "eval/episode_reward": float(np.mean(acc["reward"])),
        "eval/episode_reward_std": float(np.std(acc["reward"])),
        "eval/episode_length": float(np.mean(np.asarray(acc["steps"], np.float64)[free])),
        "eval/guided_episodes": int(guided.sum()),
        "eval/epoch_eval_time": dt,
        "eval/sps": steps / max(dt, 1e-9),
    }
    for name, v in acc["metrics"].items():
        v = np.asarray(v, np.float64)
        if name.endswith("per_step"):
            v = v / length
        out[f"eval/episode_{name}"] = float(np.mean(v))
    if "eval/episode_success" in out:
        ok = np.minimum(np.asarray(acc["metrics"]["success"], np.float64), 1.0)[free]
        out["eval/episode_success"] = float(np.mean(ok))
        out["eval/episode_success_std"] = float(np.std(ok))
    aliases = {
        "eval/floor_collision": "eval/episode_floor_collision",
        "eval/cube_collision": "eval/episode_cube_collision",
        "eval/jerk_per_step": "eval/episode_jerk_per_step",
        "eval/pushed_distance": "eval/episode_pushed_distance",
        "eval/ik_failures": "eval/episode_ik_failure",
    }
    for col, src in aliases.items():
        if src in out:
            out[col] = out[src]
    return out


def num_params(tree) -> int:
    return int(sum(np.size(x) for x in jax.tree_util.tree_leaves(tree)))

