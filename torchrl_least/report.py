"""``python -m torchrl_least.report RUNS_DIR --out DIR``: the paper's figures and tables from run folders.

A run folder is what a recipe writes to its ``logger.log_dir``: ``config.yaml`` (the resolved
config), a CSV log (``<exp_name>/scalars/``, the default) or a wandb offline run (``wandb/``), and
the diagnostics of :mod:`torchrl_least.training.metrics` (``eval_positions.csv``,
``least_snapshot_<frame>.npz``). Every run folder under ``RUNS_DIR`` is found (a Hydra multirun
sweep folder, a folder of ``logger.log_dir``s, ...), and runs are grouped by algorithm, task,
``least.enabled`` and any other config key whose value differs between the runs of that
algorithm and task (an ablation: ``least.use_td_weight=false`` gives "SAC+LEAST (Q-only)"); the
runs of a group are its seeds. ``DIR/report.md`` holds the tables and links the PNG figures
beside it (see :func:`write_report`).

Run it as ``python -m torchrl_least.report runs/ --out runs/report``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_least.analysis import (
    QUADRANTS,
    IQMEstimate,
    group_curve,
    iqm_interval,
    normalize_scores,
    plot_curve_grid,
    quadrant_fractions,
    read_eval_positions,
    read_run_scalars,
    read_snapshot,
    sample_efficiency,
    save_figure,
)

__all__ = [
    "ALGORITHM_LABELS",
    "CONFIG_FILE",
    "Group",
    "Run",
    "find_runs",
    "group_runs",
    "main",
    "score_metric",
    "write_report",
]

CONFIG_FILE = "config.yaml"
"""The resolved config every recipe writes into its run folder (``prepare_run_dir``)."""

ALGORITHM_LABELS = {"td3": "TD3", "sac": "SAC", "redq": "REDQ", "drqv2": "DrQ-v2"}

# A key only one recipe's yaml has tells the algorithm (REDQ before SAC: both have alpha_init).
_ALGORITHM_MARKERS = (
    ("drqv2", "env.action_repeat"),
    ("td3", "optim.policy_update_delay"),
    ("redq", "optim.sub_sample_len"),
    ("sac", "optim.alpha_init"),
)
# Keys that never make two runs different experiments (bookkeeping, devices, evaluation).
_NOT_GROUPED = ("seed", "resume", "device", "num_threads", "logger", "checkpoint", "compile",
                "replay_buffer.device", "env.gl_backend", "collector.env_backend", "least.enabled")
# Keys that change nothing without LEAST: β never reaches the noise module of a vanilla run.
_LEAST_ONLY = ("least", "noise.sigma_max", "noise.temperature", "noise.offset")
_NO_SCHEDULE_OFFSET = 100.0  # noise.offset beyond it: σ = σ* for every β in [0, 1] (the sweep's "no schedule")
SNAPSHOT_GLOB = "least_snapshot_*.npz"
EVAL_POSITIONS_FILE = "eval_positions.csv"
FIGURES = ("learning_curves", "sample_efficiency", "final_scores", "noise_schedule", "least_stats",
           "replay_quadrants", "maze_heatmaps", "critic_fau")
"""The PNGs :func:`write_report` may write (``<name>.png`` in the output folder)."""


# -- runs and groups ------------------------------------------------------------------------------
@dataclass
class Run:
    """One run folder: its resolved config (flattened to dotted keys) and its logged scalars."""

    path: Path
    config: dict[str, Any]
    algorithm: str
    scalars: dict[str, np.ndarray]
    source: str

    @property
    def task(self) -> str:
        return str(self.config["env.name"])

    @property
    def least(self) -> bool:
        return bool(self.config.get("least.enabled", False))

    @property
    def seed(self) -> int:
        return int(self.config.get("seed", 0))


@dataclass
class Group:
    """Runs (seeds) of one configuration: algorithm, task, LEAST on or off, and ablation values."""

    label: str
    algorithm: str
    task: str
    least: bool
    ablation: tuple[tuple[str, Any], ...]
    runs: list[Run] = field(default_factory=list)

    @property
    def scalars(self) -> list[dict[str, np.ndarray]]:
        return [run.scalars for run in self.runs]

    @property
    def seeds(self) -> list[int]:
        return sorted(run.seed for run in self.runs)


def flatten(config: Mapping, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` → ``{"a.b": 1}``; lists become tuples (hashable)."""
    flat = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = tuple(value) if isinstance(value, list) else value
    return flat


def infer_algorithm(config: Mapping[str, Any]) -> str:
    """The recipe a flattened config comes from, by a key only that recipe has, else its ``exp_name``."""
    for algorithm, key in _ALGORITHM_MARKERS:
        if key in config:
            return algorithm
    prefix = str(config.get("logger.exp_name", "")).split("_", 1)[0]
    if prefix in ALGORITHM_LABELS:
        return prefix
    raise ValueError(f"config has none of the recipes' keys {[key for _, key in _ALGORITHM_MARKERS]}")


def find_runs(root: str | Path) -> tuple[list[Run], list[tuple[Path, str]]]:
    """Every run folder under ``root`` (a folder with ``config.yaml`` and a log), and those skipped, with why."""
    from omegaconf import OmegaConf

    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"RUNS_DIR must be a folder, got {str(root)!r}")
    runs, skipped = [], []
    for path in sorted(root.rglob(CONFIG_FILE)):
        parts = path.relative_to(root).parts
        if ".hydra" in parts or "wandb" in parts:  # Hydra's unresolved copy; wandb's own files
            continue
        folder = path.parent
        try:
            config = flatten(OmegaConf.to_container(OmegaConf.load(path)))
            if "env.name" not in config:
                raise ValueError("config.yaml has no env.name")
            algorithm = infer_algorithm(config)
            scalars, source = read_run_scalars(folder)
        except (OSError, ValueError, KeyError) as err:
            skipped.append((folder, f"{type(err).__name__}: {err}"))
            continue
        runs.append(Run(folder, config, algorithm, scalars, source))
    return runs, skipped


def _matches(key: str, prefixes: Sequence[str]) -> bool:
    return any(key == prefix or key.startswith(f"{prefix}.") for prefix in prefixes)


def _relevant(run: Run) -> dict[str, Any]:
    """The config keys that can make ``run`` a different experiment from another of its task."""
    return {
        key: value for key, value in run.config.items()
        if not _matches(key, _NOT_GROUPED) and (run.least or not _matches(key, _LEAST_ONLY))
    }


def _differing_keys(runs: Sequence[Run]) -> list[str]:
    """Keys whose value differs between runs that have them; keys a backbone preset sets are left to ``preset``."""
    values: dict[str, set] = {}
    for run in runs:
        for key, value in _relevant(run).items():
            values.setdefault(key, set()).add(value)
    keys = sorted(key for key, seen in values.items() if len(seen) > 1)
    if "preset" in keys:
        from torchrl_least.training.presets import BACKBONE_PRESETS

        preset_keys = {key for presets in BACKBONE_PRESETS.values() for algo in presets.values() for key in algo}
        keys = [key for key in keys if key not in preset_keys]
    return keys


def _show(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _ablation_name(key: str, value: Any) -> str | None:
    """How an ablation value reads in a label (``None``: the paper's default, not shown)."""
    if key == "preset" and value == "droq":
        return None  # the label's algorithm says DroQ
    if key == "least.use_td_weight":
        return None if value else "Q-only"
    if key == "least.statistic":
        return None if value == "median" else str(value)
    if key == "least.entropy_gamma" and value is None:
        return "no resizing"
    if key == "noise.offset" and isinstance(value, (int, float)) and value >= _NO_SCHEDULE_OFFSET:
        return "no noise schedule"
    short = key.removeprefix("least.")
    return f"{short}={_show(value)}"


def _label(algorithm: str, config: Mapping[str, Any], least: bool, ablation: Sequence[tuple[str, Any]]) -> str:
    base = "DroQ" if algorithm == "sac" and config.get("preset") == "droq" else ALGORITHM_LABELS[algorithm]
    parts = [name for key, value in ablation if (name := _ablation_name(key, value))]
    return f"{base}{'+LEAST' if least else ''}" + (f" ({', '.join(parts)})" if parts else "")


def group_runs(runs: Sequence[Run]) -> list[Group]:
    """Groups runs by (algorithm, task, least.enabled, differing keys); sorted by task, then label."""
    by_task: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        by_task.setdefault((run.algorithm, run.task), []).append(run)
    groups: dict[tuple, Group] = {}
    for (algorithm, task), task_runs in by_task.items():
        keys = _differing_keys(task_runs)
        for run in task_runs:
            relevant = _relevant(run)
            ablation = tuple((key, relevant[key]) for key in keys if key in relevant)
            identity = (algorithm, task, run.least, ablation)
            if identity not in groups:
                label = _label(algorithm, run.config, run.least, ablation)
                groups[identity] = Group(label, algorithm, task, run.least, ablation)
            groups[identity].runs.append(run)
    for group in groups.values():
        group.runs.sort(key=lambda run: run.seed)
    return sorted(groups.values(), key=lambda g: (g.task, g.algorithm, g.least, g.label))


def vanilla_of(group: Group, groups: Sequence[Group]) -> Group | None:
    """The vanilla group ``group`` (a LEAST group) is compared with: same algorithm, task and non-LEAST keys."""
    shared = {(key, value) for key, value in group.ablation if not _matches(key, _LEAST_ONLY)}
    candidates = [g for g in groups if not g.least and g.algorithm == group.algorithm and g.task == group.task]
    exact = [g for g in candidates if set(g.ablation) == shared]
    if exact:
        return exact[0]
    return candidates[0] if len(candidates) == 1 else None


def score_metric(task: str) -> str:
    """The evaluation metric a task is scored by: the mazes' 0-100 score, else the episode return."""
    return "eval/normalized_score" if task.startswith("pointmaze-") else "eval/episode_return"


def _by_task(groups: Sequence[Group]) -> dict[str, list[Group]]:
    tasks: dict[str, list[Group]] = {}
    for group in groups:
        tasks.setdefault(group.task, []).append(group)
    return tasks


def _final(run: Run, metric: str) -> float:
    values = run.scalars.get(metric)
    return float(values[-1, 1]) if values is not None and len(values) else math.nan


def _fmt(value: float, digits: int = 3) -> str:
    if value is None or not np.isfinite(value):
        return "—"
    return f"{value:.{digits}g}" if abs(value) < 1e5 else f"{value:.3e}"


def _frames(value: float) -> str:
    return "not reached" if not np.isfinite(value) else f"{value:,.0f}"


def _mean_std(values) -> str:
    values = np.asarray([v for v in values if np.isfinite(v)], dtype=np.float64)
    if values.size == 0:
        return "—"
    return f"{_fmt(values.mean())} ± {_fmt(values.std())}" if values.size > 1 else _fmt(values[0])


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]


# -- sections: each draws its figure (if there is data) and returns its markdown lines ------------
def learning_curves_section(groups: Sequence[Group], out: Path) -> list[str]:
    """Mean ± std over seeds of each task's evaluation score, one panel per task."""
    lines = ["## Learning curves", ""]
    panels = [(task, score_metric(task), {g.label: g.scalars for g in task_groups})
              for task, task_groups in _by_task(groups).items()]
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
                     _mean_std([_final(run, metric) for run in group.runs]), _fmt(values.mean(0).max())])
    return lines + _table(["task", "group", "seeds", "last frame", "final score (mean ± std)", "best mean"], rows) + [""]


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
    return lines + _table(["task", "LEAST group", "vanilla group", "vanilla best (mean)", "vanilla frames",
                           "LEAST frames", "ratio"], rows) + [""]


def _plot_sample_efficiency(bars, path: Path) -> Path:
    from torchrl_least.analysis import get_pyplot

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
    for task, task_groups in _by_task(groups).items():
        metric = score_metric(task)
        raw = {g.label: np.array([_final(run, metric) for run in g.runs]) for g in task_groups}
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
    lines += _table(["group", "tasks", "runs", "IQM [95 % CI]", "median", "mean", "interval"], rows) + [""]
    lines += ["Normalization:", ""] + [f"- {task}: {method}" for task, method in how.items()] + [""]
    return lines


def _plot_final_scores(finals, estimates: Mapping[str, IQMEstimate], path: Path) -> Path:
    from torchrl_least.analysis import get_pyplot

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

    from torchrl_least.analysis import get_pyplot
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
            rows.append([_show(params[0]), _show(params[1]), _show(params[2]), _show(params[3]),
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
    return lines + _table(["σ*", "σ̄", "T", "c", "σ(0)", "σ(0.5)", "σ(1)", "first group"], rows) + [""]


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
    for task, task_groups in _by_task(groups).items():
        least_groups = {g.label: g.scalars for g in task_groups if g.least}
        if not any("least/num_cuts" in run for runs in least_groups.values() for run in runs):
            continue
        panels += [(f"{task}: {metric.split('/')[1]}", metric, least_groups) for metric in LEAST_METRICS]
        for group in (g for g in task_groups if g.least):
            finals = {metric: [_final(run, metric) for run in group.runs] for metric in LEAST_METRICS}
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
    return lines + _table(["task", "group", "seeds", "final β", "cuts", "frames saved",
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
    for task, task_groups in _by_task(groups).items():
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
    return lines + _table(["task", "group", "frame", "seeds", "split by", *QUADRANTS], rows) + [""]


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
    from torchrl_least.analysis import get_pyplot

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
    return lines + _table(["task", "group", "seeds", "episodes", "ended in the goal cell"], rows) + [""]


def _in_goal(size: str, xy: np.ndarray) -> float:
    from torchrl_least.envs import find_cell, position_to_cell

    goal = np.array(find_cell(size, "g"))
    return float((position_to_cell(size, xy) == goal).all(-1).mean()) if len(xy) else math.nan


def _plot_heatmaps(panels, path: Path) -> Path:
    from matplotlib.patches import Rectangle

    from torchrl_least.analysis import get_pyplot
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
    for task, task_groups in _by_task(groups).items():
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
    return lines + _table(["task", "group", "seeds", "first FAU", "last FAU"], rows) + [""]


# -- the report -----------------------------------------------------------------------------------
def write_report(
    runs_dir: str | Path,
    out_dir: str | Path,
    reps: int = 2000,
    seed: int = 0,
    snapshot_frame: int | None = None,
) -> Path:
    """Reads every run under ``runs_dir``, writes ``out_dir/report.md`` and its PNG figures; returns the report's path.

    Args:
        runs_dir: a folder holding run folders (at any depth).
        out_dir: where ``report.md`` and the figures go (created).
        reps: bootstrap samples of the IQM intervals.
        seed: seeds the bootstrap.
        snapshot_frame: the frame of the replay-buffer quadrants (default: the latest frame every
            group of the task has a snapshot at).

    Raises:
        ValueError: if ``runs_dir`` holds no readable run.
    """
    runs_dir, out = Path(runs_dir), Path(out_dir)
    runs, skipped = find_runs(runs_dir)
    if not runs:
        reasons = "".join(f"\n  {path}: {why}" for path, why in skipped)
        raise ValueError(f"no run folder ({CONFIG_FILE} and a CSV or wandb log) under {runs_dir}{reasons}")
    out.mkdir(parents=True, exist_ok=True)
    for name in FIGURES:  # a figure of an earlier report whose data is gone must not outlive it
        (out / f"{name}.png").unlink(missing_ok=True)
    groups = group_runs(runs)
    lines = ["# LEAST report", "", f"{len(runs)} runs in {len(groups)} groups, read from `{runs_dir}`.", ""]
    lines += _table(["task", "group", "seeds", "log", "run folders"], [
        [g.task, g.label, ", ".join(map(str, g.seeds)), "/".join(sorted({r.source for r in g.runs})),
         ", ".join(f"`{_relative(r.path, runs_dir)}`" for r in g.runs)] for g in groups]) + [""]
    if skipped:
        lines += ["Skipped folders:", ""] + [f"- `{_relative(path, runs_dir)}`: {why}" for path, why in skipped] + [""]
    lines += learning_curves_section(groups, out)
    lines += sample_efficiency_section(groups, out)
    lines += final_scores_section(groups, out, reps, seed)
    lines += noise_schedule_section(groups, out)
    lines += least_stats_section(groups, out)
    lines += quadrants_section(groups, out, snapshot_frame)
    lines += maze_heatmaps_section(groups, out)
    lines += fau_section(groups, out)
    lines += ["## Notes", "",
              "- Groups: runs with the same algorithm, task and `least.enabled`, and the same value of every "
              "other config key that differs between that algorithm's runs on that task (seeds, logging, "
              "devices and checkpoints excepted; LEAST and noise-schedule keys only for LEAST runs).",
              "- Curves are means over the frames all seeds of a group logged; final scores are the last "
              "evaluation of each run.",
              "- wandb offline runs are read from their `.wandb` transaction log (wandb's internal format); "
              "CSV logs (`logger.backend=csv`) are the reference path.", ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report


def _relative(path: Path, root: Path) -> str:
    try:
        return path.relative_to(root).as_posix() or "."
    except ValueError:
        return str(path)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line: ``python -m torchrl_least.report RUNS_DIR --out DIR``."""
    parser = argparse.ArgumentParser(prog="python -m torchrl_least.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("runs_dir", type=Path, help="folder holding the run folders (any depth)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: RUNS_DIR/report)")
    parser.add_argument("--bootstrap-reps", type=int, default=2000, help="bootstrap samples of the IQM intervals")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    parser.add_argument("--snapshot-frame", type=int, default=None, help="frame of the replay-buffer quadrants")
    args = parser.parse_args(argv)
    out = args.out if args.out is not None else args.runs_dir / "report"
    try:
        report = write_report(args.runs_dir, out, reps=args.bootstrap_reps, seed=args.seed,
                              snapshot_frame=args.snapshot_frame)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"[report] wrote {report}")
    for name in FIGURES:
        if (out / f"{name}.png").exists():
            print(f"[report] figure {out / name}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
