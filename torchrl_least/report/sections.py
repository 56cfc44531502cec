"""The report's sections, gathered: each draws its figure (when there is data) and returns its markdown lines.

Every section takes the groups of :func:`~torchrl_least.report.runs.group_runs` and the output
folder; a section without data says what it needs instead of drawing an empty figure. They live
in ``scores``, ``cuts``, ``quadrants`` and ``maze``; ``tables`` formats their tables.
"""

from torchrl_least.report.cuts import cut_diagnostics_section, least_stats_section, noise_schedule_section
from torchrl_least.report.maze import MAZE_FIGURES, maze_heatmaps_section, maze_section
from torchrl_least.report.quadrants import quadrants_section
from torchrl_least.report.scores import (
    fau_section,
    final_scores_section,
    learning_curves_section,
    sample_efficiency_section,
)
from torchrl_least.report.tables import table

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
