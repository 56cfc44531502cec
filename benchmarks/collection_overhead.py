"""Collection-only cost of LEAST inside a recipe, split into the entries it writes, its rule and its hook.

Builds a recipe's training env, policy and collector (no updates, no replay buffer) five times:

- ``off``: LEAST off;
- ``stop rate only``: a transform that declares and writes ``("least", "stop_rate")`` alone (what
  the exploration module reads), so ``entries only`` minus this row is what carrying LEAST's
  other four entries costs: what a LEAST writing fewer entries would save;
- ``entries only``: a transform that writes LEAST's five ``("least", ...)`` entries at every step
  through LEAST's own write path, with no decision, so the exploration module reads β as with
  LEAST: what TorchRL's env wrapper and collector pay to carry the entries;
- ``stand-in hook``: LEAST on with a stand-in value hook writing a constant Q̂ and G (the rule, its
  bookkeeping and the entries, without the networks' forward); a constant Q̂ never falls below
  its own threshold, so this run cuts nothing and its episodes are as long as the ``off`` run's;
- ``full hook``: LEAST on with the real ``LEASTValueHook``, its forward timed where it runs (the
  hook row minus that time is what the hook's weights and code cost the rest of the step: the
  policy, the env and the collector run slower after it, on caches it filled).

A warm-up finishes one episode in every env, so LEAST is active (and may cut) for every timed
batch; the script fails if it is not, or if the stand-in cut. Batches of ``--frames-per-batch``
frames are collected in alternating order; the median ms per frame is printed, LEAST's cost per
frame (full hook − off), and its split: the entries (entries only − off, of which the four
besides β: entries only − stop rate only), the rule (stand-in − entries only) and the hook
(full − stand-in), beside the hook's forward timed where it runs. Cuts shorten episodes, so the
full-hook run also pays for more resets; its cuts are printed.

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
import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.data import Bounded, Composite
from torchrl.envs import Transform

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
sys.path.insert(0, str(RECIPES))

from torchrl_least import LEAST, LEAST_KEYS  # noqa: E402
from torchrl_least.training import (  # noqa: E402
    make_collector,
    make_critic,
    make_env,
    make_least,
    make_noise,
    make_tanh_normal_actor,
    resolve_config,
)

MODES = ("off", "stop rate only", "entries only", "stand-in hook", "full hook")


class ConstantValues(TensorDictModuleBase):
    """Writes a constant Q̂ and G: LEAST's bookkeeping without any network.

    Q̂ = 1 at every step makes every stored column's median 1 and the threshold at most
    0.75 (the band's top), so the rule runs in full and never cuts.
    """

    in_keys = ["observation"]
    out_keys = [LEAST_KEYS.q, LEAST_KEYS.td_error]

    def forward(self, tensordict):
        tensordict.set(LEAST_KEYS.q, torch.ones(*tensordict.batch_size, 1))
        tensordict.set(LEAST_KEYS.td_error, torch.ones(*tensordict.batch_size, 1))
        return tensordict


class EntriesOnly(LEAST):
    """LEAST's entries, written at every step through its write path (τ NaN, no cut), with no rule."""

    def _step(self, tensordict, next_tensordict):
        num_envs = next_tensordict.batch_size.numel()
        no = np.zeros(num_envs, dtype=bool)
        self._write_outputs(next_tensordict, np.full((3, num_envs), np.nan, dtype=np.float32), no, no)
        return next_tensordict


class TimedModule(TensorDictModuleBase):
    """``module``, with the wall time of each call added to :attr:`seconds` and :attr:`calls`."""

    def __init__(self, module: TensorDictModuleBase) -> None:
        super().__init__()
        self.module, self.in_keys, self.out_keys = module, module.in_keys, module.out_keys
        self.seconds, self.calls = 0.0, 0

    def forward(self, tensordict):
        start = time.perf_counter()
        out = self.module(tensordict)
        self.seconds += time.perf_counter() - start
        self.calls += 1
        return out


class StopRateOnly(Transform):
    """Declares and writes ``("least", "stop_rate")`` alone (β = 0): the one entry the policy reads."""

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = (*observation_spec.shape, 1)
        observation_spec[LEAST_KEYS.stop_rate[0]] = Composite(
            {LEAST_KEYS.stop_rate[1]: Bounded(0.0, 1.0, shape=shape, dtype=torch.float32)}, shape=observation_spec.shape
        )
        return observation_spec

    def _write(self, tensordict):
        stop_rate = torch.zeros(*tensordict.batch_size, 1)
        tensordict.set(LEAST_KEYS.stop_rate[0], TensorDict({LEAST_KEYS.stop_rate[1]: stop_rate}, tensordict.batch_size))
        return tensordict

    def _reset(self, tensordict, tensordict_reset):
        return self._write(tensordict_reset)

    def _step(self, tensordict, next_tensordict):
        return self._write(next_tensordict)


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
        if mode == "stop rate only":
            least = StopRateOnly()
        if mode == "entries only":
            least = EntriesOnly(None, max_episode_steps=least.max_episode_steps)
        if mode == "stand-in hook":
            least.value_hook = ConstantValues()
        if mode == "full hook":
            least.value_hook = TimedModule(least.value_hook)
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
        while mode in ("stand-in hook", "full hook") and not least.active:
            if batches * args.frames_per_batch > 2 * args.num_envs * least.max_episode_steps:
                raise RuntimeError(f"{mode}: LEAST is not active after {batches} warm-up batches "
                                   f"(its reflection set holds {least.reflection_set.num_stored} episodes)")
            next(collector)
            batches += 1
    ms_per_frame = {mode: [] for mode in MODES}
    timed_hook = built["full hook"][1].value_hook
    hook_seconds, hook_calls = 0.0, 0
    for repeat in range(args.repeats):
        for mode in MODES if repeat % 2 == 0 else MODES[::-1]:
            seconds, calls = timed_hook.seconds, timed_hook.calls
            start = time.perf_counter()
            next(collectors[mode])
            ms_per_frame[mode].append((time.perf_counter() - start) / args.frames_per_batch * 1e3)
            hook_seconds += timed_hook.seconds - seconds
            hook_calls += timed_hook.calls - calls
    print(f"# {args.algorithm} HalfCheetah-v5 collection, {args.num_envs} env(s), {torch.get_num_threads()} "
          f"thread(s), median of {args.repeats} batches of {args.frames_per_batch} frames")
    medians = {mode: statistics.median(ms_per_frame[mode]) for mode in MODES}
    for mode in MODES:
        runs = " ".join(f"{x:.2f}" for x in sorted(ms_per_frame[mode]))
        print(f"{mode:<14} {medians[mode]:6.2f} ms/frame   ({runs})")
    stand_in_cuts, cuts = built["stand-in hook"][1].num_cuts, built["full hook"][1].num_cuts
    if stand_in_cuts:
        raise RuntimeError(f"the stand-in hook's run cut {stand_in_cuts} episodes: its row is not the rule's cost alone")
    print(f"LEAST's cost: {medians['full hook'] - medians['off']:.3f} ms per frame = entries "
          f"{medians['entries only'] - medians['off']:.3f} + rule {medians['stand-in hook'] - medians['entries only']:.3f}"
          f" + hook {medians['full hook'] - medians['stand-in hook']:.3f}; the full-hook run cut {cuts} episodes")
    print(f"of the entries, the four besides β: {medians['entries only'] - medians['stop rate only']:.3f} ms per frame")
    hook_own = hook_seconds / (hook_calls * args.num_envs) * 1e3
    print(f"the hook's forward itself: {hook_seconds / hook_calls * 1e6:.0f} µs a call = {hook_own:.3f} ms per frame "
          f"(mean over the timed batches); the rest of the hook's row is its effect on the rest of the step")
    return medians


if __name__ == "__main__":
    main()
