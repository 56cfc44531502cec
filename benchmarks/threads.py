"""The recipes' thread default: frames/s with every core idle and with one core kept busy.

A machine is rarely all ours: a second training run, a test suite or a notebook often holds a
core. With more than one torch thread, the update's OpenMP threads meet at a barrier after
every parallel region, so a thread that shares its core with another process holds the others
back. This runs a recipe (SAC on HalfCheetah-v5 by default, LEAST off) with each thread choice,
once on an idle machine and once beside a busy process (a Python spin loop, the simplest
stand-in for "another job"), alternating the order over ``--repeats``, and prints the whole
run's wall time and its training-phase frames/s per choice. A run past ``--timeout`` seconds is
stopped and shown as stalled.

Choices: ``1`` (``num_threads=1``), ``all`` (``num_threads=null``: torch's default, one per
core) and ``all-passive`` (the same with ``OMP_WAIT_POLICY=PASSIVE``: waiting threads sleep
instead of spinning).

    MUJOCO_GL=egl .venv/bin/python benchmarks/threads.py
    MUJOCO_GL=egl .venv/bin/python benchmarks/threads.py --algorithm td3 --repeats 2
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import throughput  # noqa: E402

CHOICES = {"1": (1, {}), "all": (None, {}), "all-passive": (None, {"OMP_WAIT_POLICY": "PASSIVE"})}
LOADS = ("idle", "one core busy")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithm", default="sac", choices=["td3", "sac", "redq"])
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--choices", nargs="+", default=list(CHOICES), choices=list(CHOICES))
    parser.add_argument("--repeats", type=int, default=1, help="runs per choice and load (median)")
    parser.add_argument("--warmup-frames", type=int, default=1000, help="random-action frames before training")
    parser.add_argument("--train-frames", type=int, default=1000, help="measured training frames per run")
    parser.add_argument("--frames-per-batch", type=int, default=200)
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds before a run counts as stalled")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.timeout <= 0:
        parser.error(f"--timeout must be > 0, got {args.timeout}")
    if args.train_frames < args.frames_per_batch or args.train_frames % args.frames_per_batch:
        parser.error("--train-frames must be a positive multiple of --frames-per-batch")
    if args.warmup_frames % args.frames_per_batch:
        parser.error("--warmup-frames must be a multiple of --frames-per-batch")
    args.num_envs = 1
    return args


def busy_core() -> subprocess.Popen:
    """Another process that keeps one core busy until killed."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def run_choice(choice: str, args: argparse.Namespace, workdir: Path) -> tuple[float, float | None]:
    """One recipe run: (wall seconds, training frames/s), or (timeout, None) when it stalled."""
    threads, extra_env = CHOICES[choice]
    log_dir = workdir / f"{choice}_{time.monotonic_ns()}"
    command = throughput.recipe_command(args.algorithm, False, args, log_dir, threads=threads)
    env = dict(throughput._environment(threads), **extra_env)
    start = time.perf_counter()
    try:
        subprocess.run(command, cwd=workdir, env=env, check=True, timeout=args.timeout,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    except subprocess.TimeoutExpired:
        return args.timeout, None
    except subprocess.CalledProcessError as error:
        raise RuntimeError(f"{choice} failed (exit {error.returncode}):\n{error.stderr[-3000:]}") from error
    return time.perf_counter() - start, throughput._recipe_fps(log_dir, choice)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    results: dict[tuple[str, str], list[tuple[float, float | None]]] = {}
    with tempfile.TemporaryDirectory(prefix="threads_") as tmp:
        for repeat in range(args.repeats):
            for load in LOADS if repeat % 2 == 0 else LOADS[::-1]:
                spinner = busy_core() if load != "idle" else None
                try:
                    for choice in args.choices if repeat % 2 == 0 else args.choices[::-1]:
                        wall, fps = run_choice(choice, args, Path(tmp))
                        results.setdefault((choice, load), []).append((wall, fps))
                        shown = f"{fps:6.1f} frames/s" if fps is not None else "stalled"
                        print(f"  repeat {repeat + 1}/{args.repeats} {load:13s} threads={choice:11s} "
                              f"{wall:6.1f} s  {shown}", flush=True)
                finally:
                    if spinner is not None:
                        spinner.kill()
                        spinner.wait()

    def cell(runs):
        wall = statistics.median(w for w, _ in runs)
        speeds = [f for _, f in runs if f is not None]
        stalled = len(runs) - len(speeds)
        text = f"{wall:.0f} s, " + (f"{statistics.median(speeds):.1f} frames/s" if speeds else "stalled")
        return text + (f" ({stalled} of {len(runs)} stalled at {args.timeout:.0f} s)" if stalled and speeds else ""), wall

    print(f"\n{throughput.machine()}; {args.algorithm.upper()} on {args.env}, LEAST off, {args.warmup_frames} "
          f"warm-up + {args.train_frames} training frames, {os.cpu_count()} cores, median of {args.repeats}\n")
    print("| threads | idle: wall, training frames/s | one core busy: wall, training frames/s | busy / idle wall |")
    print("|---|---|---|---|")
    for choice in args.choices:
        idle, idle_wall = cell(results[(choice, "idle")])
        busy, busy_wall = cell(results[(choice, "one core busy")])
        print(f"| {choice} | {idle} | {busy} | {busy_wall / idle_wall:.2f} |")


if __name__ == "__main__":
    main()
