"""Collection-only cost of LEAST inside a recipe: ms per frame with LEAST off, with a stand-in hook, and on.

Builds a recipe's training env, policy and collector (no updates, no replay buffer) three times:
LEAST off; LEAST on with a constant stand-in value hook (the transform, its keys and specs, and
the collector's handling of them, without the networks' forward); and LEAST on with the real
``LEASTValueHook``. LEAST is active from the first frame. Batches of ``--frames-per-batch``
frames are collected in alternating order; the median ms per frame is printed.

    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/collection_overhead.py --algorithm td3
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


def build(algorithm: str, mode: str, frames_per_batch: int):
    import importlib

    recipe = importlib.import_module(f"{algorithm}_least")
    overrides = [f"least.enabled={mode != 'off'}", "least.start_frames=0", "least.init_episodes=1",
                 "collector.init_random_frames=0", f"collector.frames_per_batch={frames_per_batch}",
                 "collector.total_frames=100000000", "logger.backend=none"]
    with hydra.initialize_config_dir(config_dir=str(RECIPES / "config"), version_base=None):
        cfg = resolve_config(hydra.compose(config_name=algorithm, overrides=overrides), algorithm, overrides=overrides)
    env = make_env(cfg)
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
    return iter(make_collector(cfg, env, policy))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algorithm", default="td3", choices=["td3", "sac"])
    parser.add_argument("--frames-per-batch", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=6)
    args = parser.parse_args()
    collectors = {mode: build(args.algorithm, mode, args.frames_per_batch) for mode in MODES}
    for collector in collectors.values():
        next(collector)  # warm-up
    ms_per_frame = {mode: [] for mode in MODES}
    for repeat in range(args.repeats):
        for mode in MODES if repeat % 2 == 0 else MODES[::-1]:
            start = time.perf_counter()
            next(collectors[mode])
            ms_per_frame[mode].append((time.perf_counter() - start) / args.frames_per_batch * 1e3)
    print(f"# {args.algorithm} HalfCheetah-v5 collection, {torch.get_num_threads()} thread(s), "
          f"median of {args.repeats} batches of {args.frames_per_batch} frames")
    for mode in MODES:
        runs = " ".join(f"{x:.2f}" for x in sorted(ms_per_frame[mode]))
        print(f"{mode:<14} {statistics.median(ms_per_frame[mode]):6.2f} ms/frame   ({runs})")


if __name__ == "__main__":
    main()
