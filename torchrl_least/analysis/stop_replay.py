"""The stop rule replayed on a reflection set's own episodes: how many it would cut, where, and how poor they are.

Why: the episodes of the set at LEAST's start define "typical"; a rule that cuts most of them is not
the paper's "stop the familiar poor trajectories" (``docs/design.md`` §3). Any change to the rule is
judged first by this replay (``results/diagnose_stop_rule.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torchrl_least.functional import (
    CLIP_MODES,
    STATISTICS,
    check_omega_band,
    column_summary,
    loss_ratio_weight,
    rule_threshold,
    stop_decision,
)

__all__ = [
    "SelfCuts",
    "self_cuts",
]

@dataclass(frozen=True)
class SelfCuts:
    """Where the stop rule would cut the episodes of a reflection set (:func:`self_cuts`)."""

    first_cut: np.ndarray
    """``(K,)`` first step each episode would be cut at, -1 where it never would be."""
    omega_above_one: np.ndarray
    """``(K,)`` whether ω > 1 (G below ``omega_scale`` × the column's median G) at that cut."""
    q_below_center: np.ndarray
    """``(K,)`` whether the episode's Q̂ was already below the column's center ε at that cut."""
    returns: np.ndarray
    """``(K,)`` the episodes' returns (NaN where the set did not store them)."""

    @property
    def cut(self) -> np.ndarray:
        """``(K,)`` whether the rule would cut each episode at all."""
        return self.first_cut >= 0

    def cut_fraction(self, before: int | None = None) -> float:
        """Share of the episodes cut at all (``before=None``) or at a step ``< before``."""
        cut = self.cut
        if before is not None:
            cut &= self.first_cut < before
        return float(cut.mean())

    def median_cut_step(self) -> float:
        """The lower median of the first-cut steps of the episodes cut (NaN if none is)."""
        steps = np.sort(self.first_cut[self.cut])
        return float(steps[(steps.size - 1) // 2]) if steps.size else math.nan

    def mean_returns(self) -> tuple[float, float]:
        """``(cut, kept)``: the mean return of the episodes the rule would cut and of the others.

        NaN for a side with no episode, or where the returns are unknown.
        """
        known = np.isfinite(self.returns)
        cut, kept = known & self.cut, known & ~self.cut
        return (float(self.returns[cut].mean()) if cut.any() else math.nan,
                float(self.returns[kept].mean()) if kept.any() else math.nan)


def self_cuts(
    q_history,
    td_error_history,
    lengths,
    returns=None,
    *,
    omega_scale: float = 0.5,
    statistic: str = "median",
    use_td_weight: bool = True,
    clip: str = "band",
    omega_band: tuple[float, float] = (0.25, 0.75),
) -> SelfCuts:
    """Replay LEAST's stop rule on the episodes of a reflection set against that set's own thresholds.

    A diagnostic of how aggressive the rule is on the data it is calibrated on: at step ``i`` of
    stored episode ``k`` it compares Q̂ ``q_history[k, i]`` with τ_i computed, as
    :class:`~torchrl_least.LEAST` does (the same :func:`~torchrl_least.functional.rule_threshold`),
    from the whole set's column statistics and the episode's own TD error
    ``td_error_history[k, i]``, at every step but the episode's last: that one ended the episode
    by itself (the replayed sets are those of LEAST's start, before any cut), and LEAST never
    cuts an episode that ends there. A rule that cuts a large share of the episodes that define
    "typical" cuts far more than the paper's "unpromising" ones; with ``returns`` the result
    also tells whether the episodes it would cut are the poor ones
    (:meth:`SelfCuts.mean_returns`). Each episode takes part in its own statistics (with
    ``K`` = 150 that moves a median by at most one rank).

    Args:
        q_history, td_error_history: ``(K, L)`` histories ``B_Q`` and ``B_G`` (entries at or
            after an episode's length are ignored; its last step is never a cut).
        lengths: ``(K,)`` episode lengths.
        returns: ``(K,)`` episode returns, or ``None`` (unknown: NaN).
        omega_scale, statistic, use_td_weight, clip, omega_band: as in :class:`~torchrl_least.LEAST`.

    Examples:
        >>> import numpy as np
        >>> q = np.array([[1.0, 5.0, 0.0], [2.0, 6.0, 0.0], [3.0, 1.0, 0.0]])
        >>> cuts = self_cuts(q, np.ones_like(q), np.array([3, 3, 3]), np.array([0.0, 9.0, 1.0]), use_td_weight=False)
        >>> cuts.first_cut.tolist()  # τ = the lower medians (2, 5): episode 0 at step 0, 2 at step 1
        [0, -1, 1]
        >>> cuts.mean_returns()
        (0.5, 9.0)
    """
    if clip not in CLIP_MODES:
        raise ValueError(f"clip must be one of {CLIP_MODES}, got {clip!r}")
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {STATISTICS}, got {statistic!r}")
    omega_band = check_omega_band(omega_band)
    q = np.asarray(q_history, dtype=np.float64)
    td_error = np.asarray(td_error_history, dtype=np.float64)
    lengths = np.asarray(lengths)
    if q.ndim != 2 or td_error.shape != q.shape:
        raise ValueError(f"q_history and td_error_history must be (K, L) arrays of one shape, got {q.shape} and {td_error.shape}")
    if lengths.shape != (q.shape[0],):
        raise ValueError(f"lengths must have shape ({q.shape[0]},), got {lengths.shape}")
    returns = np.full(q.shape[0], math.nan) if returns is None else np.asarray(returns, dtype=np.float64)
    if returns.shape != (q.shape[0],):
        raise ValueError(f"returns must have shape ({q.shape[0]},), got {returns.shape}")
    valid = np.arange(q.shape[1])[None, :] < lengths[:, None]
    td_error = np.where(valid, td_error, np.nan)  # B_G keeps no value past an episode's end
    # An episode's last step is its own end (a fall, the time limit), and LEAST never cuts there.
    can_stop = np.arange(q.shape[1])[None, :] < lengths[:, None] - 1
    q_center, q_min, q_max = (np.broadcast_to(stat[None, :], q.shape) for stat in column_summary(q, statistic))
    td_center = np.broadcast_to(column_summary(td_error, statistic)[0][None, :], q.shape)
    threshold = rule_threshold(
        q_center, q_min, q_max, td_center, td_error,
        omega_scale=omega_scale, use_td_weight=use_td_weight, clip=clip, omega_band=omega_band,
    )
    with np.errstate(invalid="ignore"):
        cut = stop_decision(q, threshold) & can_stop
        omega = loss_ratio_weight(td_center, td_error, omega_scale)
    rows = np.arange(q.shape[0])
    first = np.where(cut.any(axis=1), cut.argmax(axis=1), -1)
    at = np.maximum(first, 0)
    hit = first >= 0
    return SelfCuts(
        first_cut=first,
        omega_above_one=hit & (omega[rows, at] > 1),
        q_below_center=hit & (q[rows, at] < q_center[rows, at]),
        returns=returns,
    )
