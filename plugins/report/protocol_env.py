"""What one protocol trial runs on: the env spec of an evaluation on a backend, and the
policy of a policy run. Shared by the serial trial loop (``reproduce.py``) and the worker
processes of ``parallel_trials.py``."""

from __future__ import annotations

from actionbench.core.registry import get_registry


def protocol_env_spec(cfg, action_space: str, backend: str):
    """The env spec an evaluation runs on ``backend``. The sim backend uses the training
    action spaces unchanged; the twin and the real robot use the evaluation's action scales
    (the paper's "Real" column) and add increments to the measured state, as the
    real-robot code does (spaces without a ``base`` option, joint velocity, need nothing)."""
    from actionbench.plugins.backends.env_spec import find_action_space_params, make_env_spec

    ev = cfg.evaluation
    ee_x_min = ev.ee_x_min.get(action_space)
    if backend == "sim":
        return make_env_spec(cfg, action_space, ee_x_min=ee_x_min)
    params = find_action_space_params(cfg, action_space)
    base = {"base": "measured"} if "base" in type(params).model_fields else None
    return make_env_spec(cfg, action_space, scale=ev.action_scales.get(action_space), ee_x_min=ee_x_min, param_updates=base)


def make_policy(run, env_spec):
    """The policy of ``run`` (a ``reproduce.PolicyRun``) for ``env_spec``."""
    reg = get_registry()
    if run.policy_kind == "checkpoint":
        cls = reg.get("policy", "checkpoint")
        params = cls.Params(path=str(run.checkpoint))
    else:
        cls = reg.get("policy", run.policy_kind)
        params = run.policy_params or cls.Params()
    return cls(params, task=env_spec.task, action_space=env_spec.action_space)
