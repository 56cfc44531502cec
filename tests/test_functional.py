"""The pure maths of LEAST against hand-made values and a loop-based NumPy reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrl_least import functional as F


def lower_nanmedian(values: np.ndarray) -> np.ndarray:
    """Reference: lower median of the finite entries of each column, NaN if none."""
    out = np.full(values.shape[1], np.nan, dtype=values.dtype)
    for j in range(values.shape[1]):
        column = np.sort(values[~np.isnan(values[:, j]), j])
        if column.size:
            out[j] = column[(column.size - 1) // 2]
    return out


def test_column_summary_median_matches_loop_reference_and_torch():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(9, 40)).astype(np.float32)
    values[rng.random(values.shape) < 0.3] = np.nan
    values[:, 3] = np.nan  # a column no episode reached
    center, col_min, col_max = F.column_summary(values, "median")
    np.testing.assert_array_equal(center, lower_nanmedian(values))
    np.testing.assert_array_equal(center, torch.from_numpy(values).nanmedian(0).values.numpy())
    np.testing.assert_array_equal(col_min, np.where(np.isnan(values).all(0), np.nan, np.nanmin(
        np.where(np.isnan(values), np.inf, values), 0)))
    assert math.isnan(center[3]) and math.isnan(col_min[3]) and math.isnan(col_max[3])


def test_column_summary_mean_and_axis():
    values = np.array([[1.0, np.nan], [3.0, np.nan], [np.nan, np.nan]])
    center, col_min, col_max = F.column_summary(values, "mean")
    assert center[0] == 2.0 and col_min[0] == 1.0 and col_max[0] == 3.0
    assert np.isnan(center[1])
    stacked = np.stack([values, values * 10])  # (2, K, N), summary along K
    center, _, col_max = F.column_summary(stacked.swapaxes(0, 1), "median")
    assert center.shape == (2, 2) and center[1, 0] == 10.0 and col_max[1, 0] == 30.0


def test_column_summary_rejects_unknown_statistic():
    with pytest.raises(ValueError, match="statistic"):
        F.column_summary(np.zeros((2, 2)), "mode")


def test_loss_ratio_weight_floors_the_td_error():
    omega = F.loss_ratio_weight(np.array([2.0, 2.0]), np.array([4.0, 0.0]), omega_scale=0.5)
    assert omega[0] == pytest.approx(0.25)
    assert omega[1] == pytest.approx(0.5 * 2.0 / F.TINY_TD_ERROR)


def test_stop_threshold_eq2_sign_switch_and_clip():
    q_center = np.array([4.0, -4.0, 4.0, -4.0])
    omega = np.array([0.5, 0.5, 4.0, 0.1])
    np.testing.assert_allclose(F.stop_threshold(q_center, omega), [2.0, -8.0, 16.0, -40.0])
    clipped = F.stop_threshold(q_center, omega, q_min=np.full(4, -10.0), q_max=np.full(4, 10.0))
    np.testing.assert_allclose(clipped, [2.0, -8.0, 10.0, -10.0])
    np.testing.assert_array_equal(F.stop_threshold(q_center), q_center)  # Eq. 1


def test_stop_threshold_nan_bounds_or_zero_weight():
    assert np.isnan(F.stop_threshold(np.array([1.0]), np.array([1.0]), np.array([np.nan]), np.array([np.nan]))).all()
    # ω = 0 (a zero TD-error median) with ε < 0 gives a huge negative τ, which the clip brings to the minimum
    assert F.stop_threshold(np.array([-1.0]), np.array([0.0]), np.array([-3.0]), np.array([2.0]))[0] == -3.0


def test_band_on_hand_made_values_both_signs_zero_and_the_edges():
    band = (0.25, 0.75)
    # ε ≥ 0: τ = ω̃·ε with ω̃ = clip(ω, 0.25, 0.75)
    eps = np.array([4.0, 4.0, 4.0, 4.0, 4.0, 0.0, 0.0])
    omega = np.array([0.1, 0.25, 0.5, 0.75, 3.0, 0.1, 3.0])
    np.testing.assert_allclose(F.stop_threshold(eps, omega, omega_band=band), [1.0, 1.0, 2.0, 3.0, 3.0, 0.0, 0.0])
    # ε < 0 mirrors: τ = ε/ω̃ ∈ [ε/0.25, ε/0.75], always below ε
    neg = -eps[:5]
    np.testing.assert_allclose(F.stop_threshold(neg, omega[:5], omega_band=band), [-16.0, -16.0, -8.0, -16 / 3, -16 / 3])
    # exactly at each edge ω is unchanged, so the band and no clip agree
    for edge in band:
        assert F.stop_threshold(np.array([4.0]), np.array([edge]), omega_band=band)[0] == 4.0 * edge
        assert F.stop_threshold(np.array([-4.0]), np.array([edge]), omega_band=band)[0] == -4.0 / edge
    # NaN stays NaN; Q-only (omega=None) ignores the band
    assert np.isnan(F.stop_threshold(np.array([np.nan]), np.array([0.5]), omega_band=band)).all()
    assert np.isnan(F.stop_threshold(np.array([1.0]), np.array([np.nan]), omega_band=band)).all()
    np.testing.assert_array_equal(F.stop_threshold(eps, None, omega_band=band), eps)


def test_band_never_cuts_at_the_median_and_column_clip_can():
    # The failure of the first version: a familiar transition (small G, ω > 1) lifts τ above ε.
    eps, q_min, q_max = np.array([10.0]), np.array([2.0]), np.array([20.0])
    td_center, td_error = np.array([1.0]), np.array([0.1])  # ω = 0.5 · 1 / 0.1 = 5
    q_hat = np.array([9.9])  # 1 % below the median
    kwargs = dict(omega_scale=0.5, use_td_weight=True)
    column = F.rule_threshold(eps, q_min, q_max, td_center, td_error, clip="column", **kwargs)
    band = F.rule_threshold(eps, q_min, q_max, td_center, td_error, clip="band", **kwargs)
    assert column[0] == 20.0 and F.stop_decision(q_hat, column)[0]
    assert band[0] == 7.5 and not F.stop_decision(q_hat, band)[0]
    assert F.rule_threshold(eps, q_min, q_max, td_center, td_error, clip="none", **kwargs)[0] == 50.0
    # Q-only is τ = ε whatever the clip but the column's (which bounds ε by the column's range anyway)
    assert F.rule_threshold(eps, q_min, q_max, td_center, td_error, clip="band", use_td_weight=False)[0] == 10.0


@pytest.mark.parametrize("band, match", [
    ((0.0, 0.75), r"omega_band must lie in \(0, inf\)"), ((0.25, math.inf), r"\(0, inf\)"),
    ((-1.0, 0.5), r"\(0, inf\)"), ((0.8, 0.5), "low <= high"), ((0.5,), "pair"), ("ab", "pair"),
    (None, "pair"),
])
def test_check_omega_band_rejects_bad_bands(band, match):
    with pytest.raises(ValueError, match=match):
        F.check_omega_band(band)


def test_rule_threshold_rejects_an_unknown_clip():
    with pytest.raises(ValueError, match="clip must be one of"):
        F.rule_threshold(np.ones(1), np.ones(1), np.ones(1), np.ones(1), np.ones(1), clip="median_fraction")


def test_stop_decision_never_stops_on_nan_or_inf():
    q = np.array([0.0, np.nan, -np.inf, 0.0])
    threshold = np.array([1.0, 1.0, 1.0, np.nan])
    assert F.stop_decision(q, threshold).tolist() == [True, False, False, False]


@pytest.mark.parametrize("stop_rate", [0.0, 0.1, 0.3, 0.5, 0.8, 1.0])
def test_adaptive_sigma_matches_eq_noise(stop_rate):
    sigma_min, sigma_max = 0.1, 0.3
    expected = max(sigma_max / (1 + math.exp(-stop_rate * 10 + 5)), sigma_min)
    assert F.adaptive_sigma(stop_rate, sigma_min, sigma_max).item() == pytest.approx(min(expected, sigma_max))


def test_adaptive_sigma_landmarks():
    assert F.adaptive_sigma(0.0, 0.1, 0.3).item() == pytest.approx(0.1)
    assert F.adaptive_sigma(0.5, 0.0, 0.3).item() == pytest.approx(0.15)
    assert F.adaptive_sigma(1.0, 0.1, 0.3).item() == pytest.approx(0.3 / (1 + math.exp(-5)))


def test_histogram_entropy_by_hand():
    rng = np.random.default_rng(1)
    values = rng.normal(size=500).astype(np.float32)
    edges = np.linspace(values.min(), values.max(), 17)
    counts = np.array([((values >= lo) & ((values < hi) | (hi == edges[-1]))).sum()
                       for lo, hi in zip(edges[:-1], edges[1:])])
    p = counts[counts > 0] / counts.sum()
    with_nan = np.concatenate([values, [np.nan, np.inf]]).astype(np.float32)
    assert F.histogram_entropy(with_nan, bins=16) == pytest.approx(-(p * np.log(p)).sum(), rel=1e-5)


def test_histogram_entropy_degenerate_cases_are_zero():
    assert F.histogram_entropy(np.full(10, 3.0)) == 0.0
    assert F.histogram_entropy(np.full(10, np.nan)) == 0.0
    assert F.histogram_entropy(np.arange(64.0), bins=4) == pytest.approx(math.log(4))
