"""Figures: learning curves of several seeds on a common frame grid, and writing PNGs headless."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from torchrl_least.analysis.statistics import group_curve

__all__ = [
    "get_pyplot",
    "plot_curve_grid",
    "plot_learning_curves",
    "save_figure",
]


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
    return plot_curve_grid([(metric, metric, groups) for metric in metrics], out_path, ncols=len(metrics), title=title)


def plot_curve_grid(
    panels: Sequence[tuple[str, str, Mapping[str, Sequence[Mapping[str, np.ndarray]]]]],
    out_path: str | os.PathLike,
    ncols: int = 3,
    title: str | None = None,
    ylabels: Mapping[str, str] | None = None,
) -> Path:
    """A grid of panels, each one metric's mean ± std over seeds for several groups.

    Args:
        panels: ``(panel title, metric, label -> runs)`` per panel, filled row by row.
        out_path: the PNG to write (folders are created).
        ncols: panels per row.
        title: the figure's title.
        ylabels: ``metric -> y-axis label`` (default: the metric's name).
    """
    plt = get_pyplot()
    if not panels:
        raise ValueError("panels must hold at least one (title, metric, groups) panel")
    ncols = max(1, min(ncols, len(panels)))
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.5 * nrows), squeeze=False)
    colours: dict[str, str] = {}  # one colour per group label across all panels
    for _, _, groups in panels:
        for label in groups:
            colours.setdefault(label, f"C{len(colours) % 10}")
    for ax, (panel_title, metric, groups) in zip(axes.flat, panels):
        for label, runs in groups.items():
            frames, values = group_curve(runs, metric)
            if values.size == 0:
                continue
            mean, std = values.mean(0), values.std(0)
            ax.plot(frames, mean, color=colours[label], label=f"{label} (n={len(values)})")
            ax.fill_between(frames, mean - std, mean + std, color=colours[label], alpha=0.2)
        ax.set_title(panel_title, fontsize=10)
        ax.set_xlabel("frames")
        ax.set_ylabel((ylabels or {}).get(metric, metric), fontsize=9)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, out_path)


def save_figure(fig, out_path: str | os.PathLike) -> Path:
    """Writes ``fig`` as a PNG at ``out_path`` (folders created), closes it, returns the path."""
    plt = get_pyplot()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path


def get_pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
