"""Protocol trials on the sim backend: one MJX world per trial, all stepped together.

Each world starts at its trial's cuboid pose (the experiment's fixed start-pose list) and
runs until its first episode ends (success, cuboid out of bounds, or the task's episode
length, as in the reference's sim evaluation); per-step metrics are summed over that
episode into one record per trial with the columns of ``core/results.py``.
"""

from __future__ import annotations

import math

import numpy as np

from actionbench.core.errors import ActionbenchError


def act_each(policy, obs: dict, n: int) -> np.ndarray:
    """(n, A) actions of a policy on a batch of ``n`` worlds' obs: one batched call when the
    policy has ``act_batch`` (trained checkpoints), else ``act`` world by world."""
    if hasattr(policy, "act_batch"):
        return np.asarray(policy.act_batch(obs), np.float32)
    obs = {k: np.asarray(v) for k, v in obs.items()}
    return np.stack([policy.act({k: v[i] for k, v in obs.items()}, {}) for i in range(n)])


def run_sim_episodes(spec, policy, episodes, on_episode, params) -> list[dict]:
    import jax
    import jax.numpy as jnp

    from .mjx_env import MJXEnv

    if getattr(policy, "name", "") == "scripted_pick":
        raise ActionbenchError("policy scripted_pick: runs on the twin or real backend (it needs the robot-level interface)")
    n = len(episodes)
    env = MJXEnv(spec.for_evaluation(), n, render=True, impl=params.impl, gripper_delay=False)
    keys = jnp.stack([jax.random.PRNGKey(e.seed) for e in episodes])
    pose = np.array([[e.box_xy[0], e.box_xy[1], e.box_yaw] for e in episodes], np.float32)
    st = jax.jit(env.reset)(keys, pose)
    box_start = np.asarray(env._scene(st.pipeline_state).box_pos).copy()
    box_end = box_start.copy()  # where each world's episode ends (a world that ends is reset inside its step)
    dt = spec.cfg.robot.ctrl_dt
    active = np.ones(n, bool)
    first_success = np.full(n, -1)
    steps = np.zeros(n, int)
    sums = {k: np.zeros(n) for k in ("floor_collision", "cube_collision", "self_collision", "jerk_per_step", "pushed_distance",
                                     "pushed_distance_proxy", "ik_failure", "nan_action", "reward")}
    jerk_max = np.zeros(n)
    termination = np.array(["timeout"] * n, dtype=object)
    for t in range(spec.episode_steps):
        act = act_each(policy, st.obs, n)
        st = env._step_jit(st, jnp.asarray(act, jnp.float32))
        m = {k: np.asarray(v) for k, v in st.metrics.items()}
        done = np.asarray(st.done) > 0
        for k in sums:
            src = np.asarray(st.reward) if k == "reward" else m[k]
            sums[k] += np.where(active, src, 0.0)
        jerk_max = np.where(active, np.maximum(jerk_max, m["jerk_per_step"]), jerk_max)
        box_end = np.where((active & ~done)[:, None], np.asarray(env._scene(st.pipeline_state).box_pos), box_end)
        steps += active
        succ = active & (m["success"] > 0)
        first_success = np.where(succ & (first_success < 0), t, first_success)
        termination = np.where(active & done & succ, "success", np.where(active & done & ~succ & (t + 1 < spec.episode_steps), "out_of_bounds", termination))
        active &= ~done
        if not active.any():
            break
    records = []
    for i, e in enumerate(episodes):
        ok = first_success[i] >= 0
        rec = {
            "task": spec.task.name, "episode": e.index, "start_x": e.box_xy[0], "start_y": e.box_xy[1], "start_yaw": e.box_yaw,
            "success": int(ok), "time_to_success_s": (first_success[i] + 1) * dt if ok else math.nan,
            "duration_s": steps[i] * dt, "steps": int(steps[i]), "termination": str(termination[i]),
            "floor_collision_steps": sums["floor_collision"][i], "cube_collision_steps": sums["cube_collision"][i],
            "self_collision_steps": sums["self_collision"][i], "robot_collisions": math.nan,
            "jerk_mean": sums["jerk_per_step"][i] / max(steps[i] - 1, 1), "jerk_max": jerk_max[i],
            "pushed_distance_m": sums["pushed_distance"][i], "pushed_distance_proxy_m": sums["pushed_distance_proxy"][i],
            "net_displacement_m": float(np.linalg.norm(box_end[i, :2] - box_start[i, :2])),
            "failed_grasps": math.nan, "ik_failures": sums["ik_failure"][i], "nan_actions": sums["nan_action"][i],
            "return": sums["reward"][i],
        }
        records.append(rec)
        on_episode(rec)
    return records
