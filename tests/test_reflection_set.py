"""ReflectionSet: pushes, the fill rule, the ring, the active set and its state."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrl_least import ReflectionSet


def push_one(rs: ReflectionSet, q: list[float], length: int | None = None, td: float = 1.0) -> None:
    length = len(q) if length is None else length
    trace = torch.full((1, rs.max_episode_steps), math.nan)
    trace[0, : len(q)] = torch.tensor(q)
    rs.push(trace, torch.full_like(trace, td), torch.tensor([length]))


def test_fill_rule_uses_column_minimum_and_leaves_td_empty():
    rs = ReflectionSet(max_episodes=5, max_episode_steps=4, init_episodes=1)
    push_one(rs, [1.0, 2.0, 3.0, 4.0])
    push_one(rs, [9.0, 0.5, 7.0, 8.0])
    push_one(rs, [5.0], length=1)  # cut after one step
    newest = rs.active_rows()[0]
    torch.testing.assert_close(rs.q_history[newest], torch.tensor([5.0, 0.5, 3.0, 4.0]))
    assert torch.isnan(rs.td_error_history[newest, 1:]).all()
    assert rs.episode_lengths[newest] == 1


def test_steps_no_episode_reached_have_no_threshold():
    rs = ReflectionSet(max_episodes=3, max_episode_steps=5, init_episodes=1)
    push_one(rs, [1.0, 2.0], length=2)
    stats = rs.statistics(torch.tensor([1, 4]))
    assert stats.q_center[0] == 2.0
    assert np.isnan(stats.q_center[1]) and np.isnan(stats.td_error_center[1])
    assert np.isnan(stats.q_min[1]) and np.isnan(stats.q_max[1])


def test_ring_keeps_newest_and_active_set_is_most_recent():
    rs = ReflectionSet(max_episodes=3, max_episode_steps=1, init_episodes=2)
    for value in [1.0, 2.0, 3.0, 4.0, 5.0]:
        push_one(rs, [value])
    assert rs.num_stored == 3
    assert rs.q_history[rs.active_rows(), 0].tolist() == [5.0, 4.0]
    # lower median of {4, 5} is 4; the oldest stored (3) is outside the active set
    stats = rs.statistics(torch.tensor([0]))
    assert stats.q_center.item() == 4.0 and stats.q_min.item() == 4.0 and stats.q_max.item() == 5.0
    assert rs.resize(+5) == 3
    assert rs.statistics(torch.tensor([0])).q_min.item() == 3.0
    assert rs.resize(-10) == 2


def test_vectorised_push_of_several_episodes_with_wrap():
    rs = ReflectionSet(max_episodes=4, max_episode_steps=3, init_episodes=4)
    traces = torch.arange(18.0).view(6, 3)
    rs.push(traces, traces + 100, torch.tensor([3, 3, 3, 3, 3, 1]))
    assert rs.num_stored == 4
    rows = rs.active_rows()
    # newest first: episodes 5, 4, 3, 2 of the batch; episode 5 was cut after one step
    assert rs.q_history[rows, 0].tolist() == [15.0, 12.0, 9.0, 6.0]
    # column minima over what was stored and everything pushed with it (episode 0 included)
    assert rs.q_history[rows[0], 1:].tolist() == [1.0, 2.0]


def test_statistics_of_several_steps_at_once():
    rs = ReflectionSet(max_episodes=4, max_episode_steps=2, init_episodes=3)
    for q, td in [([1.0, 10.0], 1.0), ([2.0, 20.0], 2.0), ([3.0, 30.0], 3.0)]:
        push_one(rs, q, td=td)
    stats = rs.statistics(torch.tensor([1, 0, 1]))
    assert stats.q_center.tolist() == [20.0, 2.0, 20.0]
    assert stats.td_error_center.tolist() == [2.0, 2.0, 2.0]
    assert stats.q_max.tolist() == [30.0, 3.0, 30.0]
    mean = rs.statistics(torch.tensor([0]), statistic="mean")
    assert mean.q_center.item() == pytest.approx(2.0)


def test_state_dict_round_trip():
    rs = ReflectionSet(max_episodes=4, max_episode_steps=3, init_episodes=2)
    for value in [1.0, 2.0, 3.0, 4.0, 5.0]:
        push_one(rs, [value, value + 1], length=2)
    rs.resize(1)
    restored = ReflectionSet(max_episodes=4, max_episode_steps=3, init_episodes=2)
    restored.load_state_dict(rs.state_dict())
    assert (restored.num_stored, restored.write_index, restored.active_size) == (4, 1, 3)
    steps = torch.tensor([0, 1, 2])
    for a, b in zip(rs.statistics(steps), restored.statistics(steps)):
        np.testing.assert_array_equal(a, b)
    assert restored.entropy() == pytest.approx(rs.entropy())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(max_episodes=2, max_episode_steps=3, init_episodes=3), "init_episodes must be <= max_episodes"),
        (dict(max_episodes=0, max_episode_steps=3, init_episodes=1), "max_episodes"),
        (dict(max_episodes=2, max_episode_steps=2.5, init_episodes=1), "max_episode_steps"),
        (dict(max_episodes=2, max_episode_steps=3, init_episodes=1, resize_step=0), "resize_step"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ReflectionSet(**kwargs)


def test_push_checks_shapes():
    rs = ReflectionSet(max_episodes=2, max_episode_steps=3, init_episodes=1)
    with pytest.raises(ValueError, match="q_traces"):
        rs.push(torch.zeros(1, 4), torch.zeros(1, 4), torch.tensor([4]))


@pytest.mark.parametrize("statistic", ["median", "mean"])
def test_cached_statistics_follow_every_change_of_the_set(statistic):
    """The per-block cache never serves statistics of a set that has since changed."""
    from torchrl_least.functional import column_summary
    from torchrl_least.reflection_set import STATISTICS_BLOCK

    steps_per_episode = 2 * STATISTICS_BLOCK + 5  # three blocks, the last one partial
    rs = ReflectionSet(max_episodes=6, max_episode_steps=steps_per_episode, init_episodes=3, resize_step=2)
    rng = np.random.default_rng(0)
    all_steps = np.arange(steps_per_episode)

    def from_scratch():
        columns = rs.history.numpy()[:, rs.active_rows()]  # (2, K, L), newest first
        center, low, high = column_summary(columns.swapaxes(0, 1), statistic)
        return np.stack([center[0], low[0], high[0], center[1]])

    def check(steps):
        expected = from_scratch()[:, steps]
        np.testing.assert_allclose(rs.statistics_table(steps, statistic), expected, rtol=1e-6, equal_nan=True)

    def push(length):
        q = rng.normal(size=(1, steps_per_episode)).astype(np.float32)
        rs.push(q, np.abs(q) + 0.1, np.array([length]))

    push(steps_per_episode)
    check(np.array([0, 40]))  # caches two blocks
    for length in (10, steps_per_episode, 3, 50, steps_per_episode, 1, 60):  # wraps the ring
        push(length)
        check(np.array([0, 40, 66]))
        check(all_steps)
    assert rs.resize(2) == 5
    check(all_steps)
    assert rs.resize(-2) == 3
    check(np.array([1]))
    restored = ReflectionSet(max_episodes=6, max_episode_steps=steps_per_episode, init_episodes=3, resize_step=2)
    restored.statistics_table(all_steps, statistic)  # caches the empty set's NaN statistics
    restored.load_state_dict(rs.state_dict())
    np.testing.assert_array_equal(restored.statistics_table(all_steps, statistic),
                                  rs.statistics_table(all_steps, statistic))


def test_statistics_reject_steps_outside_the_episode():
    rs = ReflectionSet(max_episodes=2, max_episode_steps=4, init_episodes=1)
    push_one(rs, [1.0, 2.0, 3.0, 4.0])
    with pytest.raises(IndexError, match=r"\[0, 4\)"):
        rs.statistics(np.array([4]))
    with pytest.raises(IndexError, match=r"\[0, 4\)"):
        rs.statistics(np.array([-1]))
    with pytest.raises(ValueError, match="statistic must be one of"):
        rs.statistics(np.array([0]), statistic="mode")
