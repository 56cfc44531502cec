"""How much of a recipe's training loop goes to Python's garbage collector, with the run's freeze and without it.

``begin_run`` freezes the objects alive when the loop starts (``gc.freeze``): the imports, envs,
networks and buffers a recipe builds are long-lived, and without the freeze every full collection
in the loop walks all of them again. This runs a recipe (TD3 on HalfCheetah-v5 with LEAST, by
default) in fresh processes, alternately as it is and with ``gc.freeze`` made a no-op, and prints
from ``gc.callbacks``: the seconds spent collecting in the loop (from ``begin_run`` to
``finish_run``), their share of the loop's wall time, the collections per generation, the pauses
over 10 ms and the objects frozen.

    MUJOCO_GL=egl .venv/bin/python benchmarks/gc_pauses.py
    MUJOCO_GL=egl .venv/bin/python benchmarks/gc_pauses.py --algorithm sac --repeats 2
"""

from __future__ import annotations

import argparse
import gc
import json
import runpy
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import throughput  # noqa: E402

ARMS = ("freeze", "no freeze")


class LoopCollections:
    """``gc.callbacks`` bookkeeping: collections between :meth:`start` and :meth:`stop` (time, counts, long pauses)."""

    def __init__(self) -> None:
        self.seconds, self.counts, self.long_pauses_ms = 0.0, [0, 0, 0], []
        self.loop_start = self.loop_end = None
        self._collection_start = 0.0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._collection_start = time.perf_counter()
            return
        if self.loop_start is None or self.loop_end is not None:
            return
        pause = time.perf_counter() - self._collection_start
        self.seconds += pause
        self.counts[info["generation"]] += 1
        if pause > 0.01:
            self.long_pauses_ms.append(round(pause * 1e3, 1))

    def start(self) -> None:
        self.loop_start = time.perf_counter()

    def stop(self) -> None:
        self.loop_end = time.perf_counter()

    def summary(self, frozen: int) -> dict:
        loop = self.loop_end - self.loop_start
        return {"gc_s": self.seconds, "loop_s": loop, "share": self.seconds / loop, "counts": self.counts,
                "long_pauses_ms": self.long_pauses_ms, "frozen": frozen}


def run_worker(arm: str, recipe: list[str], out: Path) -> None:
    """Runs ``recipe`` (a script and its overrides) in this process, recording the loop's collections into ``out``."""
    import torchrl_least.training as training  # the recipes import begin_run / finish_run from here

    collections = LoopCollections()
    gc.callbacks.append(collections)
    begin_run, finish_run, frozen = training.begin_run, training.finish_run, [0]
    if arm == "no freeze":
        gc.freeze = lambda: None  # begin_run calls gc.freeze(); the loop then runs as without it

    def begin(*args, **kwargs):
        begin_run(*args, **kwargs)
        frozen[0] = gc.get_freeze_count()
        collections.start()

    def finish(*args, **kwargs):
        collections.stop()
        finish_run(*args, **kwargs)

    training.begin_run, training.finish_run = begin, finish
    sys.argv = list(recipe)
    runpy.run_path(recipe[0], run_name="__main__")
    out.write_text(json.dumps(collections.summary(frozen[0])))


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithm", default="td3", choices=["td3", "sac", "redq"])
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--no-least", action="store_true", help="LEAST off (default: on)")
    parser.add_argument("--repeats", type=int, default=2, help="runs per arm, alternating")
    parser.add_argument("--warmup-frames", type=int, default=1000, help="random-action frames before training")
    parser.add_argument("--train-frames", type=int, default=5000, help="training frames per run")
    parser.add_argument("--frames-per-batch", type=int, default=1000)
    parser.add_argument("--worker", choices=ARMS, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args, recipe = parser.parse_known_args(argv)
    if args.worker is not None:
        args.recipe = recipe
        return args
    if recipe:
        parser.error(f"unrecognized arguments: {' '.join(recipe)}")
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.train_frames < args.frames_per_batch or args.train_frames % args.frames_per_batch:
        parser.error("--train-frames must be a positive multiple of --frames-per-batch")
    args.num_envs = 1
    return args


def main(argv: list[str] | None = None) -> dict[str, list[dict]]:
    args = parse_args(argv)
    if args.worker is not None:
        run_worker(args.worker, args.recipe, args.out)
        return {}
    results = {arm: [] for arm in ARMS}
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            for arm in ARMS if repeat % 2 == 0 else ARMS[::-1]:
                log_dir, out = Path(tmp) / f"{arm.replace(' ', '_')}_{repeat}", Path(tmp) / "gc.json"
                recipe = throughput.recipe_command(args.algorithm, not args.no_least, args, log_dir, threads=1)
                command = [sys.executable, __file__, "--worker", arm, "--out", str(out), *recipe[1:]]
                subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                results[arm].append(json.loads(out.read_text()))
                result = results[arm][-1]
                print(f"  repeat {repeat + 1}/{args.repeats} {arm:<9} gc {result['gc_s']:.2f} s of a "
                      f"{result['loop_s']:.1f} s loop ({100 * result['share']:.2f} %), collections per "
                      f"generation {result['counts']}, pauses over 10 ms {result['long_pauses_ms']}", flush=True)
    least = "off" if args.no_least else "on"
    print(f"\n{throughput.cpu_model()}, {args.algorithm} {args.env}, LEAST {least}, one env, one thread, "
          f"{args.warmup_frames} warm-up + {args.train_frames} training frames, median of {args.repeats}")
    print("| arm | gc share of the loop | gc s | objects frozen |\n|---|---|---|---|")
    for arm in ARMS:
        runs = results[arm]
        print(f"| {arm} | {100 * statistics.median(r['share'] for r in runs):.2f} % | "
              f"{statistics.median(r['gc_s'] for r in runs):.2f} | {runs[-1]['frozen']:,} |")
    return results


if __name__ == "__main__":
    main()
