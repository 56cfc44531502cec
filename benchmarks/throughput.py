"""Training-phase frames/s of our recipes (LEAST off and on) beside Stable-Baselines3, on one machine.

One invocation runs, in fresh processes and alternating so that machine drift hits everyone
alike: ``recipes/td3_least.py`` and ``recipes/sac_least.py`` with LEAST off and on, a plain
PyTorch loop of the same algorithm (``benchmarks/plain_loop.py``: no TorchRL, ``nn.Sequential``
networks, a NumPy replay) and Stable-Baselines3's TD3 and SAC, all at the same settings
(HalfCheetah-v5, one env, UTD 1, batch 256, 256-256 networks; SB3 runs from its own virtualenv,
``.venv-sb3``, built on first use). Each run plays ``--warmup-frames`` random actions, then
``--train-frames`` of training; the figure is the frames collected while training over the wall
time of collection plus updates. The table gives the median over ``--repeats``, the ratio of
each of ours to the plain loop and to SB3 of the same algorithm, LEAST on / off, and each run's
peak resident memory. The plain loop also runs with ``--value-forwards`` (LEAST's per-step value
forwards, nothing else of LEAST): its on / off is the floor of ours on this machine.

``--multirun`` instead measures the experiment launcher's question: on this machine, do two
seeds side by side with one thread each beat one seed at a time with every core?

Examples::

    python benchmarks/throughput.py                         # the table (builds .venv-sb3 first if needed)
    python benchmarks/throughput.py --repeats 5 --algorithms td3
    python benchmarks/throughput.py --with-redq             # adds our REDQ (LEAST off)
    python benchmarks/throughput.py --no-sb3 --num-envs 4   # ours and the plain loop, 4 batched envs (ours)
    python benchmarks/throughput.py --no-sb3 --no-plain      # ours only
    python benchmarks/throughput.py --multirun --algorithms sac
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
SB3_VENV = ROOT / ".venv-sb3"
SB3_PYTHON = SB3_VENV / "bin" / "python"
SB3_REQUIREMENTS = ["stable-baselines3", "gymnasium[mujoco]"]
TORCH_PIN = "torch==2.13.0"  # the same torch as ours; a bare requirement may pull a multi-GB CUDA build
EPISODE_LENGTH = 1000  # HalfCheetah's time limit


@dataclass
class Run:
    """One benchmarked process: its training-phase frames/s and peak resident memory."""

    fps: float
    peak_rss_mib: float


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithms", nargs="+", default=["td3", "sac"], choices=["td3", "sac"])
    parser.add_argument("--repeats", type=int, default=3, help="runs per configuration (median)")
    parser.add_argument("--warmup-frames", type=int, default=1000, help="random-action frames before training")
    parser.add_argument("--train-frames", type=int, default=1000, help="measured training frames per run")
    parser.add_argument("--frames-per-batch", type=int, default=200, help="our recipes' collector batch")
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--num-envs", type=int, default=1,
                        help="our recipes' collector.num_envs (batched envs; SB3 always steps one)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads per run (all runs); default: torch's own (one per core)")
    parser.add_argument("--no-sb3", action="store_true", help="skip Stable-Baselines3")
    parser.add_argument("--no-plain", action="store_true", help="skip the plain PyTorch loop (plain_loop.py)")
    parser.add_argument("--with-redq", action="store_true", help="also our REDQ recipe, LEAST off")
    parser.add_argument("--with-bf16", action="store_true",
                        help="also our recipes with optim.precision=bf16 (LEAST off), beside fp32")
    parser.add_argument("--multirun", action="store_true",
                        help="compare 2 runs × 1 thread side by side with 1 run × all threads")
    parser.add_argument("--setup", action="store_true", help="only build the SB3 virtualenv")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.train_frames < args.frames_per_batch or args.train_frames % args.frames_per_batch:
        parser.error("--train-frames must be a positive multiple of --frames-per-batch")
    if args.num_envs < 1 or args.frames_per_batch % args.num_envs:
        parser.error("--num-envs must be >= 1 and divide --frames-per-batch")
    if args.warmup_frames % args.frames_per_batch:
        parser.error("--warmup-frames must be a multiple of --frames-per-batch")
    if args.warmup_frames < args.num_envs * EPISODE_LENGTH:
        # LEAST starts once its reflection set holds warm-up episodes: with fewer frames than one
        # episode per env, none finishes and a "LEAST on" run would time an inactive LEAST.
        parser.error(f"--warmup-frames must be >= --num-envs x {EPISODE_LENGTH} (one finished episode per env), "
                     f"got {args.warmup_frames} for {args.num_envs} envs")
    return args


def warmup_episodes(args: argparse.Namespace) -> int:
    """How many episodes the warm-up finishes: what LEAST's reflection set must hold before it starts."""
    num_envs = getattr(args, "num_envs", 1)
    return num_envs * (args.warmup_frames // num_envs // EPISODE_LENGTH)


def setup_sb3() -> None:
    """Builds ``.venv-sb3`` (the pinned torch first, then SB3 and gymnasium's MuJoCo envs) if missing."""
    if SB3_PYTHON.exists():
        return
    print(f"building {SB3_VENV.name} for Stable-Baselines3 (once)...", flush=True)
    subprocess.run([sys.executable, "-m", "venv", str(SB3_VENV)], check=True)
    pip = [str(SB3_PYTHON), "-m", "pip", "install", "-q"]
    subprocess.run([*pip, TORCH_PIN], check=True)
    subprocess.run([*pip, *SB3_REQUIREMENTS], check=True)


def _environment(threads: int | None) -> dict[str, str]:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    if threads is not None:
        env["OMP_NUM_THREADS"] = str(threads)
    return env


def _spawn(command: list[str], cwd: Path, threads: int | None) -> subprocess.Popen:
    return _Popen(command, cwd=cwd, env=_environment(threads), stdout=subprocess.PIPE,
                  stderr=subprocess.PIPE, text=True)


def _wait(proc: subprocess.Popen, name: str) -> tuple[str, float]:
    """Waits for ``proc``; returns its stdout and peak RSS in MiB (``wait4``'s rusage is per child)."""
    stdout, stderr = proc.communicate()
    rusage = getattr(proc, "rusage", None)
    if proc.returncode:
        raise RuntimeError(f"{name} failed (exit {proc.returncode}):\n{stderr[-3000:]}")
    peak = rusage.ru_maxrss / 1024 if rusage is not None else float("nan")
    return stdout, peak


class _Popen(subprocess.Popen):
    """A ``Popen`` that keeps the child's own resource usage (peak RSS) from ``wait4``."""

    def _try_wait(self, wait_flags):
        try:
            pid, status, self.rusage = os.wait4(self.pid, wait_flags)
        except ChildProcessError:
            pid, status = self.pid, 0
        return pid, status


def recipe_command(algorithm: str, least: bool, args: argparse.Namespace, log_dir: Path, seed: int = 0,
                   threads: int | None = None, precision: str = "fp32") -> list[str]:
    overrides = [
        f"env.name={args.env}",
        f"seed={seed}",
        f"collector.total_frames={args.warmup_frames + args.train_frames}",
        f"collector.init_random_frames={args.warmup_frames}",
        f"collector.frames_per_batch={args.frames_per_batch}",
        f"collector.num_envs={getattr(args, 'num_envs', 1)}",
        "optim.utd_ratio=1.0",
        "optim.batch_size=256",
        f"optim.precision={precision}",
        f"least.enabled={str(least).lower()}",
        f"least.start_frames={args.warmup_frames}",
        f"least.init_episodes={max(1, warmup_episodes(args))}",
        "logger.backend=csv",
        f"logger.log_dir={log_dir}",
        "logger.eval_every=0",
        "logger.log_every=1000000",
        "checkpoint.every=0",
        f"hydra.run.dir={log_dir / 'hydra'}",
    ]
    # always given: "torch's default" must mean torch's, whatever the recipe's own default
    overrides.append(f"num_threads={threads if threads is not None else 'null'}")
    return [sys.executable, str(RECIPES / f"{algorithm}_least.py"), *overrides]


def _last_scalar(log_dir: Path, key: str, name: str) -> float:
    files = list(log_dir.glob(f"*/scalars/{key}.csv"))
    if not files:
        raise RuntimeError(f"{name} logged no {key} under {log_dir}")
    with open(files[0]) as file:
        return float(list(csv.reader(file))[-1][1])


def _recipe_fps(log_dir: Path, name: str) -> float:
    return _last_scalar(log_dir, "time/training_fps", name)


def check_least_active(log_dir: Path, name: str) -> None:
    """Fails a "LEAST on" run whose LEAST never became active: it would time LEAST off under LEAST's name."""
    if _last_scalar(log_dir, "least/active", name) != 1.0:
        raise RuntimeError(f"{name}: LEAST was not active at the end of the run (least/active != 1), so its "
                           "frames/s are not LEAST's; give more --warmup-frames")


def run_recipe(algorithm: str, least: bool, args: argparse.Namespace, workdir: Path, precision: str = "fp32") -> Run:
    log_dir = workdir / f"{algorithm}_{'on' if least else 'off'}_{precision}_{time.monotonic_ns()}"
    name = f"{algorithm} (LEAST {'on' if least else 'off'}, {precision})"
    command = recipe_command(algorithm, least, args, log_dir, threads=args.threads, precision=precision)
    proc = _spawn(command, workdir, args.threads)
    _, peak = _wait(proc, name)
    if least:
        check_least_active(log_dir, name)
    return Run(_recipe_fps(log_dir, name), peak)


def run_sb3(algorithm: str, args: argparse.Namespace, workdir: Path, least: bool = False) -> Run:
    if least:
        raise ValueError("SB3 runs without LEAST")
    command = [str(SB3_PYTHON), str(ROOT / "benchmarks" / "sb3_worker.py"), "--algorithm", algorithm,
               "--env", args.env, "--warmup-frames", str(args.warmup_frames), "--train-frames", str(args.train_frames)]
    proc = _spawn(command, workdir, args.threads)
    stdout, peak = _wait(proc, f"SB3 {algorithm}")
    return Run(json.loads(stdout.strip().splitlines()[-1])["training_fps"], peak)


def run_plain(algorithm: str, args: argparse.Namespace, workdir: Path, least: bool = False) -> Run:
    """The plain loop; ``least``: with LEAST's value forwards at every training frame (``--value-forwards``)."""
    command = [sys.executable, str(ROOT / "benchmarks" / "plain_loop.py"), "--algorithm", algorithm,
               "--env", args.env, "--warmup-frames", str(args.warmup_frames), "--train-frames", str(args.train_frames)]
    if least:
        command.append("--value-forwards")
    if args.threads is not None:
        command += ["--threads", str(args.threads)]
    proc = _spawn(command, workdir, args.threads)
    stdout, peak = _wait(proc, f"plain {algorithm}" + (" with value forwards" if least else ""))
    return Run(json.loads(stdout.strip().splitlines()[-1])["training_fps"], peak)


RUNNERS = {"sb3": run_sb3, "plain": run_plain}
LABELS = {"sb3": "SB3", "plain": "plain loop"}


ISA_FLAGS = {"avx2": "AVX2", "avx512f": "AVX-512", "avx512_bf16": "AVX512-BF16", "amx_bf16": "AMX-BF16"}


def cpu_model(cpuinfo: str | None = None) -> str:
    r"""The CPU's model name, family / model and vector extensions (``/proc/cpuinfo``).

    The name alone does not tell CPU types apart ("AMD EPYC" is AVX2-only on some hosts and
    AVX-512 with bf16 on others), and floating point differs between them.

    Examples:
        >>> cpu_model("model name\t: AMD EPYC\ncpu family\t: 26\nmodel\t\t: 2\nflags\t\t: fpu avx2 avx512f")
        'AMD EPYC (family 26 model 2; AVX2, AVX-512)'
    """
    try:
        text = Path("/proc/cpuinfo").read_text() if cpuinfo is None else cpuinfo
    except OSError:
        return platform.processor() or "unknown CPU"
    fields: dict[str, str] = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    if "model name" not in fields:
        return platform.processor() or "unknown CPU"
    flags = set(fields.get("flags", "").split())
    isa = ", ".join(name for flag, name in ISA_FLAGS.items() if flag in flags) or "no AVX2"
    return f"{fields['model name']} (family {fields.get('cpu family', '?')} model {fields.get('model', '?')}; {isa})"


def matmul_probe_us(size: int = 256, calls: int = 200) -> float:
    """Median µs of one ``size``³ fp32 matmul at one thread: a figure of how busy the machine is.

    Compute-bound and steady on a quiet machine (within a few %), it grows when other tenants
    share the cores' caches or memory: printed before and after a table, it says whether that
    table ran on a quiet machine. Compare it within one machine only.
    """
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        a, b = torch.randn(size, size), torch.randn(size, size)
        times = []
        for _ in range(calls):
            start = time.perf_counter()
            torch.mm(a, b)
            times.append(time.perf_counter() - start)
    finally:
        torch.set_num_threads(threads)
    return statistics.median(times) * 1e6


def machine() -> str:
    import torch

    return (f"{cpu_model()}, {platform.machine()} {os.cpu_count()} cores, {platform.python_implementation()} "
            f"{platform.python_version()}, torch {torch.__version__}, {time.strftime('%Y-%m-%d')}")


def table(args: argparse.Namespace) -> None:
    configs = []  # (who, algorithm, LEAST on, precision)
    for algorithm in args.algorithms:
        configs += [("ours", algorithm, False, "fp32"), ("ours", algorithm, True, "fp32")]
        if args.with_bf16:
            configs.append(("ours", algorithm, False, "bf16"))
        if not args.no_plain:
            configs += [("plain", algorithm, False, "fp32"), ("plain", algorithm, True, "fp32")]
        if not args.no_sb3:
            configs.append(("sb3", algorithm, False, "fp32"))
    if args.with_redq:
        configs.append(("ours", "redq", False, "fp32"))
    results: dict[tuple, list[Run]] = {}
    probe_before = matmul_probe_us()
    with tempfile.TemporaryDirectory(prefix="throughput_") as tmp:
        for repeat in range(args.repeats):
            # reverse the order every other repeat: a drift in machine load then hits all alike
            for config in configs if repeat % 2 == 0 else configs[::-1]:
                who, algorithm, least, precision = config
                run = (RUNNERS[who](algorithm, args, Path(tmp), least) if who in RUNNERS
                       else run_recipe(algorithm, least, args, Path(tmp), precision))
                results.setdefault(config, []).append(run)
                label = f"{LABELS[who]} {algorithm}" + (" + forwards" if least else "") if who in RUNNERS else (
                    f"ours {algorithm} LEAST {'on' if least else 'off'}" + (" bf16" if precision == "bf16" else ""))
                print(f"  repeat {repeat + 1}/{args.repeats} {label:22s} {run.fps:7.1f} frames/s  "
                      f"peak RSS {run.peak_rss_mib:6.0f} MiB", flush=True)

    threads = args.threads if args.threads is not None else "torch default"
    envs = "one env" if args.num_envs == 1 else f"{args.num_envs} envs (ours), one (plain loop, SB3)"
    print(f"\n{machine()}; {args.env}, UTD 1, batch 256, 256-256, {envs}, {args.warmup_frames} warm-up + "
          f"{args.train_frames} training frames per run, threads: {threads}, median of {args.repeats}; "
          f"a one-thread 256³ matmul took {probe_before:.0f} µs before the runs and {matmul_probe_us():.0f} after\n")
    print("| run | frames/s (median) | × plain loop | × SB3 | LEAST on / off | bf16 / fp32 | peak RSS (MiB) | runs |")
    print("|---|---|---|---|---|---|---|---|")
    for config, runs in results.items():
        who, algorithm, least, precision = config
        fps = statistics.median(run.fps for run in runs)
        ratios = {}
        for peer_name in RUNNERS:
            peer = results.get((peer_name, algorithm, False, "fp32"))
            ratios[peer_name] = f"{fps / statistics.median(r.fps for r in peer):.2f}" if peer and who == "ours" else ""
        off = statistics.median(r.fps for r in results.get((who, algorithm, False, "fp32"), runs))
        on_off = f"{fps / off:.3f}" if least else ""
        bf16_ratio = f"{fps / off:.3f}" if precision == "bf16" else ""
        label = f"{LABELS[who]} {algorithm.upper()}" + (" + LEAST's value forwards" if least else "") if who in RUNNERS else (
            f"ours {algorithm.upper()}" + (" + LEAST" if least else "") + (" bf16" if precision == "bf16" else ""))
        rss = max(run.peak_rss_mib for run in runs)
        print(f"| {label} | {fps:.1f} | {ratios['plain']} | {ratios['sb3']} | {on_off} | {bf16_ratio} | {rss:.0f} | "
              f"{' '.join(f'{r.fps:.1f}' for r in runs)} |")
    for (who, algorithm, least, precision), runs in results.items():
        if least:
            paired = paired_ratios(runs, results[(who, algorithm, False, precision)])
            what = "LEAST" if who == "ours" else "LEAST's value forwards"
            print(f"{LABELS.get(who, who)} {algorithm.upper()}, {what} on / off repeat by repeat: "
                  f"{' '.join(f'{ratio:.3f}' for ratio in paired)}; {pair_summary(paired)}")
        elif who == "ours" and precision == "fp32" and ("plain", algorithm, False, "fp32") in results:
            # ours and the plain loop ran in the same repeat: the pair shares that repeat's machine load
            paired = paired_ratios(runs, results[("plain", algorithm, False, "fp32")])
            print(f"ours {algorithm.upper()} / plain loop repeat by repeat: "
                  f"{' '.join(f'{ratio:.3f}' for ratio in paired)}; {pair_summary(paired)}")


def paired_ratios(on: list[Run], off: list[Run]) -> list[float]:
    """Each repeat's on / off: the two ran back to back, so a slow drift of the machine cancels in the pair.

    Examples:
        >>> paired_ratios([Run(90.0, 1.0), Run(120.0, 1.0)], [Run(100.0, 1.0), Run(100.0, 1.0)])
        [0.9, 1.2]
    """
    if len(on) != len(off):
        raise ValueError(f"on and off need one run per repeat each, got {len(on)} and {len(off)}")
    return [on_run.fps / off_run.fps for on_run, off_run in zip(on, off, strict=True)]


def pair_summary(ratios: list[float]) -> str:
    """The median of repeat-by-repeat ratios, and their mean with its standard error (from two pairs on).

    Examples:
        >>> pair_summary([0.9, 1.0, 1.1])
        'median 1.000, mean 1.000 ± 0.058'
        >>> pair_summary([0.95])
        'median 0.950'
    """
    text = f"median {statistics.median(ratios):.3f}"
    if len(ratios) > 1:
        error = statistics.stdev(ratios) / len(ratios) ** 0.5
        text += f", mean {statistics.fmean(ratios):.3f} ± {error:.3f}"
    return text


def multirun(args: argparse.Namespace) -> None:
    """Aggregate frames/s: one run with every core vs two seeds side by side with one thread each."""
    cores = os.cpu_count() or 1
    results: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="multirun_") as tmp:
        workdir = Path(tmp)
        for repeat in range(args.repeats):
            for algorithm in args.algorithms:
                modes = ("single", "pair") if repeat % 2 == 0 else ("pair", "single")
                for mode in modes:
                    if mode == "single":
                        log_dir = workdir / f"{algorithm}_single_{time.monotonic_ns()}"
                        proc = _spawn(recipe_command(algorithm, False, args, log_dir, threads=cores), workdir, cores)
                        _wait(proc, algorithm)
                        total = _recipe_fps(log_dir, algorithm)
                    else:
                        log_dirs = [workdir / f"{algorithm}_pair{seed}_{time.monotonic_ns()}" for seed in range(2)]
                        procs = [_spawn(recipe_command(algorithm, False, args, d, seed=s, threads=1), workdir, 1)
                                 for s, d in enumerate(log_dirs)]
                        for proc in procs:
                            _wait(proc, algorithm)
                        total = sum(_recipe_fps(d, algorithm) for d in log_dirs)
                    results.setdefault((algorithm, mode), []).append(total)
                    print(f"  repeat {repeat + 1}/{args.repeats} {algorithm} {mode:6s}: {total:7.1f} frames/s in total",
                          flush=True)
    print(f"\n{machine()}; our recipes, LEAST off, {args.env}, median of {args.repeats}\n")
    print(f"| algorithm | 1 run × {cores} threads | 2 runs × 1 thread (sum) | pair / single |")
    print("|---|---|---|---|")
    for algorithm in args.algorithms:
        single = statistics.median(results[(algorithm, "single")])
        pair = statistics.median(results[(algorithm, "pair")])
        print(f"| {algorithm.upper()} | {single:.1f} | {pair:.1f} | {pair / single:.2f} |")


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.setup or not (args.no_sb3 or args.multirun):
        setup_sb3()
    if args.setup:
        return
    multirun(args) if args.multirun else table(args)


if __name__ == "__main__":
    main()
