"""Pure maths of LEAST: column statistics, the stop threshold, the loss ratio, the noise schedule.

The per-step functions work on NumPy arrays (CPU tensors convert without a copy): a
decision is a dozen element-wise operations on a handful of numbers per env, and NumPy
dispatches them several times faster than torch kernels on the CPU, which is what keeps
LEAST far below one gradient update per step. :func:`adaptive_sigma` runs on the policy's
side and stays in torch. Every function is stateless and checked against hand-made
values and a loop-based reference in ``tests/``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "CLIP_MODES",
    "DEFAULT_OMEGA_BAND",
    "STATISTICS",
    "TINY_TD_ERROR",
    "check_omega_band",
    "clip_omega",
    "column_summary",
    "loss_ratio_weight",
    "rule_threshold",
    "stop_threshold",
    "stop_decision",
    "adaptive_sigma",
    "histogram_entropy",
]

#: Floor for the TD-error magnitude in the loss ratio, so a transition the critic fits
#: exactly does not produce an infinite weight.
TINY_TD_ERROR = 1e-8

STATISTICS = ("median", "mean")
"""The column statistics LEAST can center its thresholds on."""

CLIP_MODES = ("band", "column", "none")
"""How the stop threshold is bounded (docs/design.md §3 step 4): ``"band"`` clips ω to ``omega_band``
before Eq. 2 (the default), ``"column"`` clips τ to the step's ``[min, max]`` of ``B_Q`` (the
first version's rule, kept as an ablation), ``"none"`` leaves Eq. 2 unbounded."""

DEFAULT_OMEGA_BAND = (0.25, 0.75)
"""Appendix B's ``0.25 · median Q`` / ``0.75 · median Q`` bounds, written as a clip of ω."""


def column_summary(values: np.ndarray, statistic: str = "median") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(center, min, max)`` along axis 0 of a ``(K, ...)`` history, ignoring NaN entries.

    ``"median"`` is the *lower* median: with an even number of entries it returns the
    smaller of the two middle values, so a threshold is always a value some stored
    episode had (as ``torch.nanmedian``). ``"mean"`` is the ablation of Fig. q_line.
    A column with no finite entry gives NaN for all three.

    Examples:
        >>> import numpy as np
        >>> history = np.array([[1.0, np.nan], [4.0, np.nan], [2.0, np.nan], [3.0, np.nan]])
        >>> column_summary(history)
        (array([ 2., nan]), array([ 1., nan]), array([ 4., nan]))
    """
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {STATISTICS}, got {statistic!r}")
    values = np.asarray(values)
    trailing = values.shape[1:]
    flat = values.reshape(values.shape[0], -1)
    ordered = np.sort(flat, axis=0)  # NaN sort last
    count = flat.shape[0] - np.isnan(flat).sum(axis=0)
    last = np.maximum(count, 1) - 1  # an empty column reads row 0, which is NaN
    columns = np.arange(flat.shape[1])
    col_min, col_max = ordered[0], ordered[last, columns]
    if statistic == "median":
        center = ordered[last // 2, columns]
    else:
        with np.errstate(invalid="ignore", divide="ignore"):
            center = np.nansum(flat, axis=0) / count
    return center.reshape(trailing), col_min.reshape(trailing), col_max.reshape(trailing)


def loss_ratio_weight(td_error_center, td_error, omega_scale: float = 0.5) -> np.ndarray:
    """ω_i = omega_scale · center(B_G[:, i]) / max(G_i, tiny): the paper's learning-potential weight.

    ``omega_scale`` is the paper's "scale of loss ratio ω" (Appendix B, default 0.5):
    with G_i at the historical median the threshold becomes ``omega_scale · ε_i``.
    """
    return omega_scale * np.asarray(td_error_center) / np.maximum(td_error, TINY_TD_ERROR)


def check_omega_band(omega_band, name: str = "omega_band") -> tuple[float, float]:
    """``omega_band`` as a ``(low, high)`` float pair with ``0 < low <= high < inf``, or a ValueError naming ``name``."""
    try:
        low, high = (float(bound) for bound in omega_band)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (low, high) pair of numbers, got {omega_band!r}") from None
    if not (0.0 < low < math.inf and 0.0 < high < math.inf):
        raise ValueError(f"{name} must lie in (0, inf), got {omega_band!r}")
    if low > high:
        raise ValueError(f"{name} must have low <= high, got {omega_band!r}")
    return low, high


def clip_omega(omega, omega_band=DEFAULT_OMEGA_BAND) -> np.ndarray:
    """ω̃ = ω clipped to ``omega_band``: the band of docs/design.md §3 (NaN stays NaN).

    Through Eq. 2 this bounds τ to ``[low·ε, high·ε]`` when ``ε ≥ 0`` and to
    ``[ε/low, ε/high]`` when ``ε < 0``: a cut always needs Q̂ below the step's center by
    at least ``1 − high`` of its magnitude, however familiar the transition.

    Examples:
        >>> import numpy as np
        >>> clip_omega(np.array([0.1, 0.5, 3.0]))
        array([0.25, 0.5 , 0.75])
    """
    low, high = omega_band
    return np.minimum(np.maximum(omega, low), high)  # np.clip's wrapper costs more than the two ufuncs


def stop_threshold(q_center, omega=None, q_min=None, q_max=None, omega_band=None) -> np.ndarray:
    """τ_i of Eq. 2: ``ω̃·ε`` if ``ε ≥ 0`` else ``ε/ω̃``, optionally clipped to ``[q_min, q_max]``.

    ``ω̃`` is ``omega`` clipped to ``omega_band`` (the default ``clip="band"`` rule of
    docs/design.md §3), or ``omega`` itself when ``omega_band`` is ``None``. With ``omega=None``
    this is the Q-only rule of Eq. 1 (τ = ε; no band). ``q_min`` / ``q_max`` clip τ to the
    column's range (``clip="column"``, the first version's rule); leave them out to
    disable it. NaN anywhere gives NaN: no threshold.

    Examples:
        >>> import numpy as np
        >>> stop_threshold(np.array([4.0, -4.0]), np.array([0.5, 0.5]))
        array([ 2., -8.])
        >>> stop_threshold(np.array([4.0, -4.0]), np.array([4.0, 0.1]), np.array([-5.0, -5.0]), np.array([5.0, 5.0]))
        array([ 5., -5.])
        >>> stop_threshold(np.array([4.0, -4.0]), np.array([4.0, 0.1]), omega_band=(0.25, 0.75))
        array([  3., -16.])
    """
    q_center = np.asarray(q_center)
    if omega is None:
        threshold = q_center
    else:
        if omega_band is not None:
            omega = clip_omega(omega, omega_band)
        # ω·ε where ε ≥ 0, then ε/ω where ε < 0 (NaN ε is neither, and stays NaN): a fix-up of
        # the few negative entries costs fewer NumPy calls per step than a where over both.
        threshold = np.asarray(np.multiply(omega, q_center))
        negative = q_center < 0
        if negative.any():
            shape = threshold.shape
            if negative.shape != shape or np.shape(omega) != shape:  # broadcast inputs (never in LEAST's step)
                negative, q_center, omega = (np.broadcast_to(array, shape) for array in (negative, q_center, omega))
            # ω is floored like G so that ε/ω stays finite (ω = 0 only if every stored G was 0).
            threshold[negative] = q_center[negative] / np.maximum(omega[negative], TINY_TD_ERROR)
    if q_min is not None and q_max is not None:
        threshold = np.minimum(np.maximum(threshold, q_min), q_max)  # propagates NaN bounds
    return threshold


def rule_threshold(
    q_center,
    q_min,
    q_max,
    td_error_center,
    td_error,
    *,
    omega_scale: float = 0.5,
    use_td_weight: bool = True,
    clip: str = "band",
    omega_band=DEFAULT_OMEGA_BAND,
) -> np.ndarray:
    """τ of LEAST's whole rule (docs/design.md §3) from a step's column statistics and its TD error.

    The one place the options meet: ``use_td_weight=False`` is Eq. 1 (τ = ε, no ω and so no
    band, though ``clip="column"`` still bounds it), otherwise Eq. 2 with ω from
    :func:`loss_ratio_weight` and the ``clip`` mode of :data:`CLIP_MODES`. Both the
    transform and :func:`torchrl_least.analysis.self_cuts` call it, so the replay of the
    rule on stored episodes is the rule itself.

    Examples:
        >>> import numpy as np
        >>> eps, lo, hi, g_center = np.array([4.0]), np.array([1.0]), np.array([6.0]), np.array([1.0])
        >>> rule_threshold(eps, lo, hi, g_center, np.array([0.1]))  # ω = 5 → 0.75 in the band
        array([3.])
        >>> rule_threshold(eps, lo, hi, g_center, np.array([0.1]), clip="column")  # ω·ε = 20 → max 6
        array([6.])
    """
    if clip not in CLIP_MODES:
        raise ValueError(f"clip must be one of {CLIP_MODES}, got {clip!r}")
    omega = loss_ratio_weight(td_error_center, td_error, omega_scale) if use_td_weight else None
    if clip == "column":
        return stop_threshold(q_center, omega, q_min, q_max)
    return stop_threshold(q_center, omega, omega_band=omega_band if clip == "band" else None)


def stop_decision(q, threshold) -> np.ndarray:
    """Stop where ``Q̂ < τ``; a NaN threshold or a non-finite Q̂ means "go on"."""
    q = np.asarray(q)
    return np.isfinite(q) & (q < threshold)


def adaptive_sigma(
    stop_rate: Tensor | float,
    sigma_min: float,
    sigma_max: float,
    temperature: float = 10.0,
    offset: float = 5.0,
) -> Tensor:
    """Eq. noise: ``σ = clamp(σ̄ / (1 + exp(−β·temperature + offset)), σ*, σ̄)``, in torch.

    With the defaults, β = 0.5 gives σ̄/2 and β = 1 gives about σ̄. β = 0 (no recent
    episode cut early, as at every step before LEAST is active) gives σ* exactly: the
    sigmoid's floor σ̄/(1 + e^offset) (0.0013 for SAC's σ̄ = 0.2) would otherwise add noise to
    an algorithm whose σ* is 0 before LEAST has cut anything, and a LEAST run would part
    from its vanilla twin from the first action.
    """
    stop_rate = torch.as_tensor(stop_rate, dtype=torch.get_default_dtype())
    sigma = (sigma_max * torch.sigmoid(stop_rate * temperature - offset)).clamp(min=sigma_min, max=sigma_max)
    return torch.where(stop_rate > 0, sigma, torch.as_tensor(sigma_min, dtype=sigma.dtype))


def histogram_entropy(values, bins: int = 32) -> float:
    """Shannon entropy (nats) of a ``bins``-bin histogram of the finite entries of ``values``.

    The bins span the entries' own range, so the entropy measures how spread the
    reflection set is relative to itself (0 when every entry is equal or there are none).
    """
    values = np.asarray(values)
    finite = values[np.isfinite(values)]
    if finite.size == 0 or finite.min() == finite.max():
        return 0.0
    counts, _ = np.histogram(finite, bins=bins, range=(finite.min(), finite.max()))
    probs = counts[counts > 0] / counts.sum()
    return float(-(probs * np.log(probs)).sum())
