"""Read the recipes' CSV logs and draw what people would rather look at than read.

The recipes log through TorchRL's ``CSVLogger``: one file per metric,
``<run>/<exp_name>/scalars/<group>/<name>.csv``, each line ``frame,value``. These helpers
find those files, put several seeds of one configuration on a common frame grid, and plot
learning curves as mean ± std over seeds.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

__all__ = ["read_scalars", "aligned_curves", "plot_learning_curves"]


def read_scalars(run_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every metric logged under ``run_dir``, as ``name -> (n, 2)`` arrays of ``(frame, value)``.

    A metric's name is its path below the ``scalars`` folder without ``.csv``
    (``"eval/episode_return"``). Rows are sorted by frame; a frame logged twice (a resumed run)
    keeps its last value.

    Raises:
        FileNotFoundError: if ``run_dir`` holds no ``scalars`` folder.
    """
    run_dir = Path(run_dir)
    folders = sorted(p for p in run_dir.rglob("scalars") if p.is_dir())
    if not folders:
        raise FileNotFoundError(f"no 'scalars' folder of a CSV log under {run_dir}")
    metrics: dict[str, np.ndarray] = {}
    for folder in folders:
        for path in sorted(folder.rglob("*.csv")):
            rows = np.loadtxt(path, delimiter=",", ndmin=2)
            if rows.size == 0:
                continue
            name = path.relative_to(folder).with_suffix("").as_posix()
            frames, index = np.unique(rows[::-1, 0], return_index=True)  # last value per frame
            metrics[name] = np.stack([frames, rows[::-1, 1][index]], axis=1)
    return metrics


def aligned_curves(runs: Sequence[Mapping[str, np.ndarray]], metric: str, num_points: int = 50):
    """``(frames, values)`` of ``metric`` over several runs, on a common frame grid.

    Each run is interpolated linearly on ``num_points`` frames spanning the range every run
    covers, so a mean and a std over seeds are meaningful. Runs missing the metric are skipped.

    Returns:
        ``frames`` of shape ``(num_points,)`` and ``values`` of shape ``(num_runs, num_points)``;
        both empty if no run has the metric.
    """
    curves = [run[metric] for run in runs if metric in run and len(run[metric])]
    if not curves:
        return np.zeros(0), np.zeros((0, 0))
    start = max(curve[0, 0] for curve in curves)
    end = min(curve[-1, 0] for curve in curves)
    frames = np.linspace(start, end, num_points) if end > start else np.array([end])
    values = np.stack([np.interp(frames, curve[:, 0], curve[:, 1]) for curve in curves])
    return frames, values


def plot_learning_curves(
    groups: Mapping[str, Sequence[Mapping[str, np.ndarray]]],
    metrics: Sequence[str],
    out_path: str | os.PathLike,
    title: str | None = None,
) -> Path:
    """One panel per metric, one mean ± std band per group (e.g. "SAC" vs "SAC+LEAST").

    Args:
        groups: ``label -> runs`` (each run as returned by :func:`read_scalars`).
        metrics: metric names, one panel each.
        out_path: the PNG to write (folders are created).
        title: the figure's title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(metrics), figsize=(4.5 * len(metrics), 3.6), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        for label, runs in groups.items():
            frames, values = aligned_curves(runs, metric)
            if values.size == 0:
                continue
            mean, std = values.mean(0), values.std(0)
            line = ax.plot(frames, mean, label=f"{label} (n={len(values)})")[0]
            ax.fill_between(frames, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        ax.set_title(metric)
        ax.set_xlabel("frames")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=120)
    plt.close(fig)
    return out_path
