"""``python -m torchrl_least.report RUNS_DIR --out DIR``: the paper's figures and tables from run folders.

A run folder is what a recipe writes to its ``logger.log_dir``: ``config.yaml`` (the resolved
config), a CSV log (``<exp_name>/scalars/``, the default) or a wandb run (``wandb/``), and
the diagnostics of :mod:`torchrl_least.training.evaluation` and :mod:`~torchrl_least.training.snapshots` (``eval_positions.csv``,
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
import sys
from collections.abc import Sequence
from pathlib import Path

from torchrl_least.report.runs import (
    ALGORITHM_LABELS,
    CONFIG_FILE,
    Group,
    Run,
    find_runs,
    group_runs,
    score_metric,
    vanilla_of,
)
from torchrl_least.report.sections import (
    FIGURES,
    cut_diagnostics_section,
    fau_section,
    final_scores_section,
    learning_curves_section,
    least_stats_section,
    maze_heatmaps_section,
    maze_section,
    noise_schedule_section,
    quadrants_section,
    sample_efficiency_section,
    table,
)

__all__ = [
    "ALGORITHM_LABELS",
    "CONFIG_FILE",
    "FIGURES",
    "Group",
    "Run",
    "find_runs",
    "group_runs",
    "main",
    "score_metric",
    "vanilla_of",
    "write_report",
]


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
    lines += table(["task", "group", "seeds", "log", "run folders"], [
        [g.task, g.label, ", ".join(map(str, g.seeds)), "/".join(sorted({r.source for r in g.runs})),
         ", ".join(f"`{_relative(r.path, runs_dir)}`" for r in g.runs)] for g in groups]) + [""]
    without_buffer = [(run, frames) for run in runs for frames in run.resumes_without_buffer]
    if without_buffer:
        lines += ["Runs resumed without their replay buffer (the buffer refilled from there, so these runs "
                  "differ from uninterrupted ones):", ""]
        lines += [f"- `{_relative(run.path, runs_dir)}`: at {frames:,} frames" for run, frames in without_buffer] + [""]
    if skipped:
        lines += ["Skipped folders:", ""] + [f"- `{_relative(path, runs_dir)}`: {why}" for path, why in skipped] + [""]
    lines += learning_curves_section(groups, out)
    lines += sample_efficiency_section(groups, out)
    lines += final_scores_section(groups, out, reps, seed)
    lines += noise_schedule_section(groups, out)
    lines += least_stats_section(groups, out)
    lines += cut_diagnostics_section(groups, out)
    lines += quadrants_section(groups, out, snapshot_frame)
    lines += maze_heatmaps_section(groups, out)
    lines += maze_section(groups, out)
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
