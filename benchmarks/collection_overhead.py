"""Collection-only cost of LEAST inside a recipe: ms per frame with LEAST off, with a stand-in hook, and on.

Builds a recipe's training env, policy and collector (no updates, no replay buffer) three times:
LEAST off; LEAST on with a constant stand-in value hook (the transform, its keys and specs, and
the collector's handling of them, without the networks' forward); and LEAST on with the real
``LEASTValueHook``. A warm-up finishes one episode in every env, so LEAST is active (and may
cut) for every timed batch; the script fails if it is not. Batches of ``--frames-per-batch``
frames are collected in alternating order; the median ms per frame is printed, and LEAST's
cost per frame (full hook − off) beside it.

    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/collection_overhead.py --algorithm td3
    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/collection_overhead.py --num-envs 8 --frames-per-batch 1000
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import hydra
import torch
from tensordict.nn import TensorDictModuleBase, TensorDictSequential

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
sys.path.insert(0, str(RECIPES))

from torchrl_least import LEAST_KEYS  # noqa: E402
from torchrl_least.training import (  # noqa: E402
    make_collector,
    make_critic,
    make_env,
    make_least,
    make_noise,
    make_tanh_normal_actor,
    resolve_config,
)

MODES = ("off", "stand-in hook", "full hook")


class ConstantValues(TensorDictModuleBase):
    """Writes a constant Q̂ and G: LEAST's bookkeeping without any network."""

    in_keys = ["observation"]
    out_keys = [LEAST_KEYS.q, LEAST_KEYS.td_error]

    def forward(self, tensordict):
        tensordict.set(LEAST_KEYS.q, torch.rand(*tensordict.batch_size, 1))
        tensordict.set(LEAST_KEYS.td_error, torch.ones(*tensordict.batch_size, 1))
        return tensordict


def build(algorithm: str, mode: str, args: argparse.Namespace):
    """``(collector iterator, LEAST transform or None)`` for one mode."""
    import importlib

    recipe = importlib.import_module(f"{algorithm}_least")
    overrides = [f"least.enabled={str(mode != 'off').lower()}", "least.start_frames=0", "least.init_episodes=1",
                 "collector.init_random_frames=0", f"collector.frames_per_batch={args.frames_per_batch}",
                 f"collector.num_envs={args.num_envs}", "collector.total_frames=100000000", "logger.backend=none"]
    if args.max_episode_steps is not None:
        overrides.append(f"env.max_episode_steps={args.max_episode_steps}")
    with hydra.initialize_config_dir(config_dir=str(RECIPES / "config"), version_base=None):
        cfg = resolve_config(hydra.compose(config_name=algorithm, overrides=overrides), algorithm, overrides=overrides)
    env = make_env(cfg, cfg.collector.num_envs, cfg.collector.env_backend)
    spec = env.action_spec_unbatched
    obs_dim = env.observation_spec["observation"].shape[-1]
    device = torch.device("cpu")
    if algorithm == "td3":
        actor = recipe.make_td3_actor(cfg, obs_dim, spec, device)
    else:
        actor = make_tanh_normal_actor(cfg, obs_dim, spec, device)
    critic = make_critic(cfg, obs_dim, spec.shape[-1], device)
    loss_module = recipe.make_loss_module(cfg, actor, critic, spec)[0]
    least = make_least(cfg, loss_module)
    if least is not None:
        if mode == "stand-in hook":
            least.value_hook = ConstantValues()
        env.append_transform(least)
    policy = TensorDictSequential(actor, make_noise(cfg, spec, device))
    return iter(make_collector(cfg, env, policy)), least


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algorithm", default="td3", choices=["td3", "sac"])
    parser.add_argument("--frames-per-batch", type=int, default=500)
    parser.add_argument("--num-envs", type=int, default=1, help="the recipe's collector.num_envs")
    parser.add_argument("--repeats", type=int, default=6)
    parser.add_argument("--max-episode-steps", type=int, default=None,
                        help="env.max_episode_steps (default: the task's, 1,000 for HalfCheetah-v5)")
    args = parser.parse_args(argv)
    if args.num_envs < 1 or args.frames_per_batch < 1 or args.frames_per_batch % args.num_envs:
        parser.error(f"--frames-per-batch must be a positive multiple of --num-envs, got {args.frames_per_batch} "
                     f"and {args.num_envs}")
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    return args


def main(argv: list[str] | None = None) -> dict[str, float]:
    args = parse_args(argv)
    built = {mode: build(args.algorithm, mode, args) for mode in MODES}
    collectors = {mode: collector for mode, (collector, _) in built.items()}
    for mode, (collector, least) in built.items():
        # the warm-up: one finished episode per env fills LEAST's reflection set, so it is active from here
        next(collector)
        batches = 1
        while least is not None and not least.active:
            if batches * args.frames_per_batch > 2 * args.num_envs * least.max_episode_steps:
                raise RuntimeError(f"{mode}: LEAST is not active after {batches} warm-up batches "
                                   f"(its reflection set holds {least.reflection_set.num_stored} episodes)")
            next(collector)
            batches += 1
    ms_per_frame = {mode: [] for mode in MODES}
    for repeat in range(args.repeats):
        for mode in MODES if repeat % 2 == 0 else MODES[::-1]:
            start = time.perf_counter()
            next(collectors[mode])
            ms_per_frame[mode].append((time.perf_counter() - start) / args.frames_per_batch * 1e3)
    print(f"# {args.algorithm} HalfCheetah-v5 collection, {args.num_envs} env(s), {torch.get_num_threads()} "
          f"thread(s), median of {args.repeats} batches of {args.frames_per_batch} frames")
    medians = {mode: statistics.median(ms_per_frame[mode]) for mode in MODES}
    for mode in MODES:
        runs = " ".join(f"{x:.2f}" for x in sorted(ms_per_frame[mode]))
        print(f"{mode:<14} {medians[mode]:6.2f} ms/frame   ({runs})")
    cuts = built["full hook"][1].num_cuts
    print(f"LEAST's cost: {medians['full hook'] - medians['off']:.3f} ms per frame "
          f"(stand-in hook: {medians['stand-in hook'] - medians['off']:.3f}); the full-hook run cut {cuts} episodes")
    return medians


if __name__ == "__main__":
    main()
