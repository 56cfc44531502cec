"""Pure maths of LEAST: the stop threshold, the loss-ratio weight, the noise schedule.

Every function here is stateless and works on tensors of any batch shape, so it can be
checked against a NumPy reference (see ``tests/test_functional.py``).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "column_center",
    "column_range",
    "loss_ratio_weight",
    "stop_threshold",
    "stop_decision",
    "adaptive_sigma",
    "histogram_entropy",
]

#: Floor for the TD-error magnitude in the loss ratio, so a transition the critic fits
#: exactly does not produce an infinite weight.
TINY_TD_ERROR = 1e-8


def column_center(values: Tensor, statistic: str = "median") -> Tensor:
    """Per-column central tendency of a ``(K, N)`` history, ignoring NaN entries.

    ``"median"`` is the *lower* median (``torch.nanmedian``): with an even number of
    entries it returns the smaller of the two middle values, so the threshold is always
    a Q-value some stored episode actually had. A column with no finite entry gives NaN.

    Args:
        values: ``(K, N)`` tensor, NaN marks an empty slot.
        statistic: ``"median"`` (the paper) or ``"mean"`` (the ablation of Fig. q_line).
    """
    if statistic == "median":
        return torch.nanmedian(values, dim=0).values
    if statistic == "mean":
        return torch.nanmean(values, dim=0)
    raise ValueError(f"statistic must be 'median' or 'mean', got {statistic!r}")


def column_range(values: Tensor) -> tuple[Tensor, Tensor]:
    """Per-column ``(min, max)`` of a ``(K, N)`` history, ignoring NaN; NaN where empty."""
    empty = torch.isnan(values)
    col_min = values.masked_fill(empty, math.inf).amin(dim=0)
    col_max = values.masked_fill(empty, -math.inf).amax(dim=0)
    no_entry = empty.all(dim=0)
    nan = torch.full_like(col_min, math.nan)
    return torch.where(no_entry, nan, col_min), torch.where(no_entry, nan, col_max)


def loss_ratio_weight(
    td_error_center: Tensor, td_error: Tensor, omega_scale: float = 0.5
) -> Tensor:
    """ω_i = omega_scale · center(B_G[:, i]) / max(G_i, tiny) (the paper's learning-potential weight).

    ``omega_scale`` is the paper's "scale of loss ratio ω" (Appendix B, default 0.5):
    with G_i at the historical median the threshold becomes ``omega_scale · ε_i``.
    """
    return omega_scale * td_error_center / td_error.clamp_min(TINY_TD_ERROR)


def stop_threshold(
    q_center: Tensor,
    omega: Tensor | None = None,
    q_min: Tensor | None = None,
    q_max: Tensor | None = None,
) -> Tensor:
    """τ_i of Eq. 2: ``ω·ε`` if ``ε ≥ 0`` else ``ε/ω``, clipped to ``[q_min, q_max]``.

    With ``omega=None`` this is the Q-only rule of Eq. 1 (τ = ε). Clipping to the
    column's range is Appendix B's guard against extreme weights; pass ``q_min=q_max=None``
    to disable it.
    """
    if omega is None:
        threshold = q_center
    else:
        threshold = torch.where(q_center >= 0, omega * q_center, q_center / omega)
    if q_min is not None and q_max is not None:
        # torch.clamp propagates NaN bounds as NaN, which is what "no threshold" must be.
        threshold = torch.maximum(torch.minimum(threshold, q_max), q_min)
    return threshold


def stop_decision(q: Tensor, threshold: Tensor) -> Tensor:
    """Stop where ``Q̂ < τ``; any NaN (no threshold, non-finite Q̂) means "go on"."""
    return (q < threshold) & torch.isfinite(q) & torch.isfinite(threshold)


def adaptive_sigma(
    stop_rate: Tensor | float,
    sigma_min: float,
    sigma_max: float,
    temperature: float = 10.0,
    offset: float = 5.0,
) -> Tensor:
    """Eq. noise: ``σ = clamp(σ̄ / (1 + exp(−β·temperature + offset)), σ*, σ̄)``.

    With the defaults, β = 0 gives σ* (the algorithm's own noise), β = 0.5 gives σ̄/2
    and β = 1 gives about σ̄.
    """
    stop_rate = torch.as_tensor(stop_rate, dtype=torch.get_default_dtype())
    sigma = sigma_max * torch.sigmoid(stop_rate * temperature - offset)
    return sigma.clamp(min=sigma_min, max=sigma_max)


def histogram_entropy(values: Tensor, bins: int = 32) -> Tensor:
    """Shannon entropy (nats) of a fixed-bin histogram of the finite entries of ``values``.

    The bins span the entries' own range, so the entropy measures how spread the
    reflection set is relative to itself (0 when every entry is equal or there are none).
    """
    finite = values[torch.isfinite(values)]
    if finite.numel() == 0:
        return torch.zeros((), dtype=values.dtype, device=values.device)
    low, high = finite.min(), finite.max()
    if low == high:
        return torch.zeros((), dtype=values.dtype, device=values.device)
    counts = torch.histc(finite, bins=bins, min=float(low), max=float(high))
    probs = counts / counts.sum()
    probs = probs[probs > 0]
    return -(probs * probs.log()).sum()
