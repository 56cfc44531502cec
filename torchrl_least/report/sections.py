"""The report's sections: each draws its figure (when there is data) and returns its markdown lines.

Every section takes the groups of :func:`~torchrl_least.report.runs.group_runs` and the output
folder; a section without data says what it needs instead of drawing an empty figure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_least.analysis import (
    QUADRANTS,
    IQMEstimate,
    get_pyplot,
    group_curve,
    iqm_interval,
    normalize_scores,
    plot_curve_grid,
    quadrant_fractions,
    read_eval_positions,
    read_snapshot,
    sample_efficiency,
    save_figure,
)
from torchrl_least.report.runs import Group, Run, by_task, final_score, score_metric, show_value, vanilla_of
from torchrl_least.training.metrics import EVAL_POSITIONS_FILE, SNAPSHOT_GLOB

__all__ = [
    "FIGURES",
    "fau_section",
    "final_scores_section",
    "learning_curves_section",
    "least_stats_section",
    "maze_heatmaps_section",
    "noise_schedule_section",
    "quadrants_section",
    "sample_efficiency_section",
    "table",
]

FIGURES = ("learning_curves", "sample_efficiency", "final_scores", "noise_schedule", "least_stats",
           "replay_quadrants", "maze_heatmaps", "critic_fau")
"""The PNGs the sections may write (``<name>.png`` in the output folder)."""


def _fmt(value: float, digits: int = 3) -> str:
    """A number for a table: 3 significant digits, ``—`` for NaN."""
    if value is None or not np.isfinite(value):
        return "—"
    return f"{value:.{digits}g}" if abs(value) < 1e5 else f"{value:.3e}"


def _frames(value: float) -> str:
    """Frames with thousands separators, ``not reached`` for NaN."""
    return "not reached" if not np.isfinite(value) else f"{value:,.0f}"


def _mean_std(values) -> str:
    """``mean ± std`` of the finite values (one value: itself; none: ``—``)."""
    values = np.asarray([v for v in values if np.isfinite(v)], dtype=np.float64)
    if values.size == 0:
        return "—"
    return f"{_fmt(values.mean())} ± {_fmt(values.std())}" if values.size > 1 else _fmt(values[0])


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """A markdown table's lines."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]


def learning_curves_section(groups: Sequence[Group], out: Path) -> list[str]:
    """Mean ± std over seeds of each task's evaluation score, one panel per task."""
    lines = ["## Learning curves", ""]
    panels = [(task, score_metric(task), {g.label: g.scalars for g in task_groups})
              for task, task_groups in by_task(groups).items()]
    panels = [panel for panel in panels if any(group_curve(runs, panel[1])[1].size for runs in panel[2].values())]
    if not panels:
        return lines + ["No evaluation scores were logged (`logger.eval_every`).", ""]
    plot_curve_grid(panels, out / "learning_curves.png", ylabels={"eval/normalized_score": "score (0-100)",
                                                                   "eval/episode_return": "return"})
    lines += ["Evaluation score (deterministic policy, `logger.eval_episodes` episodes) over training frames, "
              "mean ± std over seeds.", "", "![learning curves](learning_curves.png)", ""]
    rows = []
    for group in groups:
        metric = score_metric(group.task)
        frames, values = group_curve(group.scalars, metric)
        if values.size == 0:
            continue
        rows.append([group.task, group.label, len(group.runs), f"{frames[-1]:,.0f}",
                     _mean_std([final_score(run, metric) for run in group.runs]), _fmt(values.mean(0).max())])
    return lines + table(["task", "group", "seeds", "last frame", "final score (mean ± std)", "best mean"], rows) + [""]


def sample_efficiency_section(groups: Sequence[Group], out: Path) -> list[str]:
    """Frames each LEAST group's mean curve needs to reach its vanilla group's best mean score."""
    lines = ["## Frames to reach the vanilla agent's best score", ""]
    rows, bars = [], []
    for group in groups:
        vanilla = vanilla_of(group, groups) if group.least else None
        if vanilla is None:
            continue
        metric = score_metric(group.task)
        v_frames, v_values = group_curve(vanilla.scalars, metric)
        l_frames, l_values = group_curve(group.scalars, metric)
        if v_values.size == 0 or l_values.size == 0:
            continue
        result = sample_efficiency((v_frames, v_values.mean(0)), (l_frames, l_values.mean(0)))
        rows.append([group.task, group.label, vanilla.label, _fmt(result["best"]), _frames(result["vanilla_frames"]),
                     _frames(result["least_frames"]), _fmt(result["ratio"])])
        bars.append((group.task, vanilla.label, group.label, result))
    if not rows:
        return lines + ["Needs a LEAST group and its vanilla group with evaluation scores on the same task.", ""]
    _plot_sample_efficiency(bars, out / "sample_efficiency.png")
    lines += ["The paper's bar figure: for each task, the first frame at which the LEAST group's mean curve "
              "reaches the best value of the vanilla group's mean curve, and the frame at which the vanilla "
              "curve itself first reaches it. Ratio = LEAST / vanilla (below 1: LEAST gets there sooner).", "",
              "![sample efficiency](sample_efficiency.png)", ""]
    return lines + table(["task", "LEAST group", "vanilla group", "vanilla best (mean)", "vanilla frames",
                           "LEAST frames", "ratio"], rows) + [""]


def _plot_sample_efficiency(bars, path: Path) -> Path:
    plt = get_pyplot()
    fig, ax = plt.subplots(figsize=(max(4.5, 1.6 * len(bars) + 1.5), 3.6))
    x = np.arange(len(bars))
    vanilla = [b[3]["vanilla_frames"] for b in bars]
    least = [b[3]["least_frames"] for b in bars]
    top = np.nanmax(np.array(vanilla + least, dtype=np.float64))
    ax.bar(x - 0.2, vanilla, 0.4, label="vanilla", color="tab:gray")
    ax.bar(x + 0.2, np.nan_to_num(least, nan=0.0), 0.4, label="LEAST", color="tab:red")
    for xi, value in zip(x, least):
        if not np.isfinite(value):
            ax.text(xi + 0.2, 0.02 * top, "not\nreached", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, [f"{task}\n{label}" for task, _, label, _ in bars], fontsize=7)
    ax.set_ylabel("frames to the vanilla best")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return save_figure(fig, path)


def _normalized_finals(groups: Sequence[Group]) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, str]]:
    """``label -> task -> normalized final scores`` (one per seed) and each task's normalization."""
    finals: dict[str, dict[str, np.ndarray]] = {}
    how: dict[str, str] = {}
    for task, task_groups in by_task(groups).items():
        metric = score_metric(task)
        raw = {g.label: np.array([final_score(run, metric) for run in g.runs]) for g in task_groups}
        raw = {label: values[np.isfinite(values)] for label, values in raw.items()}
        raw = {label: values for label, values in raw.items() if values.size}
        if not raw:
            continue
        _, method = normalize_scores(task, [0.0])
        reference = None
        if method == "raw":  # no published reference: the best final score of the task's runs is 1
            best = max(float(values.max()) for values in raw.values())
            reference = (0.0, best) if best > 0 else None
        for label, values in raw.items():
            normalized, how[task] = normalize_scores(task, values, reference)
            finals.setdefault(label, {})[task] = normalized
        if reference is not None:
            how[task] = f"R / {reference[1]:g}, the best final return of the task's runs (no published reference)"
    return finals, how


def final_scores_section(groups: Sequence[Group], out: Path, reps: int, seed: int) -> list[str]:
    """Box plots of the normalized final scores and their IQM with a stratified-bootstrap 95 % CI."""
    lines = ["## Final normalized scores", ""]
    finals, how = _normalized_finals(groups)
    if not finals:
        return lines + ["No evaluation scores were logged.", ""]
    estimates = {label: iqm_interval(list(tasks.values()), reps=reps, seed=seed) for label, tasks in finals.items()}
    _plot_final_scores(finals, estimates, out / "final_scores.png")
    lines += ["Final score = the last evaluation of each run, normalized per task (below); the box pools "
              "every (task, seed) of a group label; IQM = interquartile mean over all of them, with a 95 % "
              "stratified-bootstrap confidence interval (runs redrawn within each task).", "",
              "![final scores](final_scores.png)", ""]
    rows = []
    for label, tasks in finals.items():
        pooled = np.concatenate(list(tasks.values()))
        est = estimates[label]
        rows.append([label, ", ".join(tasks), pooled.size, f"{est.iqm:.3f} [{est.low:.3f}, {est.high:.3f}]",
                     f"{np.median(pooled):.3f}", f"{pooled.mean():.3f}", est.method])
    lines += table(["group", "tasks", "runs", "IQM [95 % CI]", "median", "mean", "interval"], rows) + [""]
    lines += ["Normalization:", ""] + [f"- {task}: {method}" for task, method in how.items()] + [""]
    return lines


def _plot_final_scores(finals, estimates: Mapping[str, IQMEstimate], path: Path) -> Path:
    plt = get_pyplot()
    labels = list(finals)
    fig, (box_ax, iqm_ax) = plt.subplots(1, 2, figsize=(max(7.0, 1.3 * len(labels) + 4), 3.8))
    pooled = [np.concatenate(list(finals[label].values())) for label in labels]
    box_ax.boxplot(pooled, showmeans=False)
    box_ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20, ha="right", fontsize=8)
    box_ax.set_ylabel("normalized final score")
    box_ax.set_title("final scores (all tasks and seeds)", fontsize=10)
    box_ax.grid(alpha=0.3, axis="y")
    y = np.arange(len(labels))
    points = np.array([estimates[label].iqm for label in labels])
    errors = np.array([[estimates[label].iqm - estimates[label].low for label in labels],
                       [estimates[label].high - estimates[label].iqm for label in labels]])
    iqm_ax.errorbar(points, y, xerr=errors, fmt="o", capsize=4, color="tab:red")
    iqm_ax.set_yticks(y, labels, fontsize=8)
    iqm_ax.set_xlabel("IQM (95 % stratified bootstrap CI)")
    iqm_ax.set_title("interquartile mean", fontsize=10)
    iqm_ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return save_figure(fig, path)


def _noise_parameters(config: Mapping[str, Any]) -> tuple[float, float, float, float]:
    """``(σ*, σ̄, temperature, offset)`` of a run (DrQ-v2: σ* = its schedule's final std)."""
    sigma_min = config.get("noise.sigma_min", config.get("noise.stddev_final", 0.0))
    return (float(sigma_min), float(config["noise.sigma_max"]), float(config.get("noise.temperature", 10.0)),
            float(config.get("noise.offset", 5.0)))


def noise_schedule_section(groups: Sequence[Group], out: Path) -> list[str]:
    """σ(β) of Eq. noise for each LEAST group's noise config, with the (β, σ) pairs the runs logged."""
    import torch

    from torchrl_least.functional import adaptive_sigma

    lines = ["## Noise schedule σ(β)", ""]
    least_groups = [g for g in groups if g.least and "noise.sigma_max" in g.runs[0].config]
    if not least_groups:
        return lines + ["No LEAST run.", ""]
    plt = get_pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.6))
    beta = torch.linspace(0.0, 1.0, 201)
    rows, drawn = [], set()
    for group in least_groups:
        params = _noise_parameters(group.runs[0].config)
        if params not in drawn:
            drawn.add(params)
            sigma = adaptive_sigma(beta, *params).numpy()
            ax.plot(beta.numpy(), sigma, label=f"σ*={params[0]:g}, σ̄={params[1]:g}, T={params[2]:g}, c={params[3]:g}")
            at = [float(adaptive_sigma(b, *params)) for b in (0.0, 0.5, 1.0)]
            rows.append([show_value(params[0]), show_value(params[1]), show_value(params[2]), show_value(params[3]),
                         *[f"{value:.4f}" for value in at], group.label])
        logged = [_paired(run.scalars, "least/stop_rate", "train/sigma") for run in group.runs]
        logged = np.concatenate([pairs for pairs in logged if len(pairs)] or [np.zeros((0, 2))])
        if len(logged):
            ax.scatter(logged[:, 0], logged[:, 1], s=6, alpha=0.4, label=f"logged: {group.task}, {group.label}")
    ax.set_xlabel("stop rate β")
    ax.set_ylabel("σ")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, out / "noise_schedule.png")
    lines += ["Eq. noise, σ = clamp(σ̄ / (1 + exp(−β·T + c)), σ*, σ̄), from each run's config (DrQ-v2: σ* is "
              "its schedule's final std); the points are the (β, σ) the runs logged (`least/stop_rate`, "
              "`train/sigma`, window means).", "", "![noise schedule](noise_schedule.png)", ""]
    return lines + table(["σ*", "σ̄", "T", "c", "σ(0)", "σ(0.5)", "σ(1)", "first group"], rows) + [""]


def _paired(scalars: Mapping[str, np.ndarray], x_metric: str, y_metric: str) -> np.ndarray:
    """``(n, 2)`` values of two metrics at the frames both were logged."""
    if x_metric not in scalars or y_metric not in scalars:
        return np.zeros((0, 2))
    x, y = scalars[x_metric], scalars[y_metric]
    frames, ix, iy = np.intersect1d(x[:, 0], y[:, 0], return_indices=True)
    return np.stack([x[ix, 1], y[iy, 1]], axis=1)


LEAST_METRICS = ("least/stop_rate", "least/frames_saved", "least/num_cuts")


def least_stats_section(groups: Sequence[Group], out: Path) -> list[str]:
    """Stop rate β, frames saved and cuts over training, for the LEAST groups of each task."""
    lines = ["## Stop rate and frames saved", ""]
    panels, rows = [], []
    for task, task_groups in by_task(groups).items():
        least_groups = {g.label: g.scalars for g in task_groups if g.least}
        if not any("least/num_cuts" in run for runs in least_groups.values() for run in runs):
            continue
        panels += [(f"{task}: {metric.split('/')[1]}", metric, least_groups) for metric in LEAST_METRICS]
        for group in (g for g in task_groups if g.least):
            finals = {metric: [final_score(run, metric) for run in group.runs] for metric in LEAST_METRICS}
            total = [float(run.scalars["least/frames_saved"][-1, 0]) if "least/frames_saved" in run.scalars
                     else math.nan for run in group.runs]
            saved_share = [s / t if t > 0 else math.nan for s, t in zip(finals["least/frames_saved"], total)]
            rows.append([task, group.label, len(group.runs), _mean_std(finals["least/stop_rate"]),
                         _mean_std(finals["least/num_cuts"]), _mean_std(finals["least/frames_saved"]),
                         _mean_std(saved_share)])
    if not panels:
        return lines + ["No LEAST counters were logged.", ""]
    plot_curve_grid(panels, out / "least_stats.png", ncols=3)
    lines += ["`least/stop_rate` (β, the share of the last `least.noise_window` episodes cut before "
              "`least.early_step`), `least/frames_saved` (frames the cut episodes did not play, up to their "
              "time limit) and `least/num_cuts`, mean ± std over seeds.", "", "![LEAST stats](least_stats.png)", ""]
    return lines + table(["task", "group", "seeds", "final β", "cuts", "frames saved",
                           "frames saved / frames collected"], rows) + [""]


def _snapshots(run: Run) -> dict[int, Path]:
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
        with_snapshots = [(g, [_snapshots(run) for run in g.runs]) for g in task_groups]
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
            splits = _means(loaded[reference])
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


def _means(snapshots: Sequence[Mapping[str, np.ndarray]]) -> tuple[float, float]:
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


def maze_heatmaps_section(groups: Sequence[Group], out: Path) -> list[str]:
    """2-D histograms of the final (x, y) of the mazes' evaluation episodes, walls drawn, per group."""
    lines = ["## PointMaze final positions", ""]
    panels, rows = [], []
    for group in groups:
        if not group.task.startswith("pointmaze-"):
            continue
        files = [run.path / EVAL_POSITIONS_FILE for run in group.runs if (run.path / EVAL_POSITIONS_FILE).exists()]
        if not files:
            continue
        positions = np.concatenate([read_eval_positions(path) for path in files])
        size = group.task.removeprefix("pointmaze-")
        panels.append((group, size, positions[:, 2:]))
        rows.append([group.task, group.label, len(files), len(positions), f"{100 * _in_goal(size, positions[:, 2:]):.1f}%"])
    if not panels:
        return lines + ["No `eval_positions.csv` found (maze runs write it at each evaluation).", ""]
    _plot_heatmaps(panels, out / "maze_heatmaps.png")
    lines += ["Where the evaluation episodes ended: the final (x, y) of every evaluation episode over "
              "training, all seeds pooled (walls in grey, S start, G goal).", "", "![maze heatmaps](maze_heatmaps.png)", ""]
    return lines + table(["task", "group", "seeds", "episodes", "ended in the goal cell"], rows) + [""]


def _in_goal(size: str, xy: np.ndarray) -> float:
    from torchrl_least.envs import find_cell, position_to_cell

    goal = np.array(find_cell(size, "g"))
    return float((position_to_cell(size, xy) == goal).all(-1).mean()) if len(xy) else math.nan


def _plot_heatmaps(panels, path: Path) -> Path:
    from matplotlib.patches import Rectangle

    from torchrl_least.envs import DEAD_END_MAZES, cell_center, find_cell

    plt = get_pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.0 * len(panels), 4.0), squeeze=False)
    for ax, (group, size, xy) in zip(axes[0], panels):
        maze = DEAD_END_MAZES[size]
        rows, cols = len(maze), len(maze[0])
        extent = [-cols / 2, cols / 2, -rows / 2, rows / 2]
        counts, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=[cols * 4, rows * 4], range=[extent[:2], extent[2:]])
        ax.imshow(np.ma.masked_equal(counts.T, 0), origin="lower", extent=extent, cmap="viridis", aspect="equal")
        for i, row in enumerate(maze):
            for j, cell in enumerate(row):
                if cell == 1:
                    x, y = cell_center(size, (i, j))
                    ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, color="0.6"))
        for code, text in (("r", "S"), ("g", "G")):
            x, y = cell_center(size, find_cell(size, code))
            ax.text(x, y, text, ha="center", va="center", color="red", fontsize=11, weight="bold")
        ax.set_xlim(extent[:2])
        ax.set_ylim(extent[2:])
        ax.set_title(f"{group.task}: {group.label} ({len(xy)} episodes)", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    return save_figure(fig, path)


def fau_section(groups: Sequence[Group], out: Path) -> list[str]:
    """The fraction of active units of the first critic over training, per task."""
    lines = ["## Fraction of active units (FAU) of the critic", ""]
    metric = "train/critic_fau"
    panels, rows = [], []
    for task, task_groups in by_task(groups).items():
        with_fau = {g.label: g.scalars for g in task_groups if any(metric in run for run in g.scalars)}
        if not with_fau:
            continue
        panels.append((task, metric, with_fau))
        for group in task_groups:
            frames, values = group_curve(group.scalars, metric)
            if values.size:
                rows.append([task, group.label, len(values), _fmt(values.mean(0)[0]), _fmt(values.mean(0)[-1])])
    if not panels:
        return lines + ["`train/critic_fau` was not logged (it is logged at each evaluation of a ReLU critic).", ""]
    plot_curve_grid(panels, out / "critic_fau.png", ylabels={metric: "FAU"})
    lines += ["The share of the first critic's hidden ReLU units that are positive on a replay batch of up to "
              "256 transitions, at each evaluation (the paper's plasticity metric), mean ± std over seeds.", "",
              "![critic FAU](critic_fau.png)", ""]
    return lines + table(["task", "group", "seeds", "first FAU", "last FAU"], rows) + [""]
