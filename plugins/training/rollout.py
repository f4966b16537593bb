"""The deterministic evaluation rollout, shared by the trainer's periodic evaluations and
the final evaluation of a trained policy (``final_eval.py``).

Each of ``n`` worlds starts a fresh episode and runs ``steps`` control steps; only its
first episode counts (brax ``Evaluator`` conventions): rewards, steps and per-step metrics
are summed while the world's first episode is active.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

#: offset of the evaluation worlds' model-randomization stream from the training seed's,
#: so evaluations run on held-out randomized worlds (``dr_key(seed + EVAL_DR_OFFSET)``)
EVAL_DR_OFFSET = 1_000_003


def first_episode_unroll(env, make_policy, n: int, steps: int):
    """``fn(normalizer_params, policy_params, key, model_fields) -> acc`` (not jitted).

    ``acc``: ``reward`` (n,), ``steps`` (n,), ``active`` (n,), ``metrics`` {name: (n,)}: the
    first episode's sums. ``model_fields``: the worlds' randomized model (None: an env
    without model-level randomization, reset with keys only)."""

    def unroll(normalizer_params, policy_params, key, model_fields):
        k_reset, k_act = jax.random.split(key)
        keys = jax.random.split(k_reset, n)
        state = env.reset(keys) if model_fields is None else env.reset(keys, model_fields=model_fields)
        policy = make_policy((normalizer_params, policy_params), deterministic=True)
        zeros = jnp.zeros((n,), jnp.float32)
        acc0 = {"reward": zeros, "steps": zeros, "active": jnp.ones((n,), jnp.float32),
                "metrics": {k: zeros for k in state.metrics}}

        def body(carry, unused_t):
            s, acc, k = carry
            k, ka = jax.random.split(k)
            action, _ = policy(s.obs, ka)
            ns = env.step(s, action)
            a = acc["active"]
            acc = {
                "reward": acc["reward"] + ns.reward * a,
                "steps": acc["steps"] + a,
                "metrics": {m: acc["metrics"][m] + ns.metrics[m] * a for m in acc["metrics"]},
                "active": a * (1.0 - ns.done),
            }
            return (ns, acc, k), ()

        (_, acc, _), _ = jax.lax.scan(body, (state, acc0, k_act), (), length=steps)
        return acc

    return unroll
