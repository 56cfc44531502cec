"""The paper's statistics over seeds: mean curves, frames to the vanilla best, normalized scores, IQM with
stratified-bootstrap intervals (``rliable``), and the replay-buffer quadrants of Q̂ and TD error.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "aligned_curves",
    "QUADRANTS",
    "REFERENCE_EPISODE_STEPS",
    "REFERENCE_SCORES",
    "IQMEstimate",
    "ProbabilityEstimate",
    "frames_to_reach",
    "group_curve",
    "iqm",
    "iqm_interval",
    "normalize_scores",
    "probability_of_improvement",
    "quadrant_fractions",
    "sample_efficiency",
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


REFERENCE_EPISODE_STEPS = 1000
"""The episode length :data:`REFERENCE_SCORES` were measured with: runs of another length are not normalized by them."""


QUADRANTS = ("low Q̂ / low TD error", "low Q̂ / high TD error", "high Q̂ / low TD error", "high Q̂ / high TD error")
"""The replay-buffer quadrants of :func:`quadrant_fractions`, in its output order."""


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


@dataclass(frozen=True)
class ProbabilityEstimate:
    """P(X > Y): the probability that a run of X scores above a run of Y, with its confidence interval."""

    probability: float
    low: float
    high: float
    method: str


def probability_of_improvement(
    scores_x, scores_y, reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> ProbabilityEstimate:
    """rliable's probability of improvement P(X > Y) on one task, with its stratified-bootstrap interval.

    P(X > Y) is the Mann-Whitney U statistic over the runs' pairs: the share of (x, y) pairs
    with x > y, ties counting one half (Agarwal et al., 2021). The interval redraws X's and Y's
    runs independently. With rliable unavailable, the same in NumPy.

    Examples:
        >>> probability_of_improvement([0.5, 0.6, 0.7], [0.4, 0.45, 0.8]).probability
        0.6666666666666666
    """
    x = np.asarray(scores_x, dtype=np.float64).ravel()
    y = np.asarray(scores_y, dtype=np.float64).ravel()
    if x.size == 0 or y.size == 0 or not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError(f"scores_x and scores_y must be non-empty and finite, got {x!r} and {y!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")

    def u_statistic(a: np.ndarray, b: np.ndarray) -> float:
        return float(((a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :])).mean())

    point = u_statistic(x, y)
    try:
        from rliable import library as rly
        from rliable import metrics as rly_metrics
    except Exception as err:  # rliable's imports (arch, pandas) fail in many ways
        method = f"NumPy stratified bootstrap (rliable unavailable: {type(err).__name__})"
    else:
        global_state = np.random.get_state()  # rliable resamples with NumPy's global RNG
        np.random.seed(seed)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FutureWarning)
                _, intervals = rly.get_interval_estimates(
                    {"pair": (x[:, None], y[:, None])}, rly_metrics.probability_of_improvement, reps=reps,
                    confidence_interval_size=confidence, random_state=np.random.RandomState(seed),
                )
        finally:
            np.random.set_state(global_state)
        low, high = np.asarray(intervals["pair"]).ravel()
        return ProbabilityEstimate(point, float(low), float(high), f"rliable stratified bootstrap, {reps} reps")
    rng = np.random.default_rng(seed)
    samples = [u_statistic(x[rng.integers(0, x.size, x.size)], y[rng.integers(0, y.size, y.size)]) for _ in range(reps)]
    alpha = (1.0 - confidence) / 2
    low, high = np.percentile(samples, [100 * alpha, 100 * (1 - alpha)])
    return ProbabilityEstimate(point, float(low), float(high), f"{method}, {reps} reps")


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
