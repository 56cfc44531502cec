"""Files a LEAST run leaves beside its logs, so anyone can judge whether LEAST cuts the right episodes.

- ``least_stop_steps.csv``: how many episodes LEAST cut at each intra-episode step (``step,count``
  rows, 0-based, every step from 0 to ``L - 1``), the run's whole history so far: the report's
  cut-step histogram. Rewritten as the run goes (the counts live in the transform's state, so a
  resumed run continues them).
- ``reflection_set_<frame>.npz``: the active reflection set when LEAST started (the first batch
  boundary at or after ``least.start_frames``): ``q``, ``td_error``, ``lengths``, ``returns``,
  newest episode first. Its episodes were played before any cut, so replaying the rule on them
  (:func:`torchrl_least.analysis.self_cuts`, ``results/diagnose_stop_rule.py``) tells how many of
  the episodes that define "typical" the rule would cut, and whether they are the poor ones.
  Written once, never pruned (checkpoints are), and small: ``4 × K × L`` floats at most.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from torchrl_least import LEAST
from torchrl_least.reflection_set import ReflectionSet

__all__ = [
    "START_SET_PATTERN",
    "STOP_STEPS_FILE",
    "LeastRunFiles",
    "active_set_arrays",
    "find_start_set",
    "read_stop_steps",
    "write_stop_steps",
]

STOP_STEPS_FILE = "least_stop_steps.csv"
"""``<log_dir>/`` file of the cut-step histogram: a ``step,count`` row per intra-episode step."""

START_SET_PATTERN = re.compile(r"reflection_set_(\d+)\.npz")
"""``<log_dir>/reflection_set_<frame>.npz``: the active reflection set at LEAST's start."""


def active_set_arrays(reflection_set: ReflectionSet) -> dict[str, np.ndarray]:
    """The active set's ``q``, ``td_error`` (``(K, L)``), ``lengths`` and ``returns`` (``(K,)``), newest first."""
    rows = reflection_set.active_rows()
    return {
        "q": reflection_set.q_history[rows].numpy().copy(),
        "td_error": reflection_set.td_error_history[rows].numpy().copy(),
        "lengths": reflection_set.episode_lengths[rows].numpy().copy(),
        "returns": reflection_set.episode_returns[rows].numpy().copy(),
    }


def write_stop_steps(path: str | os.PathLike, counts) -> Path:
    """Writes a cut-step histogram as ``step,count`` rows (atomically: a crash leaves the old file)."""
    path = Path(path)
    counts = np.asarray(counts, dtype=np.int64)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w") as file:
        file.write("step,count\n")
        file.writelines(f"{step},{count}\n" for step, count in enumerate(counts))
    os.replace(tmp, path)
    return path


def read_stop_steps(path: str | os.PathLike) -> np.ndarray:
    """The ``(L,)`` counts of a ``least_stop_steps.csv`` (index = step)."""
    rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=np.int64)
    counts = np.zeros(int(rows[:, 0].max()) + 1 if rows.size else 0, dtype=np.int64)
    counts[rows[:, 0]] = rows[:, 1]
    return counts


def find_start_set(run_dir: str | os.PathLike, start_frames: int | None = None) -> Path | None:
    """The run's ``reflection_set_<frame>.npz``: the earliest at or after ``start_frames`` (``None`` if none)."""
    found = []
    for path in Path(run_dir).glob("reflection_set_*.npz"):
        match = START_SET_PATTERN.fullmatch(path.name)
        if match and (start_frames is None or int(match.group(1)) >= start_frames):
            found.append((int(match.group(1)), path))
    return min(found)[1] if found else None


class LeastRunFiles:
    """Keeps a recipe's LEAST files (module docstring) up to date; a no-op for a vanilla run.

    Call :meth:`update` after each collected batch: it writes the start set once, at the first
    batch boundary with ``frames >= start_frames`` (a resumed run that has one keeps it), and
    rewrites the cut-step histogram every ``every`` frames and with ``final=True``.

    Args:
        least: the run's training transform, or ``None``.
        log_dir: the run folder.
        every: frames between two rewrites of the histogram.
    """

    def __init__(self, least: LEAST | None, log_dir: str | os.PathLike, every: int = 10_000) -> None:
        self.least = least
        self.log_dir = Path(log_dir)
        self.every = max(1, int(every))
        self._next_write = 0
        self._start_saved: bool | None = True if least is None else None  # None: not looked up yet

    def update(self, frames: int, final: bool = False) -> None:
        least = self.least
        if least is None:
            return
        if self._start_saved is None:  # read once the run has started: a fresh start moved old sets aside
            self._start_saved = find_start_set(self.log_dir, least.start_frames) is not None
        if not self._start_saved and least.active:  # start_frames seen and init_episodes stored
            self.log_dir.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(self.log_dir / f"reflection_set_{frames}.npz", **active_set_arrays(least.reflection_set))
            self._start_saved = True
        if final or frames >= self._next_write:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            write_stop_steps(self.log_dir / STOP_STEPS_FILE, least.stop_step_counts.numpy())
            self._next_write = (frames // self.every + 1) * self.every
