"""The report's score sections: learning curves, frames to the vanilla best, final normalized scores (IQM), the critic's FAU."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from torchrl_least.analysis import (
    REFERENCE_EPISODE_STEPS,
    REFERENCE_SCORES,
    IQMEstimate,
    get_pyplot,
    group_curve,
    iqm_interval,
    normalize_scores,
    plot_curve_grid,
    sample_efficiency,
    save_figure,
)
from torchrl_least.report.runs import Group, by_task, final_score, score_metric, vanilla_of
from torchrl_least.report.tables import _fmt, _frames, _mean_std, table

log = logging.getLogger("torchrl_least.report")

__all__ = [
    "fau_section",
    "final_scores_section",
    "learning_curves_section",
    "sample_efficiency_section",
]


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
        lengths = sorted({int(run.config.get("env.max_episode_steps") or REFERENCE_EPISODE_STEPS)
                          for group in task_groups for run in group.runs})
        # D4RL's references are returns of 1,000-step episodes: a shorter run's would read as a low score.
        off_reference = task in REFERENCE_SCORES and lengths != [REFERENCE_EPISODE_STEPS]
        best = max(float(values.max()) for values in raw.values())
        relative = (method == "raw" or off_reference) and best > 0  # the best final return of the task's runs is 1
        for label, values in raw.items():
            if relative:
                normalized = values / best
            elif off_reference:
                normalized = values
            else:
                normalized, how[task] = normalize_scores(task, values)
            finals.setdefault(label, {})[task] = normalized
        if off_reference:
            why = (f"its runs have {'/'.join(map(str, lengths))}-step episodes, D4RL's references "
                   f"{REFERENCE_EPISODE_STEPS}-step ones")
            how[task] = (f"R / {best:g}, the best final return of the task's runs: NOT D4RL's normalized score "
                         f"({why})" if relative else f"raw returns, NOT normalized ({why})")
            log.warning("report: %s is not normalized by D4RL's references: %s", task, why)
        elif relative:
            how[task] = f"R / {best:g}, the best final return of the task's runs (no published reference)"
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
