"""Training-phase frames/s of the recipes with LEAST off and on, on HalfCheetah-v5.

Each run is a fresh recipe process (``recipes/<algo>_least.py``): ``--warmup-frames`` of random
actions, then ``--train-frames`` of training at UTD 1, batch 256 (the SOTA defaults). With LEAST
on, ``least.start_frames`` is the end of the warm-up and ``least.init_episodes`` the warm-up's
episode count, so LEAST is active and cutting for the whole measured phase. The figure is the
recipe's own ``time/training_fps``: frames collected while training over the wall time spent
collecting and updating (evaluation and checkpoints off). Runs alternate off / on (the order
flips every repeat), so drifting machine load hits both alike; the table shows the median of
``--repeats`` runs and the on / off ratio of the medians.

Examples::

    python benchmarks/recipe_throughput.py                      # TD3 and SAC, 3 repeats, a few minutes
    python benchmarks/recipe_throughput.py --algorithms td3 --repeats 5 --train-frames 5000
    python benchmarks/recipe_throughput.py --num-envs 4         # batched collection
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
EPISODE_LENGTH = 1000  # HalfCheetah's time limit


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithms", nargs="+", default=["td3", "sac"], choices=["td3", "sac", "redq"])
    parser.add_argument("--repeats", type=int, default=3, help="runs per algorithm and setting (median)")
    parser.add_argument("--warmup-frames", type=int, default=1000, help="random-action frames before training")
    parser.add_argument("--train-frames", type=int, default=1000, help="measured training frames per run")
    parser.add_argument("--frames-per-batch", type=int, default=200)
    parser.add_argument("--num-envs", type=int, default=1, help="collector.num_envs")
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--threads", type=int, default=None,
        help="torch / OpenMP threads per run (OMP_NUM_THREADS); 1 is steadier on a shared machine",
    )
    parser.add_argument("overrides", nargs="*", help="extra Hydra overrides for every run")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.train_frames < args.frames_per_batch:
        parser.error("need --repeats >= 1 and --train-frames >= --frames-per-batch")
    return args


def run_once(algorithm: str, least: bool, args: argparse.Namespace, workdir: Path) -> float:
    """One recipe run; returns its ``time/training_fps``."""
    log_dir = workdir / f"{algorithm}_{'on' if least else 'off'}_{time.monotonic_ns()}"
    overrides = [
        f"env.name={args.env}",
        f"device={args.device}",
        f"collector.total_frames={args.warmup_frames + args.train_frames}",
        f"collector.init_random_frames={args.warmup_frames}",
        f"collector.frames_per_batch={args.frames_per_batch}",
        f"collector.num_envs={args.num_envs}",
        "optim.utd_ratio=1.0",
        "optim.batch_size=256",
        f"least.enabled={str(least).lower()}",
        f"least.start_frames={args.warmup_frames}",
        f"least.init_episodes={max(1, args.warmup_frames // EPISODE_LENGTH)}",
        "logger.backend=csv",
        f"logger.log_dir={log_dir}",
        "logger.eval_every=0",
        "logger.log_every=1000000",
        "checkpoint.every=0",
        f"hydra.run.dir={log_dir / 'hydra'}",
        *args.overrides,
    ]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    if args.threads is not None:
        env["OMP_NUM_THREADS"] = str(args.threads)
    proc = subprocess.run(
        [sys.executable, str(RECIPES / f"{algorithm}_least.py"), *overrides],
        cwd=workdir, env=env, capture_output=True, text=True,
    )
    if proc.returncode:
        raise RuntimeError(f"{algorithm} (least={least}) failed:\n{proc.stderr[-3000:]}")
    files = list(log_dir.glob("*/scalars/time/training_fps.csv"))
    if not files:
        raise RuntimeError(f"{algorithm} (least={least}) logged no time/training_fps under {log_dir}")
    with open(files[0]) as file:
        return float(list(csv.reader(file))[-1][1])


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    results: dict[tuple[str, bool], list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="recipe_throughput_") as tmp:
        for repeat in range(args.repeats):
            for algorithm in args.algorithms:
                order = (False, True) if repeat % 2 == 0 else (True, False)
                for least in order:
                    fps = run_once(algorithm, least, args, Path(tmp))
                    results.setdefault((algorithm, least), []).append(fps)
                    print(f"  repeat {repeat + 1}/{args.repeats} {algorithm:4s} LEAST {'on ' if least else 'off'}: "
                          f"{fps:7.1f} frames/s", flush=True)
    print()
    threads = args.threads if args.threads is not None else os.environ.get("OMP_NUM_THREADS", "torch default")
    print(f"{args.env}, UTD 1, batch 256, {args.num_envs} env(s), {args.warmup_frames} warm-up + "
          f"{args.train_frames} training frames per run, threads: {threads}, median of {args.repeats}")
    print(f"{'algorithm':10s} {'LEAST off':>10s} {'LEAST on':>10s} {'on/off':>7s}   runs off | on")
    for algorithm in args.algorithms:
        off, on = results[(algorithm, False)], results[(algorithm, True)]
        ratio = statistics.median(on) / statistics.median(off)
        runs = " ".join(f"{v:.1f}" for v in off) + " | " + " ".join(f"{v:.1f}" for v in on)
        print(f"{algorithm:10s} {statistics.median(off):10.1f} {statistics.median(on):10.1f} {ratio:7.3f}   {runs}")


if __name__ == "__main__":
    main()
