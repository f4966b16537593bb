"""What a further seed of a config costs before it trains: its trainer, compile and first step.

    python benchmarks/probes/seed_compile.py                 # GPU: fig-pick-sim at the paper's 1024 envs, seeds 0 1 2
    python benchmarks/probes/seed_compile.py --tiny          # CPU check: 4 envs, a tiny PPO batch

``fig-pick-sim`` randomizes the model per seed. Since 2026-12-13 the randomized
worlds are an argument of the compiled reset, training step and evaluation
(``MJXEnv.set_dr_key``), so ``run.get_trainer`` hands every seed the trainer the first
one built. For each seed in turn (one process, as the local sweep engine runs them) this
times, each waited for:

- ``trainer_s``: ``get_trainer`` (first seed: envs, render contexts, networks; later
  seeds: drawing their worlds);
- ``reset_s`` / ``step_s`` / ``eval_s``: the first env reset, training step and
  evaluation, compilation included where there is one;
- ``step_again_s``: a second training step (the steady cost, for comparison);
- ``compiled``: how many programs the step/reset/eval functions hold afterwards (1 each
  means no seed compiled anything new).

Prints a table and saves ``benchmarks/results/seed_compile-<card>.json``. Asserts nothing
about speed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/_common.py

from _common import TINY_PPO, device_name, save, table  # noqa: E402

TINY = TINY_PPO + ["ppo.num_evals=4", "ppo.eval_episode_steps=10"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", default="fig-pick-sim")
    ap.add_argument("--action-space", default="joint_velocity")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--tiny", action="store_true", help="4 envs and a tiny PPO batch (CPU check)")
    a = ap.parse_args(argv)

    import jax

    from actionbench.plugins.training.run import configure_jax, get_trainer, resolve_train_config

    configure_jax()
    cfg, _ = resolve_train_config(a.experiment, 4 if a.tiny else None, None, TINY if a.tiny else [])
    rows = []

    def timed(fn, wait=True):
        t = time.perf_counter()
        out = fn()
        if wait:
            jax.block_until_ready(out)
        return out, time.perf_counter() - t

    for seed in a.seeds:
        trainer, t_trainer = timed(lambda: get_trainer(cfg, a.action_space, seed), wait=False)
        state = trainer.init(seed)
        env_state, t_reset = timed(lambda: trainer.reset_envs(state.key_envs))
        key = jax.random.PRNGKey(seed)
        (core, env_state, key, _), t_step = timed(lambda: trainer._train_step(state.core, env_state, key))
        _, t_again = timed(lambda: trainer._train_step(core, env_state, key))
        _, t_eval = timed(lambda: trainer.evaluate(state), wait=False)  # returns host floats
        compiled = [f._cache_size() for f in (trainer._train_step, trainer._reset, trainer._eval)]
        rows.append({"seed": seed, "trainer_s": t_trainer, "reset_s": t_reset, "step_s": t_step, "step_again_s": t_again,
                     "eval_s": t_eval, "compiled": "/".join(map(str, compiled))})
        print(table(rows[-1:], list(rows[-1])), flush=True)
    print()
    print(table(rows, list(rows[0])))
    payload = {"benchmark": "seed_compile", "device": device_name(), "experiment": a.experiment,
               "action_space": a.action_space, "num_envs": cfg.ppo.num_envs, "tiny": a.tiny, "rows": rows}
    print(f"saved {save('seed_compile' + ('-tiny' if a.tiny else ''), payload)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
