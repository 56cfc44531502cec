"""One Stable-Baselines3 SAC or TD3 run at the recipes' settings; prints its training-phase frames/s.

Run by ``benchmarks/throughput.py`` inside the separate SB3 virtualenv (``--setup`` builds it),
never imported by the package. Settings match the recipes' benchmark runs: HalfCheetah-v5,
one env, ``--warmup-frames`` uniform random actions, then UTD 1 (``train_freq=1``,
``gradient_steps=1``), batch 256, 256-256 networks for actor and critics, Adam at 3e-4, γ 0.99,
τ 0.005; TD3 with Gaussian exploration noise σ 0.1 and its delayed actor update (2).
The figure is frames collected after the warm-up over the wall time from the end of the
warm-up to the end of training: collection and updates, as the recipes' ``time/training_fps``.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise


class TrainingClock(BaseCallback):
    """Marks the wall time when the warm-up ends and when training ends."""

    def __init__(self, warmup_frames: int) -> None:
        super().__init__()
        self.warmup_frames = warmup_frames
        self.start: float | None = None

    def _on_step(self) -> bool:
        if self.start is None and self.num_timesteps >= self.warmup_frames:
            self.start = time.perf_counter()
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithm", choices=["sac", "td3"], required=True)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--warmup-frames", type=int, default=1000)
    parser.add_argument("--train-frames", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = gym.make(args.env)
    common = dict(
        learning_rate=3e-4, buffer_size=1_000_000, learning_starts=args.warmup_frames, batch_size=256,
        tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, policy_kwargs={"net_arch": [256, 256]},
        seed=args.seed, device="cpu", verbose=0,
    )
    if args.algorithm == "sac":
        model = SAC("MlpPolicy", env, **common)
    else:
        action_dim = env.action_space.shape[-1]
        noise = NormalActionNoise(np.zeros(action_dim), 0.1 * np.ones(action_dim))
        model = TD3("MlpPolicy", env, action_noise=noise, policy_delay=2, **common)
    clock = TrainingClock(args.warmup_frames)
    model.learn(total_timesteps=args.warmup_frames + args.train_frames, callback=clock)
    seconds = time.perf_counter() - clock.start
    print(json.dumps({"training_fps": args.train_frames / seconds, "threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main()
