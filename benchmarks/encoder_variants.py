"""What the learn half's vision encoders cost, and what an exact rewrite of them would save.

    python benchmarks/encoder_variants.py              # GPU: one minibatch (2,560 images), 1,024-image policy pass
    python benchmarks/encoder_variants.py --tiny       # CPU check: 10 images, equivalence checked, 1 timed call

``ppo_step_breakdown.py`` says the learn half (64 SGD steps) takes ~290 ms per training step
on an H100, ~4.6 ms per SGD step, far above what the FLOPs of two NatureCNNs on a
2,560-image minibatch need. This benchmark times the pieces of one SGD step in isolation,
on the networks PPO trains (``plugins/training/ppo.py::make_networks``, paper sizes) and a
batch of random observations, each ``--steps`` times after ``--warmup`` calls:

- ``grad``: value and gradient of ``sum(policy) + sum(value)`` over both encoders and heads
  (the network share of an SGD step; no PPO loss, no optimizer);
- ``policy``: the policy forward pass alone on ``--policy-batch`` observations (one rollout
  step's inference);
- ``augment``: the pixel shift of one minibatch (``ppo.random_translate_pixels``, brax's
  edge pad and crop), and ``augment_gather`` the same shift as one gather without the
  padded copy (``ppo.shift_pixels_gather``; checked bit-identical on every run; the
  trainer's default since it measured faster on an H100, ``ppo.pixel_shift``).

for these variants of the same networks and parameters:

- ``float32``: brax's vision networks as they are (the paper's setting);
- ``bfloat16``: ``ppo.conv_dtype=bfloat16`` (bf16 convolutions, float32 parameters);
- ``s2d-float32`` / ``s2d-bfloat16``: with ``ppo.conv1_space_to_depth=true``, the strided
  convolutions (8x8, stride 4, SAME, 3 input channels: a shape tensor cores handle badly;
  and 4x4, stride 2) computed as equivalent 2x2 stride-1 convolutions on space-to-depth
  rearranged inputs (4x4 blocks of 48 channels, 2x2 blocks of 128; ``plugins/training/encoders.py``). Exact up to the order
  of the sums: the outputs are compared with the unmodified networks on every run
  (``max |diff|`` column) and the run fails above 1e-3 for ``s2d-float32``;
- ``fused-s2d-bfloat16`` / ``fusedbd-s2d-bfloat16``: both options above with
  ``ppo.encoder_fusion=grouped`` / ``block_diagonal``: the ``grad`` row's policy and value
  encoders evaluated together (one convolution per layer; ``encoders.fused_policy_value``),
  as the trainer's loss does; the policy pass is the unfused one (the rollout's).

Prints a table (ms per call, speed-up vs float32) and saves
``benchmarks/results/encoder_variants-<card>.json`` after every measurement. Never asserts
a speed; it informs whether a variant is worth wiring into the trainer.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import ENCODER_VARIANTS  # noqa: E402

VARIANTS = tuple(ENCODER_VARIANTS)


def variant_ppo(experiment: str, variant: str):
    """The experiment's PPO config with the variant's overrides: what every row is built from."""
    from actionbench.core.experiments import load_experiment

    return load_experiment(experiment, ENCODER_VARIANTS[variant])[0].ppo


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=2560, help="images per SGD minibatch (256 envs x unroll 10)")
    ap.add_argument("--policy-batch", type=int, default=1024, help="observations per rollout inference call")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--experiment", default="fig-pick-sim")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--tiny", action="store_true", help="CPU check: 10 images, 1 timed call")
    ap.add_argument("--no-save", action="store_true")
    a = ap.parse_args(argv)
    if a.tiny:
        a.batch, a.policy_batch, a.steps, a.warmup = 10, 8, 1, 1

    from actionbench.plugins.training.run import card_name, configure_jax

    configure_jax()
    import jax
    import jax.numpy as jnp

    from _common import save, table, time_calls
    from actionbench.core.experiments import load_experiment
    from actionbench.core.provenance import git_sha, package_versions
    from actionbench.plugins.backends.mjx_env import PIXELS_KEY
    from actionbench.plugins.training import ppo as P

    cfg, _ = load_experiment(a.experiment)
    card = card_name()
    obs_size = {PIXELS_KEY: (64, 64, 3), P.PROP_KEY: (24,)}
    key = jax.random.PRNGKey(0)
    k_img, k_prop, k_init, k_aug, k_pol = jax.random.split(key, 5)

    def batch(n):
        return {PIXELS_KEY: jax.random.uniform(k_img, (n, 64, 64, 3)),
                P.PROP_KEY: jax.random.normal(k_prop, (n, 24))}

    obs, obs_pol = batch(a.batch), batch(a.policy_batch)
    base = P.make_networks(P.network_config(obs_size, 8, cfg.ppo))
    normalizer = P.normalizer_template(obs_size)
    params = (base.policy_network.init(k_init), base.value_network.init(k_init))

    def both(ppo_cfg, n):
        """(normalizer, policy params, value params, obs) -> both outputs, fused or not"""
        if ppo_cfg.encoder_fusion != "none":
            from actionbench.plugins.training.encoders import fused_policy_value

            return fused_policy_value(P.network_config(obs_size, 8, ppo_cfg), ppo_cfg.encoder_fusion)
        return lambda nz, pp, vp, o: (n.policy_network.apply(nz, pp, o), n.value_network.apply(nz, vp, o))

    ref = jax.jit(lambda o: both(cfg.ppo, base)(normalizer, params[0], params[1], o))(obs)
    raw: dict = {}

    def save_now(final=False):
        if a.no_save:
            return
        save("encoder_variants" + ("-tiny" if a.tiny else ""), {
            "device": card, "batch": a.batch, "policy_batch": a.policy_batch, "experiment": a.experiment,
            "timed_calls": a.steps, "warmup_calls": a.warmup, "results": raw, "complete": final, "jax": jax.__version__,
            "git_sha": git_sha(), "packages": package_versions(), "measured": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})

    for variant in a.variants:
        ppo_cfg = variant_ppo(a.experiment, variant)
        n = P.make_networks(P.network_config(obs_size, 8, ppo_cfg))
        fn = both(ppo_cfg, n)
        got = jax.jit(lambda o: fn(normalizer, params[0], params[1], o))(obs)
        diff = max(float(jnp.max(jnp.abs(g - r))) for g, r in zip(got, ref))
        exact_tol = 1e-3 if variant.startswith("s2d-float32") else None
        if exact_tol is not None and diff > exact_tol:
            raise SystemExit(f"{variant}: outputs differ from brax's networks by {diff:.3g} > {exact_tol}: not equivalent")
        r = raw[variant] = {"max_abs_diff_vs_float32": diff}

        def loss(p, o, fn=fn):
            pol, val = fn(normalizer, p[0], p[1], o)
            return jnp.sum(pol) + jnp.sum(val)

        grad = jax.jit(jax.value_and_grad(loss))
        pol = jax.jit(lambda p, o: n.policy_network.apply(normalizer, p, o))
        for phase, call in (("grad", lambda: grad(params, obs)), ("policy", lambda: pol(params[0], obs_pol))):
            comp, t = time_calls(call, a.steps, a.warmup)
            r[f"{phase}_s"], r[f"compile_{phase}_s"] = t, comp
            print(f"{variant}: {phase} {1e3 * t:.2f} ms (max |diff| vs float32 {diff:.2g})", flush=True)
            save_now()
    unroll = cfg.ppo.unroll_length  # the shift is drawn per sequence: B x T x H x W x C
    seqs = {k: v.reshape((-1, unroll) + v.shape[1:]) for k, v in obs.items()}
    shifted = {}
    for name, fn in (("augment", P.random_translate_pixels), ("augment_gather", P.shift_pixels_gather)):
        aug = jax.jit(lambda o, fn=fn: fn(o, k_aug))
        comp, t = time_calls(lambda: aug(seqs), a.steps, a.warmup)
        raw[f"{name}_s"] = t
        shifted[name] = aug(seqs)  # compiled and cached by the timing: the result for the check below
        print(f"{name}: {1e3 * t:.2f} ms per minibatch of {a.batch}", flush=True)
    same = all(bool(jnp.array_equal(x, y)) for x, y in zip(jax.tree_util.tree_leaves(shifted["augment"]),
                                                           jax.tree_util.tree_leaves(shifted["augment_gather"])))
    raw["augment_gather_identical"] = same
    if not same:
        raise SystemExit("shift_pixels_gather differs from brax's pixel shift: not equivalent")

    rows = []
    f32 = raw.get("float32")
    for v in a.variants:
        r = raw[v]
        row = {"variant": v, "grad ms": 1e3 * r["grad_s"], "policy ms": 1e3 * r["policy_s"], "max |diff|": r["max_abs_diff_vs_float32"]}
        if f32:
            row["grad speed-up"] = f32["grad_s"] / r["grad_s"]
            row["policy speed-up"] = f32["policy_s"] / r["policy_s"]
        rows.append(row)
    cols = ["variant", "grad ms", "grad speed-up", "policy ms", "policy speed-up", "max |diff|"]
    print(f"\n{card}: grad = both encoders+heads, value and gradient, {a.batch} images; policy = forward, "
          f"{a.policy_batch} images; augment {1e3 * raw['augment_s']:.2f} ms (brax) / {1e3 * raw['augment_gather_s']:.2f} ms "
          f"(gather, identical); {a.steps} timed calls\n" + table(rows, cols))
    save_now(final=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
