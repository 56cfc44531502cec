"""The pure maths of LEAST against hand-made values and a NumPy reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrl_least import functional as F


def lower_nanmedian(values: np.ndarray) -> np.ndarray:
    """NumPy reference: lower median of the finite entries of each column, NaN if none."""
    out = np.full(values.shape[1], np.nan, dtype=values.dtype)
    for j in range(values.shape[1]):
        column = np.sort(values[~np.isnan(values[:, j]), j])
        if column.size:
            out[j] = column[(column.size - 1) // 2]
    return out


def test_column_center_median_matches_numpy_lower_median():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(9, 40)).astype(np.float32)
    values[rng.random(values.shape) < 0.3] = np.nan
    values[:, 3] = np.nan  # a column no episode reached
    got = F.column_center(torch.from_numpy(values), "median").numpy()
    np.testing.assert_array_equal(got, lower_nanmedian(values))
    assert math.isnan(got[3])


def test_column_center_mean_and_range_ignore_nan():
    values = torch.tensor([[1.0, math.nan], [3.0, math.nan], [math.nan, math.nan]])
    torch.testing.assert_close(F.column_center(values, "mean")[0], torch.tensor(2.0))
    col_min, col_max = F.column_range(values)
    assert col_min[0] == 1.0 and col_max[0] == 3.0
    assert math.isnan(col_min[1]) and math.isnan(col_max[1])


def test_column_center_rejects_unknown_statistic():
    with pytest.raises(ValueError, match="statistic"):
        F.column_center(torch.zeros(2, 2), "mode")


def test_loss_ratio_weight_floors_the_td_error():
    omega = F.loss_ratio_weight(torch.tensor([2.0, 2.0]), torch.tensor([4.0, 0.0]), omega_scale=0.5)
    assert omega[0] == pytest.approx(0.25)
    assert omega[1] == pytest.approx(0.5 * 2.0 / F.TINY_TD_ERROR)


def test_stop_threshold_eq2_sign_switch_and_clip():
    q_center = torch.tensor([4.0, -4.0, 4.0, -4.0])
    omega = torch.tensor([0.5, 0.5, 4.0, 0.1])
    unclipped = F.stop_threshold(q_center, omega)
    torch.testing.assert_close(unclipped, torch.tensor([2.0, -8.0, 16.0, -40.0]))
    clipped = F.stop_threshold(q_center, omega, q_min=torch.full((4,), -10.0), q_max=torch.full((4,), 10.0))
    torch.testing.assert_close(clipped, torch.tensor([2.0, -8.0, 10.0, -10.0]))
    # Eq. 1: the Q-only rule is the center itself.
    torch.testing.assert_close(F.stop_threshold(q_center), q_center)


def test_stop_threshold_nan_bounds_give_no_threshold():
    nan = torch.tensor([math.nan])
    assert torch.isnan(F.stop_threshold(torch.tensor([1.0]), torch.tensor([1.0]), nan, nan)).all()


def test_stop_decision_never_stops_on_nan_or_inf():
    q = torch.tensor([0.0, math.nan, -math.inf, 0.0])
    threshold = torch.tensor([1.0, 1.0, 1.0, math.nan])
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


def test_histogram_entropy_matches_numpy():
    rng = np.random.default_rng(1)
    values = rng.normal(size=500).astype(np.float32)
    counts, _ = np.histogram(values.astype(np.float64), bins=16, range=(values.min(), values.max()))
    p = counts[counts > 0] / counts.sum()
    expected = -(p * np.log(p)).sum()
    with_nan = torch.from_numpy(np.concatenate([values, [np.nan, np.inf]]).astype(np.float32))
    assert F.histogram_entropy(with_nan, bins=16).item() == pytest.approx(expected, rel=1e-5)


def test_histogram_entropy_degenerate_cases_are_zero():
    assert F.histogram_entropy(torch.full((10,), 3.0)).item() == 0.0
    assert F.histogram_entropy(torch.full((10,), math.nan)).item() == 0.0
    uniform = torch.arange(64.0)
    assert F.histogram_entropy(uniform, bins=4).item() == pytest.approx(math.log(4))
