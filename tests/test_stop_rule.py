"""StopRule: LEAST's rule on plain arrays, without an env, equal to the transform's decisions."""

from __future__ import annotations

import numpy as np
import pytest
from test_least_reference import L, NumpyLEAST, drive, make_stream

from torchrl_least import LEAST, StopRule

CONFIG = dict(start_frames=60, init_episodes=5, max_episodes=12, omega_scale=0.7, statistic="median",
              use_td_weight=True, clip="band", entropy_gamma=0.05, entropy_every=30, resize_step=2,
              noise_window=7, early_step=8)


def test_the_rule_on_arrays_takes_the_transforms_decisions():
    """Driven by hand (record, decide, finish, advance), the rule cuts where LEAST in an env step does."""
    q, td, terminate = make_stream(seed=11)
    steps_total, num_envs = q.shape
    transform = LEAST(None, max_episode_steps=L, **CONFIG)
    expected = drive(transform, NumpyLEAST(**CONFIG), q, td, terminate)["stop"]
    rule = StopRule(max_episode_steps=L, **CONFIG)
    rule.allocate(num_envs)
    step = np.zeros(num_envs, dtype=np.int64)
    stops = np.zeros_like(expected)
    for t in range(steps_total):
        values = np.stack([q[t], td[t], np.zeros(num_envs, np.float32)])
        rule.record(step, values, np.ones(num_envs, np.float32))
        ended = terminate[t] | (step + 1 >= L)
        stops[t] = stopped = rule.decide(step, values, ~ended)
        finished = stopped | ended
        if stopped.any():
            rule.count_cuts(stopped, step)
        if finished.any():
            rule.finish(finished, step, stopped)
        rule.advance(num_envs)
        step = np.where(finished, 0, step + 1)
    np.testing.assert_array_equal(stops, expected)
    assert rule.counters.num_cuts == transform.num_cuts == expected.sum() > 0
    assert rule.stop_rate == pytest.approx(transform.stop_rate)
    assert rule.reflection_set.active_size == transform.reflection_set.active_size


def test_the_rule_refuses_bad_options_naming_them():
    with pytest.raises(ValueError, match="clip must be one of"):
        StopRule(max_episode_steps=10, clip="wide")
    with pytest.raises(ValueError, match="init_episodes must be <= max_episodes"):
        StopRule(max_episode_steps=10, init_episodes=5, max_episodes=3)
    rule = StopRule(max_episode_steps=3, init_episodes=1)
    rule.allocate(1)
    with pytest.raises(ValueError, match="reached step 4 but max_episode_steps=3"):
        rule.record(np.array([3]), np.ones((3, 1), np.float32))
