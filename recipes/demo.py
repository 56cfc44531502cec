"""The README's main job: SAC vs SAC+LEAST on the medium dead-end PointMaze, in a few minutes.

Runs ``recipes/sac_least.py`` twice from the same seed — LEAST off (vanilla SAC) and on — side
by side (one process each, one thread each: that is what a 2-core machine runs best), then runs
the report (:mod:`torchrl_least.report`) on their run folders — learning curves, what LEAST cut
and when, the would-cut vs kept returns of the shadow evaluation, final positions, ... in
``runs/demo/report.md`` and its PNGs — and prints a one-line summary: the final scores, the share
of training episodes LEAST cut and at which step, and, from the shadow evaluation (a view of the
training LEAST that never cuts), the mean return of the evaluation episodes it would have cut
beside those it would have kept. That last pair says whether LEAST picks the poor trajectories,
even at a budget where neither agent reaches the goal.

    python recipes/demo.py                  # ~5 minutes on 2 CPU cores
    python recipes/demo.py --frames 50000   # longer, closer to the paper's regime

The budget is far below the paper's 1e6 frames: the demo shows the machinery end to end
(cuts, the noise schedule, the evaluation score), not the paper's final numbers.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a clone without installing

from torchrl_least.analysis import read_scalars  # noqa: E402
from torchrl_least.report import write_report  # noqa: E402

VARIANTS = {"SAC": "false", "SAC+LEAST": "true"}
REPORT_REPS = 1000  # bootstrap samples of the report's IQM intervals (two runs: a fraction of a second)


def launch(label: str, enabled: str, args, log_dir: Path) -> subprocess.Popen:
    overrides = [
        "env.name=pointmaze-medium",
        f"seed={args.seed}",
        f"least.enabled={enabled}",
        f"collector.total_frames={args.frames}",
        f"collector.init_random_frames={args.random_frames}",
        "collector.frames_per_batch=500",
        f"least.start_frames={args.start_frames}",
        f"least.init_episodes={args.init_episodes}",
        f"logger.eval_every={args.eval_every}",
        "logger.log_every=1",
        "logger.eval_episodes=5",
        "logger.backend=csv",
        f"logger.log_dir={log_dir}",
        "checkpoint.every=0",
        "resume=null",  # a demo run again trains again (resume=auto would find the last demo finished)
        f"hydra.run.dir={log_dir}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    log = open(log_dir.parent / f"{log_dir.name}.log", "w")
    print(f"[demo] {label}: python recipes/sac_least.py {' '.join(overrides)}")
    return subprocess.Popen([sys.executable, str(ROOT / "recipes" / "sac_least.py"), *overrides],
                            stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)


def last(metrics: dict, name: str, default=float("nan")) -> float:
    values = metrics.get(name)
    return float(values[-1, 1]) if values is not None and len(values) else default


def mean_from(metrics: dict, name: str, start: int) -> float:
    """The mean of a metric's logged values from frame ``start`` on (NaN if none)."""
    values = metrics.get(name)
    if values is None:
        return float("nan")
    values = values[values[:, 0] >= start, 1]
    return float(values.mean()) if len(values) else float("nan")


def least_summary(least: dict, run_dir: Path, start: int) -> str:
    """What LEAST cut in training and what its shadow said of the evaluation episodes, in one phrase."""
    from torchrl_least.training import STOP_STEPS_FILE, read_stop_steps
    from torchrl_least.training.batch_metrics import histogram_median

    steps = run_dir / STOP_STEPS_FILE
    counts = read_stop_steps(steps) if steps.exists() else None
    median = f"{histogram_median(counts)}" if counts is not None and counts.sum() else "—"
    share = mean_from(least, "least/cut_fraction", start)
    would = mean_from(least, "eval/would_cut_fraction", start)
    return (
        f"LEAST cut {last(least, 'least/num_cuts', 0):.0f} training episodes ({100 * share:.0f} % of those "
        f"after its start, median step {median}) | shadow eval: would cut {100 * would:.0f} % of eval "
        f"episodes, return {mean_from(least, 'eval/would_cut_return', start):.0f} (would-cut) vs "
        f"{mean_from(least, 'eval/kept_return', start):.0f} (kept)"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=12_000, help="frames per agent")
    parser.add_argument("--random-frames", type=int, default=2_000, help="uniform-random warm-up frames")
    parser.add_argument("--start-frames", type=int, default=None, help="LEAST's start; default: a third of --frames")
    parser.add_argument("--init-episodes", type=int, default=40, help="LEAST's initial reflection-set size")
    parser.add_argument("--eval-every", type=int, default=2_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "demo")
    args = parser.parse_args()
    if args.start_frames is None:
        args.start_frames = args.frames // 3
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    procs = {label: launch(label, enabled, args, args.out / label.replace("+", "_").lower())
             for label, enabled in VARIANTS.items()}
    failed = [label for label, proc in procs.items() if proc.wait() != 0]
    if failed:
        for label in failed:
            print(f"[demo] {label} failed; its log: {args.out / (label.replace('+', '_').lower() + '.log')}")
        return 1
    report = write_report(args.out, args.out, reps=REPORT_REPS)  # learning_curves.png and the other figures
    least_dir = args.out / "sac_least"
    vanilla, least = (read_scalars(args.out / label.replace("+", "_").lower()) for label in VARIANTS)
    print(
        f"[demo] {args.frames} frames in {time.perf_counter() - start:.0f} s | final normalized score: "
        f"SAC {last(vanilla, 'eval/normalized_score'):.1f}, SAC+LEAST {last(least, 'eval/normalized_score'):.1f} "
        f"| {least_summary(least, least_dir, args.start_frames)} "
        f"| plot: {args.out / 'learning_curves.png'} | report: {report}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
