"""DroQ's frames/s through TorchRL's SACLoss and through the fused update, side by side.

DroQ (``preset=droq``: dropout + layer-norm critics, UTD 20) spends almost all its time in
updates, so the fused update path, which now takes its critics, should show there most. This
runs ``recipes/sac_least.py preset=droq`` (LEAST off) with ``optim.fused_loss=false`` (TorchRL's
loss module, the path DroQ took before) and ``optim.fused_loss=true``, in fresh processes,
alternating over ``--repeats``, and prints each one's training-phase frames/s
(``time/training_fps``) and the ratio. Both compute the same losses
(``tests/test_fused_losses.py``). Beside them, the floor: the same DroQ in plain PyTorch
(``plain_loop.py --algorithm droq``: ``nn.Sequential`` networks, a NumPy replay, no TorchRL;
``--no-plain`` drops it), which shows how far any update path of ours could go on this CPU.

    MUJOCO_GL=egl .venv/bin/python benchmarks/droq_fused.py
    MUJOCO_GL=egl .venv/bin/python benchmarks/droq_fused.py --repeats 3 --train-frames 200
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import throughput  # noqa: E402

PATHS = {"TorchRL SACLoss": "false", "fused": "true"}
PLAIN = "plain PyTorch (floor)"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Walker2d-v5")
    parser.add_argument("--repeats", type=int, default=2, help="runs per path (median)")
    parser.add_argument("--warmup-frames", type=int, default=1000, help="random-action frames before training")
    parser.add_argument("--train-frames", type=int, default=100, help="measured training frames per run")
    parser.add_argument("--frames-per-batch", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run")
    parser.add_argument("--no-plain", action="store_true", help="skip the plain PyTorch DroQ (plain_loop.py)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.train_frames < args.frames_per_batch or args.train_frames % args.frames_per_batch:
        parser.error("--train-frames must be a positive multiple of --frames-per-batch")
    if args.warmup_frames % args.frames_per_batch:
        parser.error("--warmup-frames must be a multiple of --frames-per-batch")
    return args


def command(fused_loss: str, args: argparse.Namespace, log_dir: Path) -> list[str]:
    overrides = [
        "preset=droq", f"env.name={args.env}", "seed=0", f"num_threads={args.threads}", "least.enabled=false",
        f"collector.total_frames={args.warmup_frames + args.train_frames}",
        f"collector.init_random_frames={args.warmup_frames}", f"collector.frames_per_batch={args.frames_per_batch}",
        f"optim.fused_loss={fused_loss}", "logger.backend=csv", f"logger.log_dir={log_dir}", "logger.eval_every=0",
        "logger.log_every=1000000", "checkpoint.every=0", "resume=null",
    ]
    return [sys.executable, str(throughput.RECIPES / "sac_least.py"), *overrides]


def plain_command(args: argparse.Namespace) -> list[str]:
    return [sys.executable, str(Path(__file__).resolve().parent / "plain_loop.py"), "--algorithm", "droq",
            "--env", args.env, "--warmup-frames", str(args.warmup_frames), "--train-frames", str(args.train_frames),
            "--threads", str(args.threads)]


def _run(name: str, args: argparse.Namespace, workdir: Path) -> float:
    if name == PLAIN:
        stdout, _ = throughput._wait(throughput._spawn(plain_command(args), workdir, args.threads), name)
        return json.loads(stdout.strip().splitlines()[-1])["training_fps"]
    log_dir = workdir / f"{PATHS[name]}_{time.monotonic_ns()}"
    throughput._wait(throughput._spawn(command(PATHS[name], args, log_dir), workdir, args.threads), name)
    return throughput._recipe_fps(log_dir, name)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    names = [*PATHS] + ([] if args.no_plain else [PLAIN])
    results: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="droq_fused_") as tmp:
        for repeat in range(args.repeats):
            for name in names if repeat % 2 == 0 else names[::-1]:
                fps = _run(name, args, Path(tmp))
                results.setdefault(name, []).append(fps)
                print(f"  repeat {repeat + 1}/{args.repeats} {name:16s} {fps:6.2f} frames/s", flush=True)
    print(f"\n{throughput.machine()}; SAC preset=droq (UTD 20), {args.env}, LEAST off, {args.warmup_frames} warm-up + "
          f"{args.train_frames} training frames, {args.threads} thread(s), median of {args.repeats}\n")
    print("| update path | frames/s (median) | × TorchRL SACLoss | × plain PyTorch | runs |")
    print("|---|---|---|---|---|")
    base = statistics.median(results["TorchRL SACLoss"])
    floor = statistics.median(results[PLAIN]) if PLAIN in results else None
    for name in names:
        fps = statistics.median(results[name])
        of_floor = f"{fps / floor:.2f}" if floor else "—"
        print(f"| {name} | {fps:.2f} | {fps / base:.2f} | {of_floor} | {' '.join(f'{r:.2f}' for r in results[name])} |")


if __name__ == "__main__":
    main()
