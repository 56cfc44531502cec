"""The report's replay-buffer quadrants: the share of transitions with low or high Q̂ and TD error (the paper's data figure)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from torchrl_least.analysis import (
    QUADRANTS,
    get_pyplot,
    quadrant_fractions,
    read_snapshot,
    save_figure,
)
from torchrl_least.report.runs import Group, Run, by_task, vanilla_of
from torchrl_least.report.tables import _mean_std, table
from torchrl_least.training.snapshots import SNAPSHOT_GLOB

__all__ = [
    "quadrants_section",
    "snapshot_means",
    "snapshot_paths",
]


def snapshot_paths(run: Run) -> dict[int, Path]:
    """The run's ``least_snapshot_<frame>.npz`` files by frame (empty when it wrote none)."""
    found = {}
    for path in run.path.glob(SNAPSHOT_GLOB):
        try:
            found[int(path.stem.rsplit("_", 1)[1])] = path
        except ValueError:
            continue
    return found


_QUADRANT_COLOURS = ("white", "tab:blue", "tab:orange", "black")


def quadrants_section(groups: Sequence[Group], out: Path, frame: int | None = None) -> list[str]:
    """The replay-buffer quadrants of Q̂ and TD error at one snapshot frame, LEAST vs vanilla."""
    lines = ["## Replay-buffer quadrants (Q̂ vs TD error)", ""]
    panels, rows = [], []
    for task, task_groups in by_task(groups).items():
        with_snapshots = [(g, [snapshot_paths(run) for run in g.runs]) for g in task_groups]
        with_snapshots = [(g, snaps) for g, snaps in with_snapshots if any(snaps)]
        if not with_snapshots:
            continue
        chosen = _snapshot_frame([set().union(*snaps) for _, snaps in with_snapshots], frame)
        loaded = {g.label: [read_snapshot(s[chosen]) for s in snaps if chosen in s] for g, snaps in with_snapshots}
        loaded = {label: snaps for label, snaps in loaded.items() if snaps}
        for group, _ in with_snapshots:
            if group.label not in loaded:
                continue
            reference = _split_reference(group, [g for g, _ in with_snapshots if g.label in loaded], groups)
            splits = snapshot_means(loaded[reference])
            fractions = np.array([quadrant_fractions(s["q"], s["td_error"], *splits) for s in loaded[group.label]])
            panels.append((task, group.label, loaded[group.label], splits, fractions.mean(0), reference))
            rows.append([task, group.label, f"{chosen:,}", len(fractions), reference,
                         *[_mean_std(fractions[:, i]) for i in range(len(QUADRANTS))]])
    if not panels:
        return lines + ["No `least_snapshot_<frame>.npz` found: run with `logger.snapshot_frames=[...]`.", ""]
    _plot_quadrants(panels, out / "replay_quadrants.png")
    lines += ["Each snapshot holds Q̂ and TD error of the last (up to 100k) collected transitions — what a "
              "replay buffer of that size holds — each computed with the critic at collection time "
              "(vanilla runs: the same value hook on their own critic). As in the paper, every group of a "
              "task is split at the means of Q̂ and of the TD error of a LEAST group's snapshot (column "
              "\"split by\"); white = low Q̂ / low TD error (little to learn), blue = low Q̂ / high TD "
              "error, orange = high Q̂ / low TD error, black = high / high. "
              "Fractions: mean ± std over seeds.", "", "![replay quadrants](replay_quadrants.png)", ""]
    return lines + table(["task", "group", "frame", "seeds", "split by", *QUADRANTS], rows) + [""]


def _snapshot_frame(frame_sets: Sequence[set[int]], requested: int | None) -> int:
    """The snapshot frame of a task: ``requested`` if every group has it, else the latest they all have.

    With no frame common to all groups, the latest frame any group has.
    """
    common = set.intersection(*frame_sets)
    if requested is not None and requested in common:
        return requested
    return max(common) if common else max(set.union(*frame_sets))


def _split_reference(group: Group, with_snapshots: Sequence[Group], groups: Sequence[Group]) -> str:
    """The group whose snapshot means split ``group``'s: the paper splits both agents at the LEAST agent's.

    A LEAST group splits at its own means; a vanilla group at those of the LEAST group it is
    compared with (else the task's first LEAST group with a snapshot, else its own).
    """
    if group.least:
        return group.label
    least = [g for g in with_snapshots if g.least]
    paired = [g for g in least if vanilla_of(g, groups) is group]
    return (paired or least or [group])[0].label


def snapshot_means(snapshots: Sequence[Mapping[str, np.ndarray]]) -> tuple[float, float]:
    """The means of Q̂ and of the TD error over the finite pairs of ``snapshots`` (pooled)."""
    q = np.concatenate([s["q"] for s in snapshots])
    td_error = np.concatenate([s["td_error"] for s in snapshots])
    finite = np.isfinite(q) & np.isfinite(td_error)
    return float(q[finite].mean()), float(td_error[finite].mean())


def _plot_quadrants(panels, path: Path, max_points: int = 20_000) -> Path:
    plt = get_pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8), squeeze=False)
    rng = np.random.default_rng(0)
    for ax, (task, label, snaps, (q_split, g_split), fractions, _) in zip(axes[0], panels):
        q = np.concatenate([s["q"] for s in snaps])
        g = np.concatenate([s["td_error"] for s in snaps])
        keep = np.flatnonzero(np.isfinite(q) & np.isfinite(g))
        if keep.size > max_points:
            keep = rng.choice(keep, max_points, replace=False)
        q, g = q[keep], g[keep]
        colour = np.array(_QUADRANT_COLOURS)[2 * (q >= q_split) + (g >= g_split)]
        ax.set_facecolor("0.85")  # white points must show
        ax.scatter(q, g, s=3, c=colour, edgecolors="none")
        ax.axvline(q_split, color="0.4", lw=0.8)
        ax.axhline(g_split, color="0.4", lw=0.8)
        corners = ((0.03, 0.03, "left", "bottom"), (0.03, 0.97, "left", "top"),
                   (0.97, 0.03, "right", "bottom"), (0.97, 0.97, "right", "top"))
        for (x, y, ha, va), fraction in zip(corners, fractions):
            ax.text(x, y, f"{100 * fraction:.1f}%", transform=ax.transAxes, ha=ha, va=va, fontsize=9,
                    bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
        ax.set_title(f"{task}: {label}", fontsize=9)
        ax.set_xlabel("Q̂")
        ax.set_ylabel("TD error")
    fig.tight_layout()
    return save_figure(fig, path)
