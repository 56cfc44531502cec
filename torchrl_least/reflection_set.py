"""The reflection sets B_Q and B_G: per-step Q̂ and TD-error histories of recent episodes."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from torchrl_least.functional import column_center, column_range, histogram_entropy

__all__ = ["ReflectionSet", "ColumnStatistics"]


class ColumnStatistics(NamedTuple):
    """Statistics of the active reflection set at the requested intra-episode steps."""

    q_center: Tensor
    q_min: Tensor
    q_max: Tensor
    td_error_center: Tensor


class ReflectionSet(nn.Module):
    """Ring buffers ``B_Q`` and ``B_G`` (``max_episodes × max_episode_steps``) of recent episodes.

    Every finished episode is pushed newest first. The *active* set, on which every
    statistic is computed, is the ``active_size`` most recent episodes; its size moves
    between ``init_episodes`` and ``max_episodes`` with the entropy rule of §3.2.3
    (:meth:`resize`).

    Fill rule (footnote of Eq. 1, resolved in DESIGN §3): positions after an episode's
    end are filled in ``B_Q`` with the column minimum over the stored episodes (and the
    episodes pushed with it) at that step, so an episode cut early lowers, never raises,
    later thresholds. In ``B_G`` they stay NaN and the median ignores them. A step no
    stored episode has reached stays NaN in both and has no threshold.

    Args:
        max_episodes: capacity of the ring buffers (the largest active size).
        max_episode_steps: ``L``, the length of the longest episode.
        init_episodes: ``K``, the initial active size and the smallest one.
        resize_step: ``h``, how many episodes one entropy decision adds or removes.
        device: where the histories live.

    Examples:
        >>> import torch
        >>> rs = ReflectionSet(max_episodes=4, max_episode_steps=3, init_episodes=2)
        >>> rs.push(torch.tensor([[1.0, 2.0, 3.0]]), torch.ones(1, 3), torch.tensor([3]))
        >>> rs.push(torch.tensor([[5.0, 0.0, 0.0]]), torch.ones(1, 3), torch.tensor([1]))
        >>> rs.num_stored, rs.num_active
        (2, 2)
        >>> rs.q_history[1]  # the episode cut after one step is filled with column minima
        tensor([5., 2., 3.])
        >>> rs.statistics(torch.tensor([0, 2])).q_center  # lower median
        tensor([1., 3.])
    """

    def __init__(
        self,
        max_episodes: int,
        max_episode_steps: int,
        init_episodes: int,
        resize_step: int = 10,
        device: torch.device | str | None = None,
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
        self.register_buffer(
            "history",
            torch.full((2, max_episodes, max_episode_steps), math.nan, device=device),
        )
        self.register_buffer(
            "episode_lengths", torch.zeros(max_episodes, dtype=torch.long, device=device)
        )
        self.num_stored = 0
        self.write_index = 0  # the slot the next episode goes into
        self.active_size = init_episodes
        self._active_rows: Tensor | None = None

    # -- views ---------------------------------------------------------------------------
    @property
    def q_history(self) -> Tensor:
        """``B_Q`` in storage order (use :meth:`active_rows` for the newest-first order)."""
        return self.history[0]

    @property
    def td_error_history(self) -> Tensor:
        """``B_G`` in storage order."""
        return self.history[1]

    @property
    def num_active(self) -> int:
        """How many episodes the statistics use: ``min(num_stored, active_size)``."""
        return min(self.num_stored, self.active_size)

    def active_rows(self) -> Tensor:
        """Storage rows of the active episodes, newest first."""
        if self._active_rows is None:
            newest = self.write_index - 1
            offsets = torch.arange(self.num_active, device=self.history.device)
            self._active_rows = (newest - offsets) % self.max_episodes
        return self._active_rows

    # -- updates -------------------------------------------------------------------------
    def push(self, q_traces: Tensor, td_error_traces: Tensor, lengths: Tensor) -> None:
        """Store ``n`` finished episodes (``(n, L)`` traces, ``(n,)`` lengths), newest last.

        Entries at or after an episode's length are ignored and replaced by the fill rule.
        """
        if q_traces.ndim != 2 or q_traces.shape[1] != self.max_episode_steps:
            raise ValueError(
                f"q_traces must have shape (n, {self.max_episode_steps}), got {tuple(q_traces.shape)}"
            )
        if td_error_traces.shape != q_traces.shape:
            raise ValueError(
                f"td_error_traces must have the shape of q_traces {tuple(q_traces.shape)}, "
                f"got {tuple(td_error_traces.shape)}"
            )
        num_new = q_traces.shape[0]
        if num_new == 0:
            return
        if lengths.shape != (num_new,):
            raise ValueError(f"lengths must have shape ({num_new},), got {tuple(lengths.shape)}")
        if num_new > self.max_episodes:  # only the newest fit
            q_traces, td_error_traces = q_traces[-self.max_episodes :], td_error_traces[-self.max_episodes :]
            lengths = lengths[-self.max_episodes :]
            num_new = self.max_episodes
        device = self.history.device
        q_traces = q_traces.to(device)
        td_error_traces = td_error_traces.to(device)
        lengths = lengths.to(device)
        steps = torch.arange(self.max_episode_steps, device=device)
        past_end = steps >= lengths.unsqueeze(-1)
        q_traces = q_traces.masked_fill(past_end, math.nan)
        td_error_traces = td_error_traces.masked_fill(past_end, math.nan)
        if past_end.any():
            stored_q = self.q_history[: self.num_stored] if self.num_stored < self.max_episodes else self.q_history
            column_min, _ = column_range(torch.cat([stored_q, q_traces], dim=0))
            q_traces = torch.where(past_end, column_min.expand_as(q_traces), q_traces)
        rows = (self.write_index + torch.arange(num_new, device=device)) % self.max_episodes
        self.history[0, rows] = q_traces
        self.history[1, rows] = td_error_traces
        self.episode_lengths[rows] = lengths
        self.write_index = (self.write_index + num_new) % self.max_episodes
        self.num_stored = min(self.num_stored + num_new, self.max_episodes)
        self._active_rows = None

    def resize(self, delta: int) -> int:
        """Grow (``delta > 0``) or shrink the active size, within ``[init_episodes, max_episodes]``.

        Returns the new active size.
        """
        new_size = min(max(self.active_size + delta, self.init_episodes), self.max_episodes)
        if new_size != self.active_size:
            self.active_size = new_size
            self._active_rows = None
        return new_size

    # -- statistics ------------------------------------------------------------------------
    def statistics(self, steps: Tensor, statistic: str = "median") -> ColumnStatistics:
        """Center of ``B_Q`` and ``B_G`` and range of ``B_Q`` at each of ``steps`` (``(N,)`` long)."""
        # Columns first (max_episodes × N), then rows: never copies an L-wide slice.
        columns = self.history.index_select(2, steps).index_select(1, self.active_rows())
        num_active = columns.shape[1]
        centers = column_center(columns.transpose(0, 1).reshape(num_active, -1), statistic)
        q_center, td_error_center = centers.view(2, -1)
        q_min, q_max = column_range(columns[0])
        return ColumnStatistics(q_center, q_min, q_max, td_error_center)

    def entropy(self, bins: int = 32) -> Tensor:
        """H(B_Q) of the active set: entropy of a ``bins``-bin histogram of its entries."""
        return histogram_entropy(self.q_history.index_select(0, self.active_rows()), bins=bins)

    # -- state -----------------------------------------------------------------------------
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
        self._active_rows = None


def _check_positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
