"""The log readers and plots on small synthetic CSV logs."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_least.analysis import aligned_curves, plot_learning_curves, read_scalars


def write_run(root, name, frames, values):
    path = root / "exp" / "scalars" / f"{name}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        for frame, value in zip(frames, values):
            f.write(f"{frame},{value}\n")


def test_read_scalars_nested_names_sorted_last_value_wins(tmp_path):
    write_run(tmp_path, "eval/episode_return", [200, 100], [2.0, 1.0])
    write_run(tmp_path, "eval/episode_return", [200], [5.0])  # a resumed run logs frame 200 again
    metrics = read_scalars(tmp_path)
    np.testing.assert_array_equal(metrics["eval/episode_return"], [[100, 1.0], [200, 5.0]])
    with pytest.raises(FileNotFoundError, match="scalars"):
        read_scalars(tmp_path / "nowhere")


def test_aligned_curves_interpolate_on_the_common_range():
    runs = [{"m": np.array([[0, 0.0], [100, 10.0]])}, {"m": np.array([[50, 5.0], [150, 15.0]])}, {"other": None}]
    frames, values = aligned_curves(runs, "m", num_points=3)
    np.testing.assert_array_equal(frames, [50, 75, 100])
    np.testing.assert_allclose(values, [[5, 7.5, 10], [5, 7.5, 10]])
    assert aligned_curves(runs, "missing")[1].size == 0


def test_plot_learning_curves_writes_a_png(tmp_path):
    run = {"eval/score": np.array([[0, 1.0], [10, 2.0]])}
    out = plot_learning_curves({"A": [run, run], "B": [run]}, ["eval/score"], tmp_path / "fig" / "curves.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
