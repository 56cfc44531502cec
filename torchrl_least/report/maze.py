"""The report's maze sections: where episodes end, where LEAST cut them, and the scores of the paper's trap.

Read from each maze run's ``eval_positions.csv`` (the final ``(x, y)`` of every evaluation
episode) and ``train_episodes.csv`` (every training episode's end, and whether LEAST cut it):

- :func:`maze_heatmaps_section`: the final positions of all evaluation episodes over training;
- :func:`maze_section`: per group the final success rate, path-based and L2 scores and the share
  of final evaluations ending in the trap (:mod:`torchrl_least.envs.maze_scores`); the end
  positions of the last 50 training episodes and of the final evaluations; where LEAST cut
  beside where the episodes it kept ended; and over training, the share of episodes cut beside
  the share ending in the trap. This is the paper's mechanism made visible: do the cuts fall in
  the dead end, early in the walk?
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from torchrl_least.analysis import get_pyplot, read_eval_positions, save_figure
from torchrl_least.report.cuts import active_frame
from torchrl_least.report.runs import Group, Run
from torchrl_least.report.tables import table
from torchrl_least.training.episode_log import read_train_episodes
from torchrl_least.training.evaluation import EVAL_POSITIONS_FILE

__all__ = ["LAST_TRAINING_EPISODES", "MAZE_FIGURES", "maze_heatmaps_section", "maze_section"]

LAST_TRAINING_EPISODES = 50
"""Training episodes per run whose end positions the end-position figure shows (the paper's figure)."""

MAZE_FIGURES = ("maze_heatmaps", "maze_end_positions", "maze_cuts", "maze_cuts_over_time")

_TIME_BINS = 20  # bins of the over-time figure, across each run's budget


def _maze_groups(groups: Sequence[Group]) -> list[tuple[Group, str]]:
    return [(group, group.task.removeprefix("pointmaze-")) for group in groups if group.task.startswith("pointmaze-")]


def _draw_maze(ax, size: str) -> list[float]:
    """Walls in grey and S / G on ``ax``; returns the extent ``[x0, x1, y0, y1]``."""
    from matplotlib.patches import Rectangle

    from torchrl_least.envs import DEAD_END_MAZES, cell_center, find_cell

    maze = DEAD_END_MAZES[size]
    rows, cols = len(maze), len(maze[0])
    extent = [-cols / 2, cols / 2, -rows / 2, rows / 2]
    for i, row in enumerate(maze):
        for j, cell in enumerate(row):
            if cell == 1:
                x, y = cell_center(size, (i, j))
                ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, color="0.6", zorder=0))
    for code, text in (("r", "S"), ("g", "G")):
        x, y = cell_center(size, find_cell(size, code))
        ax.text(x, y, text, ha="center", va="center", color="red", fontsize=11, weight="bold", zorder=3)
    ax.set_xlim(extent[:2])
    ax.set_ylim(extent[2:])
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_aspect("equal")
    return extent


def _heatmap(ax, size: str, xy: np.ndarray, title: str) -> None:
    extent = _draw_maze(ax, size)
    rows, cols = int(extent[3] * 2), int(extent[1] * 2)
    if len(xy):
        counts, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=[cols * 4, rows * 4], range=[extent[:2], extent[2:]])
        ax.imshow(np.ma.masked_equal(counts.T, 0), origin="lower", extent=extent, cmap="viridis", aspect="equal", zorder=1)
    ax.set_title(title, fontsize=9)


def maze_heatmaps_section(groups: Sequence[Group], out: Path) -> list[str]:
    """2-D histograms of the final (x, y) of the mazes' evaluation episodes, walls drawn, per group."""
    from torchrl_least.envs import find_cell, position_to_cell

    lines = ["## PointMaze final positions", ""]
    panels, rows = [], []
    for group, size in _maze_groups(groups):
        files = [run.path / EVAL_POSITIONS_FILE for run in group.runs if (run.path / EVAL_POSITIONS_FILE).exists()]
        if not files:
            continue
        xy = np.concatenate([read_eval_positions(path) for path in files])[:, 2:]
        panels.append((group, size, xy))
        in_goal = (position_to_cell(size, xy) == np.array(find_cell(size, "g"))).all(-1).mean()
        rows.append([group.task, group.label, len(files), len(xy), f"{100 * in_goal:.1f}%"])
    if not panels:
        return lines + ["No `eval_positions.csv` found (maze runs write it at each evaluation).", ""]
    plt = get_pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.0 * len(panels), 4.0), squeeze=False)
    for ax, (group, size, xy) in zip(axes[0], panels):
        _heatmap(ax, size, xy, f"{group.task}: {group.label} ({len(xy)} episodes)")
    fig.tight_layout()
    save_figure(fig, out / "maze_heatmaps.png")
    lines += ["Where the evaluation episodes ended: the final (x, y) of every evaluation episode over "
              "training, all seeds pooled (walls in grey, S start, G goal).", "", "![maze heatmaps](maze_heatmaps.png)", ""]
    return lines + table(["task", "group", "seeds", "episodes", "ended in the goal cell"], rows) + [""]


def _final_evaluation(run: Run) -> np.ndarray | None:
    """The ``(episodes, 2)`` end positions of the run's last evaluation (``None`` without the file)."""
    path = run.path / EVAL_POSITIONS_FILE
    if not path.exists():
        return None
    rows = read_eval_positions(path)
    return rows[rows[:, 0] == rows[:, 0].max(), 2:] if len(rows) else None


def _pooled(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros((0, 2))


def _mean_std_text(values: Sequence[float], fmt: str = "{:.1f}") -> str:
    values = [v for v in values if not math.isnan(v)]
    if not values:
        return "—"
    text = fmt.format(np.mean(values))
    return text if len(values) == 1 else f"{text} ± {fmt.format(np.std(values))}"


def maze_section(groups: Sequence[Group], out: Path) -> list[str]:
    """Success, path and L2 scores, the trap, end positions and LEAST's cuts on the mazes (module docstring)."""
    from torchrl_least.envs import maze_distance, normalized_score
    from torchrl_least.envs.maze_scores import in_trap, l2_score, trap_cells
    mazes = _maze_groups(groups)
    if not mazes:
        return []
    lines = ["## PointMaze: success, the trap, and where LEAST cut", ""]
    rows, end_panels, cut_panels, time_series = [], [], [], []
    for group, size in mazes:
        success, every_success, path_scores, l2_scores, trapped, train_trapped = [], [], [], [], [], []
        last_training, final_evals, cuts, kept, series = [], [], [], [], []
        for run in group.runs:
            values = run.scalars.get("eval/success")
            success.append(float(values[-1, 1]) if values is not None and len(values) else math.nan)
            every_success.append(float(values[:, 1].mean()) if values is not None and len(values) else math.nan)
            final = _final_evaluation(run)
            if final is not None:
                final_evals.append(final)
                path_scores.append(float(normalized_score(maze_distance(final, size), size).mean()))
                l2_scores.append(float(l2_score(final, size).mean()))
                trapped.append(float(in_trap(final, size).mean()))
            episodes = read_train_episodes(run.path)
            if episodes is None or not len(episodes["x"]):
                continue
            xy = np.stack([episodes["x"], episodes["y"]], 1)
            last_training.append(xy[-LAST_TRAINING_EPISODES:])
            train_trapped.append(float(in_trap(xy[-LAST_TRAINING_EPISODES:], size).mean()))
            after = episodes["frames"] > active_frame(run)
            cuts.append(np.column_stack([xy[episodes["cut"]], episodes["length"][episodes["cut"]]]))
            kept.append(xy[after & ~episodes["cut"]])
            total = float(run.config.get("collector.total_frames", episodes["frames"].max()))
            bins = np.minimum((episodes["frames"] / total * _TIME_BINS).astype(int), _TIME_BINS - 1)
            count = np.bincount(bins, minlength=_TIME_BINS).astype(float)
            with np.errstate(invalid="ignore", divide="ignore"):
                series.append((np.bincount(bins, weights=episodes["cut"], minlength=_TIME_BINS) / count,
                               np.bincount(bins, weights=in_trap(xy, size), minlength=_TIME_BINS) / count))
        rows.append([group.task, group.label, ", ".join(map(str, group.seeds)),
                     _mean_std_text([100 * s for s in success]), _mean_std_text([100 * s for s in every_success]),
                     _mean_std_text(path_scores), _mean_std_text(l2_scores),
                     _mean_std_text([100 * t for t in trapped]), _mean_std_text([100 * t for t in train_trapped])])
        end_panels.append((group, size, _pooled(last_training), _pooled(final_evals)))
        if group.least and cuts:
            cut_panels.append((group, size, np.concatenate(cuts), _pooled(kept)))
        if series:
            with warnings.catch_warnings():  # a bin no run has an episode in stays NaN (a gap in the curve)
                warnings.simplefilter("ignore", RuntimeWarning)
                cut_share, trap_share = np.nanmean([s[0] for s in series], 0), np.nanmean([s[1] for s in series], 0)
            time_series.append((group, cut_share, trap_share,
                                float(np.mean([active_frame(run) for run in group.runs])),
                                float(group.runs[0].config.get("collector.total_frames", 1))))
    trap = ", ".join(f"{group.task.removeprefix('pointmaze-')}: cells {trap_cells(size)}" for group, size in mazes[:1])
    lines += ["Final scores per run (its last evaluation), mean ± std over seeds: the success rate (evaluation "
              "episodes that reached the goal), the path-based score (progress along the maze's shortest path), "
              "and the L2 score 100 · clip(1 − d_L2(end, goal) / d_L2(start, goal), 0, 1), the straight-line "
              "scale on which a trapped agent sits near 60. The trap is the dead end under the goal: cells "
              f"close to the goal as the crow flies but far along the maze ({trap}).", ""]
    lines += table(["task", "group", "seed ids", "final success (%)", "success over all evaluations (%)",
                    "final path score", "final L2 score",
                    "final evals in the trap (%)", f"last {LAST_TRAINING_EPISODES} training episodes in the trap (%)"],
                   rows) + [""]
    _plot_end_positions(end_panels, out / "maze_end_positions.png")
    lines += [f"End positions of the last {LAST_TRAINING_EPISODES} training episodes of each run (top) and of each "
              "run's final evaluation (bottom), seeds pooled.", "", "![maze end positions](maze_end_positions.png)", ""]
    if cut_panels:
        _plot_cuts(cut_panels, out / "maze_cuts.png")
        lines += ["Where LEAST cut (crosses, coloured by the step of the cut) beside where the training episodes it "
                  "kept ended after its start (heatmap), seeds pooled.", "", "![maze cuts](maze_cuts.png)", ""]
    if time_series:
        _plot_over_time(time_series, out / "maze_cuts_over_time.png")
        lines += ["Over training: the share of training episodes LEAST cut (LEAST groups) beside the share of training "
                  "episodes that ended in the trap, per twentieth of the budget, mean over seeds (dotted: LEAST's start).",
                  "", "![cuts over time](maze_cuts_over_time.png)", ""]
    return lines


def _plot_end_positions(panels, path: Path) -> Path:
    plt = get_pyplot()
    fig, axes = plt.subplots(2, len(panels), figsize=(3.6 * len(panels), 7.2), squeeze=False)
    for column, (group, size, training, final) in enumerate(panels):
        _heatmap(axes[0, column], size, training, f"{group.label}: last training episodes ({len(training)})")
        _heatmap(axes[1, column], size, final, f"{group.label}: final evaluations ({len(final)})")
    fig.tight_layout()
    return save_figure(fig, path)


def _plot_cuts(panels, path: Path) -> Path:
    plt = get_pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.4 * len(panels), 4.0), squeeze=False)
    for ax, (group, size, cuts, kept) in zip(axes[0], panels):
        _heatmap(ax, size, kept, f"{group.task}: {group.label}\n{len(cuts)} cuts, {len(kept)} kept episodes")
        if len(cuts):
            points = ax.scatter(cuts[:, 0], cuts[:, 1], c=cuts[:, 2], cmap="autumn", marker="x", s=14, zorder=2)
            fig.colorbar(points, ax=ax, fraction=0.046, label="cut at step")
    fig.tight_layout()
    return save_figure(fig, path)


def _plot_over_time(series, path: Path) -> Path:
    plt = get_pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for group, cut_share, trap_share, start, total in series:
        x = (np.arange(_TIME_BINS) + 0.5) * total / _TIME_BINS
        line = ax.plot(x, trap_share, label=f"{group.label}: ended in the trap")[0]
        if group.least:
            ax.plot(x, cut_share, linestyle="--", color=line.get_color(), label=f"{group.label}: cut by LEAST")
            ax.axvline(start, linestyle=":", color=line.get_color())
    ax.set_xlabel("frames")
    ax.set_ylabel("share of training episodes")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
