"""Read the recipes' logs and turn them into the paper's statistics and figures.

The recipes log through TorchRL's ``CSVLogger``: one file per metric,
``<run>/<exp_name>/scalars/<group>/<name>.csv``, each line ``frame,value``; with
``logger.backend=wandb`` a run's rows are in ``<run>/wandb/[offline-]run-*/run-*.wandb``.
These helpers read both, put several seeds of one configuration on a common frame grid, and
compute what the report (:mod:`torchrl_least.report`) shows: learning curves as mean ± std over
seeds, frames to reach the vanilla agent's best score, normalized final scores and their IQM with
stratified-bootstrap confidence intervals (``rliable``), the replay-buffer quadrants of Q̂ and TD
error, and the noise schedule σ(β).
"""

from __future__ import annotations

import csv
import json
import math
import os
import struct
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from torchrl_least.functional import (
    CLIP_MODES,
    STATISTICS,
    check_omega_band,
    column_summary,
    loss_ratio_weight,
    rule_threshold,
    stop_decision,
)

__all__ = [
    "CLIP_MODES",
    "QUADRANTS",
    "REFERENCE_SCORES",
    "IQMEstimate",
    "SelfCuts",
    "aligned_curves",
    "frames_to_reach",
    "get_pyplot",
    "group_curve",
    "iqm",
    "iqm_interval",
    "normalize_scores",
    "plot_curve_grid",
    "plot_learning_curves",
    "quadrant_fractions",
    "read_eval_positions",
    "read_run_scalars",
    "read_scalars",
    "read_snapshot",
    "read_wandb_scalars",
    "sample_efficiency",
    "save_figure",
    "self_cuts",
]

REFERENCE_SCORES: Mapping[str, tuple[float, float]] = {
    "Hopper-v5": (-20.272305, 3234.3),
    "HalfCheetah-v5": (-280.178953, 12135.0),
    "Walker2d-v5": (1.629008, 4592.3),
    "Ant-v5": (-325.6, 3879.7),
}
"""``(random, expert)`` returns of the MuJoCo tasks: D4RL's reference scores (measured on the ``-v2``
envs), the usual normalization ``(R - random) / (expert - random)`` of offline and online RL.
The paper does not say how it normalized; tasks without a reference are handled by
:func:`normalize_scores`."""

QUADRANTS = ("low Q̂ / low TD error", "low Q̂ / high TD error", "high Q̂ / low TD error", "high Q̂ / high TD error")
"""The replay-buffer quadrants of :func:`quadrant_fractions`, in its output order."""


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


# -- other sources of a run's scalars -------------------------------------------------------------
_LOG_BLOCK, _LOG_HEADER = 32768, 7
_WANDB_MAGIC = b":W&B"


def _wandb_records(path: Path) -> list[bytes]:
    """The raw records of a ``.wandb`` file: LevelDB-log framing (32 KiB blocks, 7-byte headers).

    A record header is ``crc32 (4) | length (2) | type (1)``; type 1 is a whole record, 2 / 3 / 4
    its first, middle and last fragments. A file still being written ends mid-record: the tail
    is dropped.
    """
    data = path.read_bytes()
    if data[:4] != _WANDB_MAGIC:
        raise ValueError(f"{path} is not a wandb transaction log (no {_WANDB_MAGIC!r} header)")
    records, pending, offset = [], b"", _LOG_HEADER  # the file header sits in the first block
    while offset + _LOG_HEADER <= len(data):
        left = _LOG_BLOCK - offset % _LOG_BLOCK
        if left < _LOG_HEADER:  # a block's trailer too short for a header is padding
            offset += left
            continue
        _, length, kind = struct.unpack("<IHB", data[offset : offset + _LOG_HEADER])
        start = offset + _LOG_HEADER
        if kind == 0 or start + length > len(data):
            break
        chunk, offset = data[start : start + length], start + length
        if kind == 1:
            records.append(chunk)
        elif kind == 2:
            pending = chunk
        elif kind == 3:
            pending += chunk
        elif kind == 4:
            records.append(pending + chunk)
            pending = b""
    return records


def _wandb_history_rows(path: Path) -> list[dict]:
    """The rows ``wandb.log`` wrote into one ``.wandb`` file, as ``{key: value}`` dicts.

    Raises:
        ValueError: if wandb is missing or the file is not a log this reader understands.
    """
    try:
        from wandb.proto import wandb_internal_pb2
    except ImportError as err:
        raise ValueError(f"reading {path} needs the wandb package ({err})") from None
    rows = []
    for raw in _wandb_records(path):
        record = wandb_internal_pb2.Record()
        try:
            record.ParseFromString(raw)
        except Exception as err:  # protobuf's DecodeError, or a format wandb changed
            raise ValueError(f"{path} is not a wandb transaction log this reader understands: {err}") from None
        if record.WhichOneof("record_type") == "history":
            rows.append(
                {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item}
            )
    return rows


def _wandb_run_files(run_dir: Path) -> list[Path]:
    """The ``run-<id>.wandb`` logs of the wandb runs under ``run_dir`` (offline or online), oldest first."""
    files = {
        path.resolve() for path in run_dir.rglob("run-*.wandb")
        if path.parent.name.startswith(("offline-run-", "run-"))
    }
    # Folder names are [offline-]run-<YYYYMMDD_HHMMSS>-<id>: order by the time stamp.
    return sorted(files, key=lambda path: path.parent.name.split("run-", 1)[1])


def read_wandb_scalars(run_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every scalar of the wandb runs under ``run_dir``, as :func:`read_scalars` returns them.

    Why: ``logger.backend=wandb`` (the sweeps) writes no CSV, and an offline run keeps its rows
    only in its binary ``run-<id>.wandb`` transaction log (no ``wandb-summary.json`` before a
    sync; an online run keeps the same log locally). This reads that log with wandb's own
    protobuf classes, without the network or the wandb service. TorchRL's ``WandbLogger`` logs
    each metric ``group/name`` beside its step in ``group/step``; without one, wandb's ``_step``
    is used. The log format is wandb's internal one: if a future wandb changes it, this raises a
    ``ValueError`` and the report lists the run as skipped (CSV logs stay the reliable path).

    Raises:
        FileNotFoundError: if ``run_dir`` holds no ``[offline-]run-*/run-*.wandb`` file.
        ValueError: if a log cannot be read.
    """
    files = _wandb_run_files(Path(run_dir))
    if not files:
        raise FileNotFoundError(f"no wandb run ([offline-]run-*/run-*.wandb) under {run_dir}")
    series: dict[str, list[tuple[float, float]]] = {}
    for path in files:  # a resumed run appends a new run folder: later rows win
        for row in _wandb_history_rows(path):
            for key, value in row.items():
                if key.startswith("_") or key == "step" or key.endswith("/step"):
                    continue
                if not isinstance(value, (int, float)) or isinstance(value, bool):
                    continue
                prefix, sep, _ = key.rpartition("/")
                step = row.get(f"{prefix}{sep}step", row.get("_step"))
                if step is not None:
                    series.setdefault(key, []).append((float(step), float(value)))
    metrics = {}
    for name, rows in series.items():
        rows = np.asarray(rows, dtype=np.float64)
        frames, index = np.unique(rows[::-1, 0], return_index=True)
        metrics[name] = np.stack([frames, rows[::-1, 1][index]], axis=1)
    return metrics


def read_run_scalars(run_dir: str | os.PathLike) -> tuple[dict[str, np.ndarray], str]:
    """A run's scalars and where they came from: ``"csv"`` (preferred) or ``"wandb"``.

    Raises:
        FileNotFoundError: if the run has neither a CSV log nor a wandb offline run.
    """
    try:
        return read_scalars(run_dir), "csv"
    except FileNotFoundError:
        pass
    try:
        return read_wandb_scalars(run_dir), "wandb"
    except FileNotFoundError:
        raise FileNotFoundError(f"no CSV log (*/scalars/) and no wandb run under {run_dir}") from None


def read_eval_positions(path: str | os.PathLike) -> np.ndarray:
    """The mazes' final evaluation positions a run wrote (``eval_positions.csv``): ``(n, 4)`` rows ``frames, episode, x, y``."""
    with open(path, newline="") as file:
        rows = [row for row in csv.reader(file) if row and row[0] != "frames"]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


def read_snapshot(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A ``least_snapshot_<frame>.npz`` of :class:`~torchrl_least.training.ReplaySnapshot`: ``q``, ``td_error``, ``frames``."""
    with np.load(path) as data:
        return {key: data[key] for key in data.files}


# -- statistics -----------------------------------------------------------------------------------
def group_curve(runs: Sequence[Mapping[str, np.ndarray]], metric: str) -> tuple[np.ndarray, np.ndarray]:
    """``(frames, values)`` of ``metric`` over several runs (seeds), at the frames they share.

    Runs of one configuration log at the same frames, so their mean needs no interpolation:
    the frames every run logged are used as they are (a run still going cuts the others to its
    length). Where the runs share fewer than two frames (other cadences), they are interpolated
    as :func:`aligned_curves` does.

    Returns:
        ``frames`` ``(num_frames,)`` and ``values`` ``(num_runs, num_frames)``; empty if no run has it.
    """
    curves = [run[metric] for run in runs if metric in run and len(run[metric])]
    if not curves:
        return np.zeros(0), np.zeros((0, 0))
    common = curves[0][:, 0]
    for curve in curves[1:]:
        common = np.intersect1d(common, curve[:, 0])
    if len(common) < 2 and len(curves) > 1:
        return aligned_curves([{metric: curve} for curve in curves], metric)
    values = np.stack([curve[np.searchsorted(curve[:, 0], common), 1] for curve in curves])
    return common, values


def frames_to_reach(frames: np.ndarray, values: np.ndarray, threshold: float) -> float:
    """The first frame at which ``values`` reaches ``threshold`` (``>=``); NaN if it never does.

    Examples:
        >>> frames_to_reach(np.array([0, 10, 20]), np.array([0.0, 0.5, 1.0]), 0.5)
        10.0
    """
    frames, values = np.asarray(frames, dtype=np.float64), np.asarray(values, dtype=np.float64)
    if frames.shape != values.shape or frames.ndim != 1:
        raise ValueError(f"frames and values must be 1-D of one shape, got {frames.shape} and {values.shape}")
    reached = np.flatnonzero(values >= threshold)
    return float(frames[reached[0]]) if reached.size else math.nan


def sample_efficiency(
    vanilla: tuple[np.ndarray, np.ndarray], least: tuple[np.ndarray, np.ndarray]
) -> dict[str, float]:
    """The paper's bar figure for one task: frames to reach the vanilla agent's best mean score.

    Args:
        vanilla: ``(frames, mean curve)`` of the vanilla group (mean over seeds).
        least: ``(frames, mean curve)`` of the LEAST group.

    Returns:
        ``best`` (the vanilla mean curve's maximum), ``vanilla_frames`` (where the vanilla curve
        first reaches it), ``least_frames`` (where the LEAST curve first reaches it, NaN if
        never) and ``ratio`` = least_frames / vanilla_frames (below 1: LEAST is faster).

    Examples:
        >>> out = sample_efficiency((np.array([0, 10, 20]), np.array([0, 2, 1])), (np.array([0, 10, 20]), np.array([3, 3, 3])))
        >>> out["best"], out["vanilla_frames"], out["least_frames"], out["ratio"]
        (2.0, 10.0, 0.0, 0.0)
    """
    frames, mean = vanilla
    if len(frames) == 0:
        raise ValueError("vanilla must hold a non-empty curve")
    best = float(np.max(mean))
    vanilla_frames = frames_to_reach(frames, mean, best)
    least_frames = frames_to_reach(*least, best) if len(least[0]) else math.nan
    ratio = least_frames / vanilla_frames if vanilla_frames > 0 else math.nan
    return {"best": best, "vanilla_frames": vanilla_frames, "least_frames": least_frames, "ratio": ratio}


def normalize_scores(task: str, scores, reference: tuple[float, float] | None = None) -> tuple[np.ndarray, str]:
    """Scores of ``task`` on a common scale (1 = expert), and how they were normalized.

    - the mazes (``pointmaze-*``): the logged 0-100 ``eval/normalized_score`` / 100;
    - MuJoCo tasks of :data:`REFERENCE_SCORES`: ``(R - random) / (expert - random)``;
    - DeepMind Control (a ``domain-task`` name): the return / 1000, DMC's maximum;
    - any other task (Humanoid-v5): ``reference`` if given, else ``(random, expert)`` must come
      from the caller; without either the scores are returned as they are.

    Args:
        task: ``env.name``.
        scores: raw scores (the maze score, or episode returns).
        reference: ``(low, high)`` to use for a task without a known one.
    """
    scores = np.asarray(scores, dtype=np.float64)
    if task.startswith("pointmaze-"):
        return scores / 100.0, "maze score / 100"
    low_high = REFERENCE_SCORES.get(task)
    if low_high is not None:
        low, high = low_high
        return (scores - low) / (high - low), f"(R - {low:g}) / ({high:g} - {low:g}), D4RL's random and expert"
    if "-" in task and not task[-1].isdigit():  # DMC's domain-task names carry no version
        return scores / 1000.0, "R / 1000 (DMC's maximum)"
    if reference is not None:
        low, high = reference
        if high <= low:
            raise ValueError(f"reference must be (low, high) with high > low, got {reference!r}")
        return (scores - low) / (high - low), f"(R - {low:g}) / ({high:g} - {low:g}), no published reference"
    return scores, "raw"


def iqm(scores) -> float:
    """The interquartile mean: the mean of the middle 50 % (``scipy.stats.trim_mean(x, 0.25)``, rliable's IQM).

    Examples:
        >>> iqm([0, 1, 2, 3, 4, 5, 6, 100])
        3.5
    """
    values = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    if values.size == 0:
        raise ValueError("scores must hold at least one value")
    cut = int(0.25 * values.size)
    return float(values[cut : values.size - cut].mean())


@dataclass(frozen=True)
class IQMEstimate:
    """The IQM of a variant's final scores and its bootstrap confidence interval.

    Attributes:
        iqm: the point estimate.
        low, high: the confidence interval.
        method: how the interval was computed (``rliable`` or the NumPy fallback).
    """

    iqm: float
    low: float
    high: float
    method: str


def iqm_interval(
    scores_per_task: Sequence, reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> IQMEstimate:
    """IQM over all runs of all tasks, with a stratified-bootstrap percentile interval.

    Stratified: each bootstrap sample redraws the runs within each task (rliable's default,
    Agarwal et al., 2021). With as many runs on every task this is ``rliable``'s
    ``get_interval_estimates``; with ragged tasks (rliable needs a runs × tasks matrix), or when
    rliable cannot be imported, the same stratified percentile bootstrap in NumPy.

    Args:
        scores_per_task: one 1-D array of runs' normalized scores per task.
        reps: bootstrap samples.
        confidence: the interval's coverage, in (0, 1).
        seed: seeds the bootstrap (the report is deterministic).
    """
    tasks = [np.asarray(scores, dtype=np.float64).ravel() for scores in scores_per_task]
    if not tasks or any(task.size == 0 for task in tasks):
        raise ValueError("scores_per_task must hold at least one task, each with at least one score")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps!r}")
    point = iqm(np.concatenate(tasks))
    if len({task.size for task in tasks}) == 1:
        try:
            from rliable import library as rly
            from rliable import metrics as rly_metrics
        except Exception as err:  # rliable's imports (arch, pandas) fail in many ways
            method = f"NumPy stratified bootstrap (rliable unavailable: {type(err).__name__})"
        else:
            matrix = np.stack(tasks, axis=1)  # (runs, tasks)
            # rliable's stratified resampling draws from NumPy's global RNG (np.random.choice),
            # whatever random_state says: seed it here and put it back afterwards.
            global_state = np.random.get_state()
            np.random.seed(seed)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", FutureWarning)  # arch: random_state is deprecated
                    _, intervals = rly.get_interval_estimates(
                        {"scores": matrix},
                        lambda x: np.array([rly_metrics.aggregate_iqm(x)]),
                        reps=reps,
                        confidence_interval_size=confidence,
                        random_state=np.random.RandomState(seed),
                    )
            finally:
                np.random.set_state(global_state)
            low, high = intervals["scores"][:, 0]
            return IQMEstimate(point, float(low), float(high), f"rliable stratified bootstrap, {reps} reps")
    else:
        method = "NumPy stratified bootstrap (tasks have different numbers of runs)"
    rng = np.random.default_rng(seed)
    samples = np.empty(reps)
    for rep in range(reps):
        samples[rep] = iqm(np.concatenate([task[rng.integers(0, task.size, task.size)] for task in tasks]))
    alpha = (1.0 - confidence) / 2
    low, high = np.percentile(samples, [100 * alpha, 100 * (1 - alpha)])
    return IQMEstimate(point, float(low), float(high), f"{method}, {reps} reps")


def quadrant_fractions(q, td_error, q_split: float | None = None, td_split: float | None = None) -> np.ndarray:
    """Fractions of transitions in each quadrant of (Q̂, TD error), in :data:`QUADRANTS` order.

    The paper's replay-buffer figure splits at the means of Q̂ and of the TD error (of the LEAST
    agent's buffer, so pass its means to split a vanilla agent's the same way). A value equal
    to the split counts as high; non-finite pairs are left out.

    Args:
        q, td_error: 1-D arrays, one entry per transition.
        q_split, td_split: the split points; ``None``: the mean of the given values.

    Returns:
        ``[low/low, low Q̂/high G, high Q̂/low G, high/high]``, summing to 1.

    Examples:
        >>> quadrant_fractions([0, 0, 0, 10], [0, 0, 10, 10]).tolist()
        [0.5, 0.25, 0.0, 0.25]
    """
    q, td_error = np.asarray(q, dtype=np.float64).ravel(), np.asarray(td_error, dtype=np.float64).ravel()
    if q.shape != td_error.shape:
        raise ValueError(f"q and td_error must have one entry per transition, got {q.shape} and {td_error.shape}")
    finite = np.isfinite(q) & np.isfinite(td_error)
    q, td_error = q[finite], td_error[finite]
    if q.size == 0:
        raise ValueError("q and td_error hold no finite pair")
    high_q = q >= (q.mean() if q_split is None else q_split)
    high_g = td_error >= (td_error.mean() if td_split is None else td_split)
    counts = np.array([(~high_q & ~high_g).sum(), (~high_q & high_g).sum(), (high_q & ~high_g).sum(), (high_q & high_g).sum()])
    return counts / q.size


@dataclass(frozen=True)
class SelfCuts:
    """Where the stop rule would cut the episodes of a reflection set (:func:`self_cuts`)."""

    first_cut: np.ndarray
    """``(K,)`` first step each episode would be cut at, -1 where it never would be."""
    omega_above_one: np.ndarray
    """``(K,)`` whether ω > 1 (G below ``omega_scale`` × the column's median G) at that cut."""
    q_below_center: np.ndarray
    """``(K,)`` whether the episode's Q̂ was already below the column's center ε at that cut."""
    returns: np.ndarray
    """``(K,)`` the episodes' returns (NaN where the set did not store them)."""

    @property
    def cut(self) -> np.ndarray:
        """``(K,)`` whether the rule would cut each episode at all."""
        return self.first_cut >= 0

    def cut_fraction(self, before: int | None = None) -> float:
        """Share of the episodes cut at all (``before=None``) or at a step ``< before``."""
        cut = self.cut
        if before is not None:
            cut &= self.first_cut < before
        return float(cut.mean())

    def median_cut_step(self) -> float:
        """The lower median of the first-cut steps of the episodes cut (NaN if none is)."""
        steps = np.sort(self.first_cut[self.cut])
        return float(steps[(steps.size - 1) // 2]) if steps.size else math.nan

    def mean_returns(self) -> tuple[float, float]:
        """``(cut, kept)``: the mean return of the episodes the rule would cut and of the others.

        NaN for a side with no episode, or where the returns are unknown.
        """
        known = np.isfinite(self.returns)
        cut, kept = known & self.cut, known & ~self.cut
        return (float(self.returns[cut].mean()) if cut.any() else math.nan,
                float(self.returns[kept].mean()) if kept.any() else math.nan)


def self_cuts(
    q_history,
    td_error_history,
    lengths,
    returns=None,
    *,
    omega_scale: float = 0.5,
    statistic: str = "median",
    use_td_weight: bool = True,
    clip: str = "band",
    omega_band: tuple[float, float] = (0.25, 0.75),
) -> SelfCuts:
    """Replay LEAST's stop rule on the episodes of a reflection set against that set's own thresholds.

    A diagnostic of how aggressive the rule is on the data it is calibrated on: at step ``i`` of
    stored episode ``k`` it compares Q̂ ``q_history[k, i]`` with τ_i computed, as
    :class:`~torchrl_least.LEAST` does (the same :func:`~torchrl_least.functional.rule_threshold`),
    from the whole set's column statistics and the episode's own TD error
    ``td_error_history[k, i]``. A rule that cuts a large share of the episodes that define
    "typical" cuts far more than the paper's "unpromising" ones; with ``returns`` the result
    also tells whether the episodes it would cut are the poor ones
    (:meth:`SelfCuts.mean_returns`). Each episode takes part in its own statistics (with
    ``K`` = 150 that moves a median by at most one rank).

    Args:
        q_history, td_error_history: ``(K, L)`` histories ``B_Q`` and ``B_G`` (entries at or
            after an episode's length are ignored).
        lengths: ``(K,)`` episode lengths.
        returns: ``(K,)`` episode returns, or ``None`` (unknown: NaN).
        omega_scale, statistic, use_td_weight, clip, omega_band: as in :class:`~torchrl_least.LEAST`.

    Examples:
        >>> import numpy as np
        >>> q = np.array([[1.0, 5.0], [2.0, 6.0], [3.0, 1.0]])
        >>> cuts = self_cuts(q, np.ones_like(q), np.array([2, 2, 2]), np.array([0.0, 9.0, 1.0]), use_td_weight=False)
        >>> cuts.first_cut.tolist()  # τ = the lower medians (2, 5): episode 0 at step 0, 2 at step 1
        [0, -1, 1]
        >>> cuts.mean_returns()
        (0.5, 9.0)
    """
    if clip not in CLIP_MODES:
        raise ValueError(f"clip must be one of {CLIP_MODES}, got {clip!r}")
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {STATISTICS}, got {statistic!r}")
    omega_band = check_omega_band(omega_band)
    q = np.asarray(q_history, dtype=np.float64)
    td_error = np.asarray(td_error_history, dtype=np.float64)
    lengths = np.asarray(lengths)
    if q.ndim != 2 or td_error.shape != q.shape:
        raise ValueError(f"q_history and td_error_history must be (K, L) arrays of one shape, got {q.shape} and {td_error.shape}")
    if lengths.shape != (q.shape[0],):
        raise ValueError(f"lengths must have shape ({q.shape[0]},), got {lengths.shape}")
    returns = np.full(q.shape[0], math.nan) if returns is None else np.asarray(returns, dtype=np.float64)
    if returns.shape != (q.shape[0],):
        raise ValueError(f"returns must have shape ({q.shape[0]},), got {returns.shape}")
    valid = np.arange(q.shape[1])[None, :] < lengths[:, None]
    td_error = np.where(valid, td_error, np.nan)  # B_G keeps no value past an episode's end
    q_center, q_min, q_max = (np.broadcast_to(stat[None, :], q.shape) for stat in column_summary(q, statistic))
    td_center = np.broadcast_to(column_summary(td_error, statistic)[0][None, :], q.shape)
    threshold = rule_threshold(
        q_center, q_min, q_max, td_center, td_error,
        omega_scale=omega_scale, use_td_weight=use_td_weight, clip=clip, omega_band=omega_band,
    )
    with np.errstate(invalid="ignore"):
        cut = stop_decision(q, threshold) & valid
        omega = loss_ratio_weight(td_center, td_error, omega_scale)
    rows = np.arange(q.shape[0])
    first = np.where(cut.any(axis=1), cut.argmax(axis=1), -1)
    at = np.maximum(first, 0)
    hit = first >= 0
    return SelfCuts(
        first_cut=first,
        omega_above_one=hit & (omega[rows, at] > 1),
        q_below_center=hit & (q[rows, at] < q_center[rows, at]),
        returns=returns,
    )
