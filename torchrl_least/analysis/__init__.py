"""Read the recipes' logs and turn them into the paper's statistics and figures.

- :mod:`~torchrl_least.analysis.logs`: a run's CSV or wandb scalars, end positions and replay snapshots;
- :mod:`~torchrl_least.analysis.statistics`: curves over seeds, frames to the vanilla best,
  normalized scores, IQM with bootstrap intervals, the replay-buffer quadrants;
- :mod:`~torchrl_least.analysis.plots`: learning-curve figures, PNGs written headless;
- :mod:`~torchrl_least.analysis.stop_replay`: :func:`self_cuts`, the stop rule replayed on a
  reflection set's own episodes.
"""

from torchrl_least.analysis.logs import (
    read_eval_positions,
    read_run_scalars,
    read_scalars,
    read_snapshot,
    read_wandb_scalars,
)
from torchrl_least.analysis.plots import (
    get_pyplot,
    plot_curve_grid,
    plot_learning_curves,
    save_figure,
)
from torchrl_least.analysis.statistics import (
    QUADRANTS,
    REFERENCE_EPISODE_STEPS,
    REFERENCE_SCORES,
    IQMEstimate,
    ProbabilityEstimate,
    aligned_curves,
    frames_to_reach,
    group_curve,
    iqm,
    iqm_interval,
    normalize_scores,
    probability_of_improvement,
    quadrant_fractions,
    sample_efficiency,
)
from torchrl_least.analysis.stop_replay import (
    SelfCuts,
    self_cuts,
)
from torchrl_least.functional import CLIP_MODES

__all__ = [
    "CLIP_MODES",
    "QUADRANTS",
    "REFERENCE_EPISODE_STEPS",
    "REFERENCE_SCORES",
    "IQMEstimate",
    "ProbabilityEstimate",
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
    "probability_of_improvement",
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
