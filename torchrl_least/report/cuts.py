"""The report's LEAST sections: the noise schedule σ(β), what LEAST cut over training, where in the episode, and the shadow evaluation."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_least.analysis import (
    get_pyplot,
    group_curve,
    plot_curve_grid,
    save_figure,
)
from torchrl_least.report.runs import Group, Run, by_task, final_score, show_value
from torchrl_least.report.tables import _mean_std, table
from torchrl_least.training.batch_metrics import histogram_median
from torchrl_least.training.diagnostics import STOP_STEPS_FILE, read_stop_steps

__all__ = [
    "LEAST_METRICS",
    "SHADOW_METRICS",
    "active_frame",
    "cut_diagnostics_section",
    "cut_share",
    "least_stats_section",
    "mean_after",
    "noise_schedule_section",
]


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


def active_frame(run: Run) -> float:
    """The first logged frame at which LEAST was active in ``run`` (``least/active`` = 1).

    Every "once active" figure counts from it. It can lie well past ``least.start_frames``:
    LEAST also waits for ``init_episodes`` stored episodes (HalfCheetah: 150 episodes of 1,000
    steps, so 150k against a start of 75k). A run that logged no ``least/active`` falls back on
    ``least.start_frames`` (0 when the config does not say either).
    """
    active = run.scalars.get("least/active")
    if active is not None and (active[:, 1] == 1.0).any():
        return float(active[active[:, 1] == 1.0][0, 0])
    value = run.config.get("least.start_frames")
    return float(value) if isinstance(value, (int, float)) else 0.0


def cut_share(run: Run, counter: str = "least/num_cuts") -> float:
    """The share of ``run``'s training episodes that ended after :func:`active_frame` that LEAST cut.

    From the transform's own counters (``counter``, ``least/episodes``) at the active frame and
    at the end; NaN where the run logged neither or no episode ended after it. A shadow run's
    would-cuts: ``counter="least/num_would_cut"``.
    """
    cuts, episodes = run.scalars.get(counter), run.scalars.get("least/episodes")
    if cuts is None or episodes is None or not len(cuts) or not len(episodes):
        return math.nan
    start = active_frame(run)
    at_start = [np.interp(start, values[:, 0], values[:, 1], left=0.0) for values in (cuts, episodes)]
    ended = episodes[-1, 1] - at_start[1]
    return float((cuts[-1, 1] - at_start[0]) / ended) if ended > 0 else math.nan


def mean_after(run: Run, metric: str, start: float, reduce: Callable[[np.ndarray], float] = np.mean) -> float:
    """``reduce`` (the mean by default) of ``metric``'s logged values at frames ``>= start``; NaN if none is finite."""
    values = run.scalars.get(metric)
    if values is None:
        return math.nan
    values = values[values[:, 0] >= start, 1]
    return float(reduce(values)) if np.isfinite(values).any() else math.nan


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
        start = max(active_frame(run) for g in least_groups for run in g.runs)
        for group in task_groups:
            length_before = [_mean_between(run, "train/episode_length", 0.0, start) for run in group.runs]
            length_after = [mean_after(run, "train/episode_length", start) for run in group.runs]
            if not group.least:
                rows.append([task, group.label, len(group.runs), "—", "—", "—", "—",
                             f"{_mean_std(length_before)} → {_mean_std(length_after)}", "—"])
                continue
            finals = {metric: [final_score(run, metric) for run in group.runs]
                      for metric in ("least/stop_rate", "least/num_cuts", "least/frames_to_time_limit")}
            shares = [cut_share(run) for run in group.runs]
            median_step = [_run_median_cut_step(run) for run in group.runs]
            rows.append([task, group.label, len(group.runs), _mean_std(finals["least/stop_rate"]),
                         _mean_std(finals["least/num_cuts"]), _mean_std(shares), _mean_std(median_step),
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
              "Cut share: the training episodes LEAST cut among those that ended after the first frame it "
              "was active (`least/active`), from its counters, mean over seeds; median cut step: over all of "
              "a run's cuts (`least_stop_steps.csv`, else the mean of the logged window medians); episode "
              "length: mean of the logged windows before → from the frame LEAST was active. *Frames to the time limit* "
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
    return mean_after(run, "least/median_cut_step", 0.0)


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
            start = max(active_frame(run) for run in group.runs)
            means = {metric: [mean_after(run, metric, start) for run in group.runs] for metric in SHADOW_METRICS}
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
