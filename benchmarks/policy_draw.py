"""The SAC recipe's random action at one env step: TorchRL's ``ProbabilisticActor`` against ``TanhNormalSampler``.

    .venv/bin/python benchmarks/policy_draw.py                 # batch 1 and 8, one thread
    .venv/bin/python benchmarks/policy_draw.py --batches 1 --calls 5000 --repeats 8
    MUJOCO_GL=egl .venv/bin/python benchmarks/policy_draw.py --in-loop 4   # inside the training loop

Builds the SAC recipe's actor (its config's network, HalfCheetah-sized: 17 observations, 6
actions) and times a call of the actor and of the sampler over it under ``no_grad`` and
``ExplorationType.RANDOM``, as the collector calls the policy, alternating blocks of ``--calls``
calls (the order reverses every repeat). Each call gets a fresh shallow copy of the input, as a
collector step does. It prints the median µs per call of each and their ratio, and checks first
that both draw the same actions from the same seed.

Timed alone the calls run warm; in training an update runs between two env steps and the
call finds its weights and code out of the caches. ``--in-loop N`` runs N pairs of the SAC recipe
itself (HalfCheetah-v5, one env, 1,000 random and 1,000 training frames by default, LEAST off, one thread),
fresh processes, alternating, with the collection actor either the ``ProbabilisticActor`` or the
recipe's ``TanhNormalSampler``, each wrapped in a timer: µs per policy call during training.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import runpy
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8], help="env batch sizes to time")
    parser.add_argument("--calls", type=int, default=2000, help="calls per timed block")
    parser.add_argument("--repeats", type=int, default=6, help="blocks per module")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--in-loop", type=int, default=0, metavar="N",
                        help="also time the call inside N pairs of SAC recipe runs")
    parser.add_argument("--in-loop-frames", type=int, default=1000, help="training frames per in-loop run")
    parser.add_argument("--in-loop-warmup", type=int, default=1000, help="random warm-up frames per in-loop run")
    parser.add_argument("--worker", choices=("actor", "sampler"), help=argparse.SUPPRESS)
    parser.add_argument("--log-dir", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.in_loop < 0:
        parser.error(f"--in-loop must be 0 or more, got {args.in_loop}")
    if args.in_loop_frames < 1 or args.in_loop_warmup < 1:
        parser.error(f"--in-loop-frames and --in-loop-warmup must be at least 1, got {args.in_loop_frames} and "
                     f"{args.in_loop_warmup}")
    for name in ("calls", "repeats", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    if min(args.batches) < 1:
        parser.error(f"--batches must all be at least 1, got {args.batches}")
    return args


def recipe_actor(obs_dim: int = 17, action_dim: int = 6):
    """The SAC recipe's actor, built by its own builder from its default config."""
    import hydra
    from torchrl.data import Bounded

    from torchrl_least.training import make_tanh_normal_actor, resolve_config

    with hydra.initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        cfg = hydra.compose("sac", overrides=["logger.backend=none"])
    cfg = resolve_config(cfg, "sac", overrides=[])
    spec = Bounded(-torch.ones(action_dim), torch.ones(action_dim), (action_dim,))
    return make_tanh_normal_actor(cfg, obs_dim, spec, torch.device("cpu"))


def time_calls(modules: dict, batch: int, calls: int, repeats: int) -> dict[str, float]:
    """Median µs per call of each module on a batch of ``batch`` observations, alternating blocks."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    td = TensorDict(observation=torch.randn(batch, 17), batch_size=[batch])
    blocks: dict[str, list[float]] = {name: [] for name in modules}
    names = list(modules)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for module in modules.values():  # warm-up
            for _ in range(min(calls, 200)):
                module(td.clone(False))
        for repeat in range(repeats):
            for name in names if repeat % 2 == 0 else names[::-1]:
                module = modules[name]
                start = time.perf_counter()
                for _ in range(calls):
                    module(td.clone(False))
                blocks[name].append((time.perf_counter() - start) / calls * 1e6)
    return {name: statistics.median(values) for name, values in blocks.items()}


def same_draws(actor, sampler, batch: int = 4) -> bool:
    """Whether the actor and the sampler draw the same actions from the same seed."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    td = TensorDict(observation=torch.randn(batch, 17), batch_size=[batch])
    actions = []
    for module in (actor, sampler):
        torch.manual_seed(0)
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            actions.append(module(td.clone())["action"])
    return torch.equal(*actions)


def recipe_worker(module: str, log_dir: Path, train_frames: int, warmup_frames: int) -> None:
    """Runs the SAC recipe with its collection actor (``module``) in a timer; prints the µs per call as JSON."""
    from collection_overhead import TimedModule  # this script's folder is on sys.path

    import torchrl_least.modules

    timed: list[TimedModule] = []

    def timed_actor(actor):
        timed.append(TimedModule(actor if module == "actor" else sampler(actor)))
        return timed[-1]

    sampler = torchrl_least.modules.TanhNormalSampler
    # the recipe imports the name when it runs, so it gets this wrapped builder
    torchrl_least.modules.TanhNormalSampler = timed_actor
    sys.argv = ["sac_least.py", "env.name=HalfCheetah-v5", "seed=0", f"collector.total_frames={warmup_frames + train_frames}",
                f"collector.init_random_frames={warmup_frames}",
                f"collector.frames_per_batch={math.gcd(warmup_frames, train_frames)}", "optim.utd_ratio=1.0",
                "optim.batch_size=256", "least.enabled=false", "logger.backend=csv", f"logger.log_dir={log_dir}",
                "logger.eval_every=0", "logger.log_every=1000000", "checkpoint.every=0",
                f"hydra.run.dir={log_dir / 'hydra'}", "num_threads=1"]
    runpy.run_path(str(ROOT / "recipes" / "sac_least.py"), run_name="__main__")
    calls, seconds = sum(t.calls for t in timed), sum(t.seconds for t in timed)
    print(json.dumps({"calls": calls, "us_per_call": seconds / max(calls, 1) * 1e6}), flush=True)


def in_loop(pairs: int, train_frames: int, warmup_frames: int = 1000) -> dict[str, list[float]]:
    """µs per policy call inside ``pairs`` alternating pairs of SAC recipe runs, fresh processes."""
    results: dict[str, list[float]] = {"actor": [], "sampler": []}
    env = dict(os.environ, OMP_NUM_THREADS="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    with tempfile.TemporaryDirectory(prefix="policy_draw_") as tmp:
        for pair in range(pairs):
            for module in ("actor", "sampler") if pair % 2 == 0 else ("sampler", "actor"):
                log_dir = Path(tmp) / f"{module}_{pair}"
                done = subprocess.run([sys.executable, __file__, "--worker", module, "--log-dir", str(log_dir),
                                       "--in-loop-frames", str(train_frames), "--in-loop-warmup", str(warmup_frames)],
                                      capture_output=True, text=True, env=env, cwd=tmp)
                if done.returncode != 0:
                    raise RuntimeError(f"the {module} run failed:\n{done.stderr[-3000:]}")
                run = json.loads(done.stdout.strip().splitlines()[-1])
                if run["calls"] < train_frames:
                    raise RuntimeError(f"the {module} run timed {run['calls']} policy calls for {train_frames} "
                                       "training frames: the recipe no longer builds its policy this way")
                results[module].append(run["us_per_call"])
                print(f"  pair {pair + 1}/{pairs} {module:7s} {run['us_per_call']:6.1f} µs a call", flush=True)
    return results


def main(argv: list[str] | None = None) -> dict[int, dict[str, float]]:
    args = parse_args(argv)
    if args.worker:
        recipe_worker(args.worker, args.log_dir, args.in_loop_frames, args.in_loop_warmup)
        return {}
    torch.set_num_threads(args.threads)
    from torchrl_least.modules import TanhNormalSampler

    actor = recipe_actor()
    sampler = TanhNormalSampler(actor)
    if not same_draws(actor, sampler):
        raise RuntimeError("the sampler's actions differ from the actor's: its timing would not be of the same draw")
    results = {}
    print(f"torch {torch.__version__}, {args.threads} thread(s), {args.calls} calls x {args.repeats} blocks each\n")
    print("| batch | ProbabilisticActor, µs a call | TanhNormalSampler, µs a call | sampler / actor |")
    print("|---|---|---|---|")
    for batch in args.batches:
        times = time_calls({"actor": actor, "sampler": sampler}, batch, args.calls, args.repeats)
        results[batch] = times
        print(f"| {batch} | {times['actor']:.1f} | {times['sampler']:.1f} | {times['sampler'] / times['actor']:.2f} |",
              flush=True)
    if args.in_loop:
        loop = in_loop(args.in_loop, args.in_loop_frames, args.in_loop_warmup)
        saved = [actor - sampler for actor, sampler in zip(loop["actor"], loop["sampler"], strict=True)]
        print(f"\nin the SAC recipe's loop, µs per policy call (pairs): actor {' '.join(f'{v:.0f}' for v in loop['actor'])}; "
              f"sampler {' '.join(f'{v:.0f}' for v in loop['sampler'])}; saved per call: median "
              f"{statistics.median(saved):.0f} ({' '.join(f'{v:.0f}' for v in saved)})")
        results["in loop"] = {name: statistics.median(values) for name, values in loop.items()}
    return results


if __name__ == "__main__":
    main()
