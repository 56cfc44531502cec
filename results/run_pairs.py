"""What the per-seed tables of results/README.md share: an experiment's finished vanilla / LEAST pairs and their cells.

``results/maze_seeds.py`` (the small maze, §3d) and ``results/mujoco_seeds.py`` (Walker2d) read
their rows from the committed run folders with these, and write them between markers with
:func:`write_readme_block`.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchrl_least.analysis import quadrant_fractions, read_snapshot  # noqa: E402
from torchrl_least.report import Run, find_runs  # noqa: E402
from torchrl_least.report.cuts import active_frame  # noqa: E402
from torchrl_least.report.quadrants import snapshot_means, snapshot_paths  # noqa: E402
from torchrl_least.report.tables import replace_block  # noqa: E402
from torchrl_least.training.diagnostics import STOP_STEPS_FILE, read_stop_steps  # noqa: E402

README = ROOT / "results" / "README.md"


ARMS = ("vanilla", "least", "cuts", "noise")
"""Walker2d's 2 × 2: neither, cuts and the noise schedule, cuts only (σ stays σ*), the noise schedule only (shadow)."""


def arm(run: Run) -> str:
    """Which of :data:`ARMS` ``run`` is, from its config.

    Examples:
        >>> from pathlib import Path
        >>> def run(**config): return Run(Path("."), config, "td3", {}, "csv")
        >>> arm(run(**{"least.enabled": False})), arm(run(**{"least.enabled": True, "noise.sigma_max": 0.3, "noise.sigma_min": 0.1}))
        ('vanilla', 'least')
        >>> arm(run(**{"least.enabled": True, "noise.sigma_max": 0.1, "noise.sigma_min": 0.1}))
        'cuts'
        >>> arm(run(**{"least.enabled": True, "least.noise_only": True, "noise.sigma_max": 0.3, "noise.sigma_min": 0.1}))
        'noise'
    """
    if not run.least:
        return "vanilla"
    if run.config.get("least.noise_only", False):
        return "noise"
    if "noise.sigma_max" in run.config and run.config["noise.sigma_max"] == run.config.get("noise.sigma_min"):
        return "cuts"
    return "least"


def finished_arms(runs_dir: Path) -> dict[int, dict[str, Run]]:
    """``seed -> {arm: run}`` of every finished run (``DONE``) under ``runs_dir``, by seed."""
    by_seed: dict[int, dict[str, Run]] = {}
    for run in find_runs(runs_dir)[0]:
        if not (run.path / "DONE").exists():
            continue
        name = arm(run)
        if name in by_seed.setdefault(run.seed, {}):
            raise ValueError(f"two finished {name} runs of seed {run.seed} under {runs_dir}: "
                             f"{by_seed[run.seed][name].path} and {run.path}")
        by_seed[run.seed][name] = run
    return dict(sorted(by_seed.items()))


def finished_pairs(runs_dir: Path) -> list[tuple[Run, Run]]:
    """``(vanilla, LEAST)`` of every seed under ``runs_dir`` whose two runs are both finished (``DONE``), by seed.

    LEAST is the full arm (cuts and the noise schedule); the 2 × 2's other arms are left out.
    """
    return [(arms["vanilla"], arms["least"]) for arms in finished_arms(runs_dir).values()
            if "vanilla" in arms and "least" in arms]


def start_frame(run: Run) -> float:
    """The first frame LEAST was active at (``least/active``): every "once active" cell counts from it."""
    return active_frame(run)


def percent(value: float, digits: int = 0) -> str:
    """``value`` (a share) as a percentage, ``—`` for NaN.

    Examples:
        >>> percent(0.6474, 1), percent(float("nan"))
        ('64.7 %', '—')
    """
    return "—" if math.isnan(value) else f"{100 * value:.{digits}f} %"


def last_snapshot(run: Run) -> tuple[int, dict[str, np.ndarray]] | None:
    """The run's last ``least_snapshot_<frame>.npz`` as ``(frame, arrays)``, or ``None``."""
    found = snapshot_paths(run)
    if not found:
        return None
    frame = max(found)
    return frame, read_snapshot(found[frame])


def seed_splits(least: Run) -> tuple[float, float] | None:
    """The means of Q̂ and TD error of the LEAST run's last snapshot: where the paper splits both agents of a seed."""
    snapshot = last_snapshot(least)
    return snapshot_means([snapshot[1]]) if snapshot is not None else None


def quadrants_text(run: Run, splits: tuple[float, float] | None) -> str:
    """``frame: f1, f2, f3, f4``: the replay quadrants of the run's last snapshot at ``splits`` (``—`` without one)."""
    snapshot = last_snapshot(run)
    if snapshot is None or splits is None:
        return "—"
    frame, arrays = snapshot
    fractions = quadrant_fractions(arrays["q"], arrays["td_error"], *splits)
    return f"{frame:,}: " + ", ".join(f"{fraction:.3f}" for fraction in fractions)


def cut_steps_text(run: Run) -> str:
    """``median (10th–90th)`` of the steps LEAST cut at (0-based, ``least_stop_steps.csv``), ``—`` without cuts."""
    path = run.path / STOP_STEPS_FILE
    counts = read_stop_steps(path) if path.exists() else None
    if counts is None or counts.sum() <= 0:
        return "—"
    steps = np.repeat(np.arange(counts.size), counts.astype(np.int64))
    low, median, high = np.percentile(steps, [10, 50, 90])
    return f"{median:.0f} ({low:.0f}–{high:.0f})"


def cut_share(episodes: dict[str, np.ndarray], start: float) -> float:
    """The share of the training episodes that ended after ``start`` that LEAST cut (NaN when none ended after it)."""
    cut = episodes["cut"][episodes["frames"] > start]
    return float(cut.mean()) if cut.size else math.nan


def cuts_text(episodes: dict[str, np.ndarray], start: float) -> str:
    """``N of M (x %)``: the training episodes cut among those that ended after ``start`` (``train_episodes.csv``)."""
    cut = episodes["cut"][episodes["frames"] > start].astype(bool)
    return f"{cut.sum():,} of {cut.size:,} ({percent(cut_share(episodes, start), 1)})"


def write_readme_block(name: str, text: str) -> None:
    """Put ``text`` between results/README.md's ``<!-- NAME:start -->`` and ``<!-- NAME:end -->`` markers."""
    README.write_text(replace_block(README.read_text(), name, text))
