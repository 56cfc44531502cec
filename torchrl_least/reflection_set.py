"""The reflection sets B_Q and B_G: per-step Q̂ and TD-error histories of recent episodes."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from torchrl_least.functional import STATISTICS, column_summary, histogram_entropy

__all__ = ["ReflectionSet", "ColumnStatistics"]

#: Columns whose statistics are computed together when a step first asks for one of them.
STATISTICS_BLOCK = 32


class ColumnStatistics(NamedTuple):
    """Statistics of the active reflection set at the requested intra-episode steps (NumPy)."""

    q_center: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    td_error_center: np.ndarray


class ReflectionSet(nn.Module):
    """Ring buffers ``B_Q`` and ``B_G`` (``max_episodes × max_episode_steps``) of recent episodes.

    Every finished episode is pushed newest first. The *active* set, on which every
    statistic is computed, is the ``active_size`` most recent episodes; its size moves
    between ``init_episodes`` and ``max_episodes`` with the entropy rule of §3.2.3
    (:meth:`resize`, driven by :class:`~torchrl_least.LEAST`).

    Fill rule (footnote of Eq. 1, resolved in docs/design.md §3): positions after an episode's
    end are filled in ``B_Q`` with the column minimum over the stored episodes (and the
    episodes pushed with it) at that step, so an episode cut early lowers, never raises,
    later thresholds. In ``B_G`` they stay NaN and the median ignores them. A step no
    stored episode has reached stays NaN in both and has no threshold.

    The statistics of a column are computed once per change of the set, a block of
    :data:`STATISTICS_BLOCK` columns at a time, and cached: the set only changes when an
    episode is pushed or the active size moves, while the rule asks for a column at every
    env step. Write to the set through :meth:`push`, :meth:`resize` and ``load_state_dict``
    only (writing into :attr:`history` directly leaves stale statistics).

    The histories are torch buffers (``state_dict`` saves them) that always live on the
    CPU: they are small (``2 × max_episodes × L`` floats), and the per-step lookups run
    as NumPy operations on views of them, which is several times cheaper than torch
    kernel dispatch for a handful of numbers. Moving the module to another device is a
    no-op for them.

    Args:
        max_episodes: capacity of the ring buffers (the largest active size).
        max_episode_steps: ``L``, the length of the longest episode.
        init_episodes: ``K``, the initial active size and the smallest one.
        resize_step: ``h``, how many episodes one entropy decision adds or removes.

    Examples:
        >>> import numpy as np
        >>> rs = ReflectionSet(max_episodes=4, max_episode_steps=3, init_episodes=2)
        >>> rs.push(np.array([[1.0, 2.0, 3.0]]), np.ones((1, 3)), np.array([3]))
        >>> rs.push(np.array([[5.0, 0.0, 0.0]]), np.ones((1, 3)), np.array([1]))
        >>> rs.num_stored, rs.num_active
        (2, 2)
        >>> rs.q_history[rs.active_rows()[0]]  # the episode cut after one step, filled
        tensor([5., 2., 3.])
        >>> rs.statistics(np.array([0, 2])).q_center  # lower median
        array([1., 3.], dtype=float32)
    """

    def __init__(
        self,
        max_episodes: int,
        max_episode_steps: int,
        init_episodes: int,
        resize_step: int = 10,
    ) -> None:
        super().__init__()
        _check_positive_int("max_episodes", max_episodes)
        _check_positive_int("max_episode_steps", max_episode_steps)
        _check_positive_int("init_episodes", init_episodes)
        _check_positive_int("resize_step", resize_step)
        if init_episodes > max_episodes:
            raise ValueError(
                f"init_episodes must be <= max_episodes, got init_episodes={init_episodes} "
                f"and max_episodes={max_episodes}"
            )
        self.max_episodes = max_episodes
        self.max_episode_steps = max_episode_steps
        self.init_episodes = init_episodes
        self.resize_step = resize_step
        # One tensor for both sets, so a step's lookup is a single gather:
        # history[0] is B_Q, history[1] is B_G.
        self.register_buffer("history", torch.full((2, max_episodes, max_episode_steps), math.nan))
        self._history = self.history.numpy()  # the view every lookup goes through
        self.register_buffer("episode_lengths", torch.zeros(max_episodes, dtype=torch.long))
        # Each stored episode's return (NaN where unknown): not used by the rule, kept so that
        # a replay of the rule can tell the returns of the episodes it would cut from the rest.
        self.register_buffer("episode_returns", torch.full((max_episodes,), math.nan))
        self.num_stored = 0
        self.write_index = 0  # the slot the next episode goes into
        self.active_size = init_episodes
        self._active_rows: np.ndarray | slice | None = None
        # statistic -> ((4, L) table of q_center, q_min, q_max, td_error_center; the valid blocks)
        self._statistics_cache: dict[str, tuple[np.ndarray, set[int]]] = {}

    def _changed(self) -> None:
        """Forget what depends on the stored episodes or the active size."""
        self._active_rows = None
        self._statistics_cache.clear()

    def _apply(self, fn, recurse=True):
        # The histories stay on the CPU (see the class docstring).
        if fn(torch.zeros(())).device.type != "cpu":
            return self
        super()._apply(fn, recurse)
        self._history = self.history.numpy()
        self._changed()
        return self

    # -- views ---------------------------------------------------------------------------
    @property
    def q_history(self) -> torch.Tensor:
        """``B_Q`` in storage order (index with :meth:`active_rows` for the active set)."""
        return self.history[0]

    @property
    def td_error_history(self) -> torch.Tensor:
        """``B_G`` in storage order."""
        return self.history[1]

    @property
    def num_active(self) -> int:
        """How many episodes the statistics use: ``min(num_stored, active_size)``."""
        return min(self.num_stored, self.active_size)

    def active_rows(self) -> np.ndarray:
        """Storage rows of the active episodes, newest first."""
        offsets = np.arange(self.num_active)
        return (self.write_index - 1 - offsets) % self.max_episodes

    def _active_index(self) -> np.ndarray | slice:
        """Rows of the active set as cheaply as possible: a slice whenever they are contiguous."""
        if self._active_rows is None:
            start = (self.write_index - self.num_active) % self.max_episodes
            if start + self.num_active <= self.max_episodes:
                self._active_rows = slice(start, start + self.num_active)
            else:
                self._active_rows = self.active_rows()
        return self._active_rows

    # -- updates -------------------------------------------------------------------------
    def push(self, q_traces, td_error_traces, lengths, returns=None) -> None:
        """Store ``n`` finished episodes (``(n, L)`` traces, ``(n,)`` lengths), the last one newest.

        Entries at or after an episode's length are ignored and replaced by the fill rule.
        ``returns`` (``(n,)``, optional) are the episodes' returns, stored beside their
        lengths for diagnostics (NaN when not given).
        """
        q_traces = np.asarray(q_traces, dtype=np.float32)
        td_error_traces = np.asarray(td_error_traces, dtype=np.float32)
        lengths = np.asarray(lengths)
        if q_traces.ndim != 2 or q_traces.shape[1] != self.max_episode_steps:
            raise ValueError(
                f"q_traces must have shape (n, {self.max_episode_steps}), got {q_traces.shape}"
            )
        if td_error_traces.shape != q_traces.shape:
            raise ValueError(
                f"td_error_traces must have the shape of q_traces {q_traces.shape}, got {td_error_traces.shape}"
            )
        num_new = q_traces.shape[0]
        if lengths.shape != (num_new,):
            raise ValueError(f"lengths must have shape ({num_new},), got {lengths.shape}")
        if returns is None:
            returns = np.full(num_new, math.nan, dtype=np.float32)
        returns = np.asarray(returns, dtype=np.float32)
        if returns.shape != (num_new,):
            raise ValueError(f"returns must have shape ({num_new},), got {returns.shape}")
        if num_new == 0:
            return
        past_end = np.arange(self.max_episode_steps) >= lengths[:, None]
        q_traces = np.where(past_end, np.nan, q_traces)
        td_error_traces = np.where(past_end, np.nan, td_error_traces)
        if past_end.any():
            # only the columns after the shortest episode's end need a minimum; fmin skips NaN
            first = int(lengths.min())
            pool = np.concatenate([self._history[0, : self.num_stored, first:], q_traces[:, first:]])
            column_min = np.fmin.reduce(pool, axis=0)
            q_traces[:, first:] = np.where(past_end[:, first:], column_min, q_traces[:, first:])
        if num_new > self.max_episodes:  # only the newest fit
            q_traces, td_error_traces = q_traces[-self.max_episodes :], td_error_traces[-self.max_episodes :]
            lengths, returns = lengths[-self.max_episodes :], returns[-self.max_episodes :]
            num_new = self.max_episodes
        rows = (self.write_index + np.arange(num_new)) % self.max_episodes
        history = self._history
        history[0, rows] = q_traces
        history[1, rows] = td_error_traces
        self.episode_lengths.numpy()[rows] = lengths
        self.episode_returns.numpy()[rows] = returns
        self.write_index = (self.write_index + num_new) % self.max_episodes
        self.num_stored = min(self.num_stored + num_new, self.max_episodes)
        self._changed()

    def resize(self, delta: int) -> int:
        """Grow (``delta > 0``) or shrink the active size, within ``[init_episodes, max_episodes]``.

        Returns the new active size.
        """
        new_size = min(max(self.active_size + delta, self.init_episodes), self.max_episodes)
        if new_size != self.active_size:
            self.active_size = new_size
            self._changed()
        return new_size

    # -- statistics ------------------------------------------------------------------------
    def statistics(self, steps, statistic: str = "median") -> ColumnStatistics:
        """Center of ``B_Q`` and ``B_G`` and range of ``B_Q`` at each of ``steps`` (``(N,)`` ints)."""
        table = self.statistics_table(steps, statistic)
        return ColumnStatistics(table[0], table[1], table[2], table[3])

    def statistics_table(self, steps, statistic: str = "median") -> np.ndarray:
        """:meth:`statistics` as one ``(4, N)`` array: rows q_center, q_min, q_max, td_error_center.

        The per-step path of LEAST: a lookup in the cached table, whose missing blocks are
        computed first (see the class docstring).
        """
        steps = np.asarray(steps)
        cached = self._statistics_cache.get(statistic)
        if cached is None:
            if statistic not in STATISTICS:
                raise ValueError(f"statistic must be one of {STATISTICS}, got {statistic!r}")
            cached = self._statistics_cache[statistic] = (
                np.full((4, self.max_episode_steps), math.nan, dtype=np.float32),
                set(),
            )
        table, valid = cached
        missing = {step // STATISTICS_BLOCK for step in steps.reshape(-1).tolist()} - valid
        for block in missing:
            self._compute_block(table, block, statistic)
            valid.add(block)
        try:
            return table[:, steps]
        except IndexError:
            raise IndexError(f"steps must lie in [0, {self.max_episode_steps}), got {steps}") from None

    def _compute_block(self, table: np.ndarray, block: int, statistic: str) -> None:
        # Always whole, aligned blocks: a column's statistics never depend on which step asked.
        start = block * STATISTICS_BLOCK
        stop = min(start + STATISTICS_BLOCK, self.max_episode_steps)
        if start < 0 or start >= self.max_episode_steps:
            raise IndexError(f"steps must lie in [0, {self.max_episode_steps}), got a step in block {block}")
        if self.num_active == 0:  # nothing stored: no statistics (the table holds NaN)
            table[:, start:stop] = math.nan
            return
        columns = self._history[:, self._active_index(), start:stop]  # (2, K, width)
        center, col_min, col_max = column_summary(columns.swapaxes(0, 1), statistic)
        table[:, start:stop] = center[0], col_min[0], col_max[0], center[1]

    def entropy(self, bins: int = 32) -> float:
        """H(B_Q) of the active set: entropy of a ``bins``-bin histogram of its entries."""
        return histogram_entropy(self._history[0, self._active_index()], bins=bins)

    # -- state -----------------------------------------------------------------------------
    # The NumPy view of ``history`` must follow the tensor: a copy (deepcopy, pickle: a
    # ParallelEnv worker, ``torch.save(module)``) or ``load_state_dict(..., assign=True)`` gives
    # a new tensor, and a view of the old one would take the pushes while the state saves NaN.
    def __getstate__(self) -> dict[str, Any]:
        return {key: value for key, value in self.__dict__.items() if key != "_history"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        self._history = self.history.numpy()
        self._changed()

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._history = self.history.numpy()
        self._changed()

    def get_extra_state(self) -> dict[str, Any]:
        return {
            "num_stored": self.num_stored,
            "write_index": self.write_index,
            "active_size": self.active_size,
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self.num_stored = int(state["num_stored"])
        self.write_index = int(state["write_index"])
        self.active_size = int(state["active_size"])
        self._changed()


def _check_positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
