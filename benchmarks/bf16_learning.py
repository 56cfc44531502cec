"""Does ``optim.precision=bf16`` learn like fp32? Hopper-v5 TD3, 3 seeds each, side by side.

Runs ``recipes/td3_least.py`` (LEAST off: the question is the update's precision) for every
(precision, seed) pair, two at a time with one thread each, then prints the final evaluation
returns and draws the evaluation-return and Q-loss curves of both precisions into
``<out>/bf16_vs_fp32.png``. Each run lives in ``<out>/<precision>_seed<k>`` and is resumable:
started again, the script skips finished runs (their ``DONE`` file) and continues interrupted
ones from their latest checkpoint (``resume=auto``).

Examples::

    python benchmarks/bf16_learning.py                     # 100k frames, seeds 0-2 (~1 h on 2 cores)
    python benchmarks/bf16_learning.py --summary-only      # the table and the plot from finished runs
    python benchmarks/bf16_learning.py --frames 2000 --eval-every 1000 --seeds 0 --out /tmp/bf16 \
        collector.init_random_frames=500 network.hidden_sizes=[64,64]             # a smoke test
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PRECISIONS = ("fp32", "bf16")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=100_000, help="training frames per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--jobs", type=int, default=2, help="runs side by side (one thread each)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "bf16_hopper")
    parser.add_argument("--summary-only", action="store_true", help="no training: summarise finished runs")
    parser.add_argument("overrides", nargs="*", help="more recipe overrides for every run (key=value)")
    args = parser.parse_args(argv)
    if args.frames < 2 * args.eval_every or args.eval_every < 1:
        parser.error("--frames must be at least two --eval-every periods")
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    return args


def run_command(args: argparse.Namespace, precision: str, seed: int, run_dir: Path) -> list[str]:
    # relative to the repository when it is inside it: the saved config then names no machine path
    run_dir = run_dir.resolve()
    run_dir = run_dir.relative_to(ROOT) if run_dir.is_relative_to(ROOT) else run_dir
    return [
        sys.executable, str(ROOT / "recipes" / "td3_least.py"),
        f"env.name={args.env}", f"seed={seed}", f"optim.precision={precision}", "least.enabled=false",
        f"collector.total_frames={args.frames}", f"logger.eval_every={args.eval_every}", "logger.eval_episodes=5",
        "logger.backend=csv", f"logger.log_dir={run_dir}", f"hydra.run.dir={run_dir}", "num_threads=1",
        f"checkpoint.every={args.eval_every}", "checkpoint.save_buffer=true", "resume=auto", *args.overrides,
    ]


def train(args: argparse.Namespace) -> None:
    pending = [(p, s) for s in args.seeds for p in PRECISIONS if not (args.out / f"{p}_seed{s}" / "DONE").exists()]
    running: list[tuple[subprocess.Popen, Path, str]] = []
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), OMP_NUM_THREADS="1")
    while pending or running:
        while pending and len(running) < args.jobs:
            precision, seed = pending.pop(0)
            run_dir = args.out / f"{precision}_seed{seed}"
            run_dir.mkdir(parents=True, exist_ok=True)
            log = open(run_dir / "train.log", "a")  # noqa: SIM115 - closed when the run ends
            print(f"[bf16] {time.strftime('%H:%M:%S')} start {run_dir.name}", flush=True)
            proc = subprocess.Popen(run_command(args, precision, seed, run_dir), cwd=ROOT, env=env,
                                    stdout=log, stderr=subprocess.STDOUT)
            running.append((proc, run_dir, log))
        time.sleep(5)
        for item in list(running):
            proc, run_dir, log = item
            if proc.poll() is None:
                continue
            running.remove(item)
            log.close()
            if proc.returncode:
                raise RuntimeError(f"{run_dir.name} failed (exit {proc.returncode}): see {run_dir / 'train.log'}")
            config = run_dir / "config.yaml"  # the recipe saves the run folder as an absolute path
            if config.exists():
                config.write_text(config.read_text().replace(f"{ROOT}/", ""))
            (run_dir / "DONE").write_text(time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()) + "\n")
            print(f"[bf16] {time.strftime('%H:%M:%S')} done {run_dir.name}", flush=True)


def _scalar(run_dir: Path, name: str) -> list[tuple[int, float]]:
    files = sorted(run_dir.glob(f"*/scalars/{name}.csv"))
    if not files:
        raise FileNotFoundError(f"{run_dir} has no {name} scalars")
    with open(files[0]) as file:
        return [(int(float(step)), float(value)) for step, value in csv.reader(file)]


def summarise(args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    finals: dict[str, list[float]] = {p: [] for p in PRECISIONS}
    fig, (ax_return, ax_loss) = plt.subplots(1, 2, figsize=(11, 4))
    colours = {"fp32": "tab:blue", "bf16": "tab:orange"}
    print(f"| precision | {' | '.join(f'seed {s}' for s in args.seeds)} | mean ± sd |")
    print(f"|---|{'---|' * len(args.seeds)}---|")
    for precision in PRECISIONS:
        row = []
        for seed in args.seeds:
            run_dir = args.out / f"{precision}_seed{seed}"
            if not (run_dir / "DONE").exists():
                row.append("—")
                continue
            returns = _scalar(run_dir, "eval/episode_return")
            losses = _scalar(run_dir, "train/loss_qvalue")
            finals[precision].append(returns[-1][1])
            row.append(f"{returns[-1][1]:.0f}")
            label = precision if seed == args.seeds[0] else None
            ax_return.plot(*zip(*returns), color=colours[precision], alpha=0.8, label=label)
            ax_loss.plot(*zip(*losses), color=colours[precision], alpha=0.6, label=label)
        values = finals[precision]
        spread = f"{statistics.mean(values):.0f} ± {statistics.stdev(values):.0f}" if len(values) > 1 else "—"
        print(f"| {precision} | {' | '.join(row)} | {spread} |")
    ax_return.set(xlabel="frames", ylabel="evaluation return", title=f"{args.env} TD3: evaluation")
    ax_loss.set(xlabel="frames", ylabel="critic loss", yscale="log", title="Q loss (training log)")
    for ax in (ax_return, ax_loss):
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = args.out / "bf16_vs_fp32.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"\nplot: {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if not args.summary_only:
        train(args)
    summarise(args)


if __name__ == "__main__":
    main()
