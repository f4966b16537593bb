"""The final evaluation of a trained policy, the number a run is ranked by.

Deterministic actions, the seed's held-out randomized worlds (``dr_key(seed +
EVAL_DR_OFFSET)``, as the trainer's periodic evaluations), free starts only (the task's
evaluation start distribution, ``Task.for_evaluation``), one episode in each of
``ppo.num_eval_envs`` (1024) worlds for each of two reset keys that no periodic
evaluation uses (``FINAL_EVAL_INDICES``). Every training run writes it into its folder as
``final_eval.json`` when it finishes; ``actionbench final-eval`` computes it for any
exported policy (the shipped ones, say).

The summary holds, pooled over both keys and per key: the success count and rate with a
Wilson 95 % interval, and for each episode metric its mean, standard deviation and a
normal 95 % interval of the mean (the samples are 2048 episodes, so a bootstrap would
give the same interval at a thousand times the cost).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

#: evaluation indices of the final evaluation's two reset keys (``fold_in(eval_key, i)``);
#: the periodic evaluations use 0 .. ppo.num_evals - 1
FINAL_EVAL_INDICES = (1_000_000, 1_000_001)
FILE = "final_eval.json"
Z95 = 1.959963984540054

#: (name, description) of the episode metrics, in table order
EPISODE_METRICS = (
    ("episode_length", "control steps of the episode (it ends on success, out of bounds, or the time limit)"),
    ("time_to_success_s", "episode length of the successful episodes [s]"),
    ("floor_collision", "control steps with the hand or a finger on the floor"),
    ("cube_collision", "control steps with a one-sided or hand contact on the cuboid"),
    ("jerk_per_step", "mean joint jerk over the episode's steps [rad/s^3]"),
    ("pushed_distance", "planar path length of the cuboid [m]"),
    ("reward", "undiscounted return"),
)


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate k / n."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def episode_arrays(acc: dict, ctrl_dt: float) -> dict[str, np.ndarray]:
    """Per-episode values of the free (unguided) episodes of one evaluation's ``acc``."""
    m = {k: np.asarray(v, np.float64) for k, v in acc["metrics"].items()}
    steps = np.asarray(acc["steps"], np.float64)
    free = ~(m.get("guided_start", np.zeros_like(steps)) > 0.5)
    success = np.minimum(m.get("success", np.zeros_like(steps)), 1.0)
    out = {
        "success": success,
        "episode_length": steps,
        "time_to_success_s": np.where(success > 0, steps * ctrl_dt, np.nan),
        "floor_collision": m.get("floor_collision", np.full_like(steps, np.nan)),
        "cube_collision": m.get("cube_collision", np.full_like(steps, np.nan)),
        "jerk_per_step": m.get("jerk_per_step", np.full_like(steps, np.nan)) / np.maximum(steps, 1.0),
        "pushed_distance": m.get("pushed_distance", np.full_like(steps, np.nan)),
        "reward": np.asarray(acc["reward"], np.float64),
    }
    return {k: v[free] for k, v in out.items()} | {"guided": np.asarray([int((~free).sum())])}


def summarize(arrays: dict[str, np.ndarray]) -> dict:
    s = arrays["success"]
    k, n = int(s.sum()), int(s.size)
    lo, hi = wilson(k, n)
    out = {"episodes": n, "guided_starts": int(arrays["guided"].sum()),
           "success": {"k": k, "n": n, "rate": k / n if n else math.nan, "ci95": [lo, hi]}, "metrics": {}}
    for name, _ in EPISODE_METRICS:
        v = arrays[name][np.isfinite(arrays[name])]
        if v.size == 0:
            continue
        mean, sd = float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else math.nan
        h = Z95 * sd / math.sqrt(v.size) if v.size > 1 else math.nan
        out["metrics"][name] = {"n": int(v.size), "mean": mean, "std": sd, "ci95": [mean - h, mean + h],
                                "median": float(np.median(v))}
    return out


def final_summary(accs: list[dict], ctrl_dt: float, **about) -> dict:
    """The ``final_eval.json`` content from one ``acc`` per reset key."""
    per_key = [episode_arrays(a, ctrl_dt) for a in accs]
    pooled = {k: np.concatenate([p[k] for p in per_key]) for k in per_key[0]}
    return {
        "protocol": "deterministic policy, the seed's held-out randomized worlds, free starts, one episode per "
                    "world for each reset key (actionbench.plugins.training.final_eval)",
        "eval_indices": list(FINAL_EVAL_INDICES[: len(accs)]), "worlds": int(np.asarray(accs[0]["steps"]).size),
        **about, "pooled": summarize(pooled), "per_key": [summarize(p) for p in per_key],
    }


def evaluate_trainer_state(trainer, state, model_fields, ctrl_dt: float, **about) -> dict:
    """Final evaluation of one seed's ``state`` with the trainer's compiled evaluation
    (``PPOTrainer._eval``: no new compilation); ``model_fields``: the seed's held-out worlds
    (None: the eval env's own)."""
    import jax

    fields = trainer._model_fields(trainer.eval_env) if model_fields is None else model_fields
    norm, params = state.core.normalizer_params, state.core.params.policy
    accs = [jax.device_get(trainer._eval(norm, params, jax.random.fold_in(state.eval_key, i), fields))
            for i in FINAL_EVAL_INDICES]
    return final_summary(accs, ctrl_dt, **about)


def evaluate_policy_file(cfg, action_space: str, path, seed: int, *, num_worlds: int | None = None,
                         progress=None) -> dict:
    """Final evaluation of an exported policy (or checkpoint) trained on ``cfg`` and
    ``action_space`` with ``seed``: the worlds and keys its training run's final
    evaluation would use (float16 exported weights run in float32). The summary names the
    policy file by its sha256 as well as its path: a shipped policy is replaced in place when a
    better seed lands, so the path alone does not say which policy was measured.
    ``progress(line)``, where given, hears of each reset key as it finishes (each key is one
    compiled rollout of all worlds, so there is nothing finer to report)."""
    import time

    import jax
    from brax.training.agents.ppo import networks as ppo_networks

    from actionbench.plugins.backends.env_spec import make_env_spec
    from actionbench.plugins.backends.mjx_env import MJXEnv
    from actionbench.plugins.randomizers.model_dr import dr_key

    from .checkpoints import check_policy_fits, load_policy_params, source_sha256
    from .ppo import seed_keys
    from .rollout import EVAL_DR_OFFSET, first_episode_unroll

    src = check_policy_fits(path, cfg, action_space)  # task, action space, shapes: before any env is built
    net, norm, params, meta = load_policy_params(src)
    source = meta.get("source") or {}
    n = int(num_worlds or cfg.ppo.num_eval_envs)
    spec = make_env_spec(cfg, action_space).for_evaluation()
    env = MJXEnv(spec, n, dr_key=dr_key(int(seed) + EVAL_DR_OFFSET))
    unroll = jax.jit(first_episode_unroll(env, ppo_networks.make_inference_fn(net), n, cfg.ppo.eval_episode_steps))
    eval_key = seed_keys(int(seed))[3]
    accs = []
    for j, i in enumerate(FINAL_EVAL_INDICES):
        t0 = time.perf_counter()
        accs.append(jax.device_get(unroll(norm, params, jax.random.fold_in(eval_key, i), env.model_fields)))
        if progress is not None:
            progress(f"  reset key {j + 1} of {len(FINAL_EVAL_INDICES)}: {n} episodes, {time.perf_counter() - t0:.0f} s"
                     + (" (compilation included)" if j == 0 else ""))
    return final_summary(accs, cfg.robot.ctrl_dt, experiment=cfg.id, action_space=action_space, seed=int(seed),
                         policy=str(path), policy_sha256=source_sha256(path), env_steps=source.get("env_steps"))


def read_final_eval(run_dir: str | Path) -> dict | None:
    import json

    path = Path(run_dir) / FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text())
