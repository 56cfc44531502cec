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
    read_snapshot,
    sample_efficiency,
    save_figure,
)
from torchrl_least.report.maze import MAZE_FIGURES, maze_heatmaps_section, maze_section  # noqa: F401
from torchrl_least.report.runs import Group, Run, by_task, final_score, score_metric, show_value, vanilla_of
from torchrl_least.training.batch_metrics import histogram_median
from torchrl_least.training.diagnostics import STOP_STEPS_FILE, read_stop_steps
from torchrl_least.training.snapshots import SNAPSHOT_GLOB

__all__ = [
    "FIGURES",
    "cut_diagnostics_section",
    "fau_section",
    "final_scores_section",
    "learning_curves_section",
    "least_stats_section",
    "maze_heatmaps_section",
    "maze_section",
    "noise_schedule_section",
    "quadrants_section",
    "sample_efficiency_section",
    "table",
]

FIGURES = ("learning_curves", "sample_efficiency", "final_scores", "noise_schedule", "least_stats",
           "cut_steps", "shadow_returns", "replay_quadrants", "critic_fau", *MAZE_FIGURES)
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


LEAST_METRICS = ("least/stop_rate", "least/cut_fraction", "least/median_cut_step", "train/episode_length")
"""The LEAST panels of :func:`least_stats_section`, one row of panels per task."""

_LEAST_PANEL_TITLES = {
    "least/stop_rate": "β (stop rate)",
    "least/cut_fraction": "share of training episodes cut",
    "least/median_cut_step": "median cut step",
    "train/episode_length": "frames per training episode",
}


def _start_frame(run: Run) -> float:
    """The frame LEAST may start cutting at in ``run`` (0 when the config does not say)."""
    value = run.config.get("least.start_frames")
    return float(value) if isinstance(value, (int, float)) else 0.0


def _mean_after(run: Run, metric: str, start: float) -> float:
    """The mean of ``metric``'s logged values at frames ``>= start`` (NaN if none)."""
    values = run.scalars.get(metric)
    if values is None:
        return math.nan
    values = values[values[:, 0] >= start, 1]
    return float(values.mean()) if values.size else math.nan


def least_stats_section(groups: Sequence[Group], out: Path) -> list[str]:
    """β, the share of training episodes cut, the median cut step and the episode length over training."""
    lines = ["## What LEAST cut during training", ""]
    panels, rows = [], []
    for task, task_groups in by_task(groups).items():
        least_groups = [g for g in task_groups if g.least]
        if not any("least/num_cuts" in run for g in least_groups for run in g.scalars):
            continue
        for metric in LEAST_METRICS:
            shown = task_groups if metric == "train/episode_length" else least_groups
            panels.append((f"{task}: {_LEAST_PANEL_TITLES[metric]}", metric, {g.label: g.scalars for g in shown}))
        start = max(_start_frame(run) for g in least_groups for run in g.runs)
        for group in task_groups:
            length_before = [_mean_between(run, "train/episode_length", 0.0, start) for run in group.runs]
            length_after = [_mean_after(run, "train/episode_length", start) for run in group.runs]
            if not group.least:
                rows.append([task, group.label, len(group.runs), "—", "—", "—", "—",
                             f"{_mean_std(length_before)} → {_mean_std(length_after)}", "—"])
                continue
            finals = {metric: [final_score(run, metric) for run in group.runs]
                      for metric in ("least/stop_rate", "least/num_cuts", "least/frames_to_time_limit")}
            cut_share = [_mean_after(run, "least/cut_fraction", start) for run in group.runs]
            median_step = [_run_median_cut_step(run) for run in group.runs]
            rows.append([task, group.label, len(group.runs), _mean_std(finals["least/stop_rate"]),
                         _mean_std(finals["least/num_cuts"]), _mean_std(cut_share), _mean_std(median_step),
                         f"{_mean_std(length_before)} → {_mean_std(length_after)}",
                         _mean_std(finals["least/frames_to_time_limit"])])
    if not panels:
        return lines + ["No LEAST counters were logged.", ""]
    plot_curve_grid(panels, out / "least_stats.png", ncols=len(LEAST_METRICS))
    lines += ["Per task: β (`least/stop_rate`, the share of the last `least.noise_window` episodes cut before "
              "`least.early_step`), the share of the finished training episodes that LEAST cut "
              "(`least/cut_fraction`), the median intra-episode step of the cuts (`least/median_cut_step`, "
              "0-based) and the frames per training episode of every group (`train/episode_length`), each "
              "a window mean, mean ± std over seeds.", "", "![LEAST stats](least_stats.png)", "",
              "Cut share: the mean of the logged windows from LEAST's start on; median cut step: over all of "
              "a run's cuts (`least_stop_steps.csv`, else the mean of the logged window medians); episode "
              "length: mean of the logged windows before → from LEAST's start. *Frames to the time limit* "
              "sums `L − 1 − i` over the cuts (`least/frames_to_time_limit`): an upper bound on the frames "
              "the cuts saved, not a saving, since a cut episode may have ended sooner by itself.", ""]
    return lines + table(["task", "group", "seeds", "final β", "cuts", "share of episodes cut", "median cut step",
                           "frames per episode, before → after start", "frames to the time limit (upper bound)"],
                          rows) + [""]


def _mean_between(run: Run, metric: str, low: float, high: float) -> float:
    """The mean of ``metric``'s logged values at frames in ``[low, high)`` (NaN if none)."""
    values = run.scalars.get(metric)
    if values is None:
        return math.nan
    values = values[(values[:, 0] >= low) & (values[:, 0] < high), 1]
    return float(values.mean()) if values.size else math.nan


def _run_median_cut_step(run: Run) -> float:
    """The median step of all of ``run``'s cuts, from its histogram file, else its logged window medians."""
    counts = _stop_steps(run)
    if counts is not None and counts.sum() > 0:
        return float(histogram_median(counts))
    return _mean_after(run, "least/median_cut_step", 0.0)


def _stop_steps(run: Run) -> np.ndarray | None:
    path = run.path / STOP_STEPS_FILE
    return read_stop_steps(path) if path.exists() else None


SHADOW_METRICS = ("eval/would_cut_fraction", "eval/would_cut_return", "eval/kept_return")
"""What the shadow view on the evaluation env logs at each evaluation."""


def cut_diagnostics_section(groups: Sequence[Group], out: Path) -> list[str]:
    """Does LEAST cut the poor trajectories? The cut-step histogram and the returns of would-cut vs kept episodes."""
    lines = ["## Does LEAST cut the poor trajectories?", ""]
    least_groups = [g for g in groups if g.least]
    histograms = []
    for group in least_groups:
        counts = [c for c in (_stop_steps(run) for run in group.runs) if c is not None]
        if counts and sum(c.sum() for c in counts) > 0:
            width = max(len(c) for c in counts)
            pooled = np.sum([np.pad(c, (0, width - len(c))) for c in counts], axis=0)
            histograms.append((group, len(counts), pooled))
    shadow_rows, shadow_panels = [], []
    for task, task_groups in by_task(least_groups).items():
        with_shadow = {g.label: g.scalars for g in task_groups
                       if any("eval/would_cut_fraction" in run for run in g.scalars)}
        if not with_shadow:
            continue
        shadow_panels.append((task, with_shadow))
        for group in task_groups:
            if group.label not in with_shadow:
                continue
            start = max(_start_frame(run) for run in group.runs)
            means = {metric: [_mean_after(run, metric, start) for run in group.runs] for metric in SHADOW_METRICS}
            evals = sum(int((run.scalars["eval/would_cut_fraction"][:, 0] >= start).sum())
                        for run in group.runs if "eval/would_cut_fraction" in run.scalars)
            shadow_rows.append([task, group.label, len(group.runs), evals,
                                _mean_std(means["eval/would_cut_fraction"]), _mean_std(means["eval/would_cut_return"]),
                                _mean_std(means["eval/kept_return"])])
    if not histograms and not shadow_rows:
        return lines + ["Needs LEAST runs of this version: the cut steps (`least_stop_steps.csv`) and the shadow "
                        "evaluation (`eval/would_cut_*`) are written by every recipe since the band rule.", ""]
    if histograms:
        _plot_cut_steps(histograms, out / "cut_steps.png")
        lines += ["At which intra-episode step LEAST cut its training episodes (all cuts of a group's seeds "
                  "pooled, from each run's `least_stop_steps.csv`). Cuts piled at the first steps are the "
                  "failure of the first version's rule; the paper's LEAST cuts trajectories once they have "
                  "shown they are poor.", "", "![cut steps](cut_steps.png)", ""]
        rows = []
        for group, seeds, pooled in histograms:
            steps = np.repeat(np.arange(len(pooled)), pooled)
            rows.append([group.task, group.label, seeds, f"{int(pooled.sum()):,}", f"{histogram_median(pooled)}",
                         f"{np.percentile(steps, 10, method='inverted_cdf'):.0f} – "
                         f"{np.percentile(steps, 90, method='inverted_cdf'):.0f}",
                         f"{(steps < 10).mean():.2f}"])
        lines += table(["task", "group", "seeds", "cuts", "median step", "10th – 90th percentile", "share at steps < 10"],
                       rows) + [""]
    if shadow_rows:
        _plot_shadow_returns(shadow_panels, out / "shadow_returns.png")
        lines += ["The shadow evaluation: at each evaluation a shadow view of the training LEAST (same rule, "
                  "same reflection sets, never cutting) watches the deterministic evaluation episodes. Would-cut "
                  "= the rule said stop at some step; each episode still ran to its end, so both returns are "
                  "full returns. A rule that picks the poor trajectories gives would-cut returns well below the "
                  "kept ones. Table: means over the evaluations from LEAST's start on (a side with no episode "
                  "at an evaluation is left out of that evaluation), mean ± std over seeds.", "",
                  "![shadow returns](shadow_returns.png)", ""]
        lines += table(["task", "group", "seeds", "evaluations", "share of eval episodes it would cut",
                        "return of the would-cut", "return of the kept"], shadow_rows) + [""]
    return lines


def _plot_cut_steps(histograms, path: Path) -> Path:
    plt = get_pyplot()
    fig, axes = plt.subplots(1, len(histograms), figsize=(4.4 * len(histograms), 3.4), squeeze=False)
    for ax, (group, seeds, pooled) in zip(axes[0], histograms):
        last = int(np.flatnonzero(pooled)[-1]) + 1
        bins = min(50, last)
        steps = np.repeat(np.arange(len(pooled)), pooled)
        ax.hist(steps, bins=bins, range=(0, last), color="tab:red")
        ax.axvline(histogram_median(pooled), color="black", lw=1, ls="--", label=f"median {histogram_median(pooled)}")
        ax.set_title(f"{group.task}: {group.label} ({seeds} seeds)", fontsize=9)
        ax.set_xlabel("intra-episode step of the cut")
        ax.set_ylabel("cuts")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)


def _plot_shadow_returns(panels, path: Path) -> Path:
    plt = get_pyplot()
    fig, axes = plt.subplots(2, len(panels), figsize=(4.8 * len(panels), 6.4), squeeze=False)
    for column, (task, groups) in enumerate(panels):
        returns_ax, share_ax = axes[0, column], axes[1, column]
        for index, (label, runs) in enumerate(groups.items()):
            colour = f"C{index}"  # one colour per group: solid = kept, dashed = would-cut
            # Every run's own points: an evaluation has would-cut or kept episodes or both, so the
            # seeds rarely share frames, and a mean over the shared ones would hide most of them.
            for metric, marker, kind in (("eval/kept_return", "o", "kept"), ("eval/would_cut_return", "x", "would-cut")):
                points = [run[metric] for run in runs if metric in run and len(run[metric])]
                if points:
                    points = np.concatenate(points)
                    returns_ax.scatter(points[:, 0], points[:, 1], marker=marker, color=colour, s=22,
                                       facecolors="none" if marker == "o" else None, label=f"{label}: {kind}")
            frames, values = group_curve(runs, "eval/would_cut_fraction")
            if values.size:
                share_ax.plot(frames, values.mean(0), color=colour, marker=".", label=label)
        returns_ax.set_title(f"{task}: eval return, would-cut (x) vs kept (o), every seed", fontsize=9)
        returns_ax.set_ylabel("mean episode return")
        share_ax.set_title(f"{task}: share of eval episodes LEAST would cut", fontsize=9)
        share_ax.set_ylabel("share")
        share_ax.set_ylim(-0.05, 1.05)
        for ax in (returns_ax, share_ax):
            ax.set_xlabel("frames")
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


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
