"""Inputs of the speed benchmarks (benchmarks/*.py) that decide what a figure means.

The benchmarks themselves run on the GPU and assert no speed; what is tested here is that
the actions they feed are the ones their tables say."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def env_throughput():
    return _load("env_throughput")


def test_zero_actions_hold_the_arm(env_throughput):
    a = env_throughput.make_actions("zero", n=3, size=8, steps=5)
    assert np.asarray(a).shape == (3, 8) and not np.asarray(a).any()


def test_uniform_actions_are_fresh_each_step_and_shared_across_action_spaces(env_throughput):
    pick = env_throughput.make_actions("uniform", n=3, size=8, steps=5)
    push = env_throughput.make_actions("uniform", n=3, size=7, steps=5)
    assert len(pick) == len(push) == 6  # one per timed step, plus the warm-up
    stacked = np.stack([np.asarray(x) for x in pick])
    assert stacked.shape == (6, 3, 8)
    assert stacked.min() >= -1.0 and stacked.max() <= 1.0 and stacked.std() > 0.3
    assert not np.allclose(stacked[0], stacked[1])  # a moving arm, not one action repeated
    # a 7-D space reads the leading 7 of the same draws: both spaces see the same numbers
    np.testing.assert_array_equal(np.stack([np.asarray(x) for x in push]), stacked[..., :7])


def test_unknown_action_kind_is_refused(env_throughput):
    with pytest.raises(ValueError, match="zero, uniform"):
        env_throughput.make_actions("random", n=1, size=8, steps=1)


def test_timed_feeds_each_step_its_own_action(env_throughput):
    seen = []

    def fn(state, action):
        seen.append(action)
        return state + 1

    actions = [np.full(2, i) for i in range(4)]
    env_throughput.timed(fn, 0, actions, steps=3)
    assert [int(a[0]) for a in seen] == [0, 1, 2, 3]
    seen.clear()
    env_throughput.timed(fn, 0, actions[0], steps=3)  # one array: the same every step
    assert len(seen) == 4 and all(a is actions[0] for a in seen)
