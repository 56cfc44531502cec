"""A plain PyTorch TD3, SAC or DroQ training loop, no TorchRL: the yardstick of ``benchmarks/throughput.py``.

What a user would write by hand in about a hundred lines: ``nn.Sequential`` 256-256 ReLU
networks, a NumPy replay buffer, one gymnasium env stepped one frame at a time, one update per
frame (UTD 1), batch 256, Adam. The settings are the recipes' (``recipes/config/{td3,sac}.yaml``):
TD3 with σ* = 0.1 exploration noise, target smoothing 0.2 clipped at 0.5, the actor and the
targets every second update, polyak 0.995, Adam eps 1e-4; SAC with a tanh-Gaussian actor whose
std is a biased softplus floored at 0.1, twin critics, a learned temperature towards −|A|,
polyak 0.995 after every update; DroQ (``preset=droq``, the floor of ``benchmarks/droq_fused.py``)
is that SAC with Dropout(0.01) and LayerNorm in each critic layer and 20 updates per frame. Our
recipes collect ``frames_per_batch`` frames, then run as many updates; this loop alternates one
frame and its updates, as SB3 and most hand-written loops do.

``--value-forwards`` adds, after every training frame's env step, the forwards LEAST's value hook
runs at batch 1 (both critics at (s, a), the target actor at s', both target critics at (s', a'),
and G from them): LEAST's unavoidable per-step arithmetic, so the ratio of the two loops is the
floor of ``LEAST on / off`` on this machine.

It prints one JSON line, as ``sb3_worker.py``: the frames collected after the warm-up over the
wall time from the end of the warm-up to the end of training (collection and updates), the
measure of the recipes' ``time/training_fps``, and the mean of the last 100 critic losses (a
finite number shows the loop trained).

    MUJOCO_GL=egl .venv/bin/python benchmarks/plain_loop.py --algorithm sac --train-frames 1000
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

HIDDEN = 256
GAMMA, POLYAK, LR, BATCH = 0.99, 0.995, 3e-4, 256
SCALE_LB = 0.1
SOFTPLUS_BIAS = math.log(math.e - 1.0)  # softplus(0 + bias) = 1: the actor's std at a zero pre-activation


DROQ_DROPOUT, DROQ_UTD = 0.01, 20  # preset=droq: critic dropout and layer norm, 20 updates per frame


def mlp(inputs: int, outputs: int, dropout: float = 0.0, layer_norm: bool = False) -> nn.Sequential:
    """Two hidden ReLU layers; DroQ's critics put Dropout then LayerNorm before each ReLU (TorchRL's order)."""
    layers: list[nn.Module] = []
    for width_in in (inputs, HIDDEN):
        layers.append(nn.Linear(width_in, HIDDEN))
        if dropout:
            layers.append(nn.Dropout(dropout))
        if layer_norm:
            layers.append(nn.LayerNorm(HIDDEN))
        layers.append(nn.ReLU())
    return nn.Sequential(*layers, nn.Linear(HIDDEN, outputs))


class Replay:
    """Preallocated NumPy arrays, uniform sampling with replacement."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, seed: int) -> None:
        self.obs = np.empty((capacity, obs_dim), np.float32)
        self.next_obs = np.empty((capacity, obs_dim), np.float32)
        self.action = np.empty((capacity, action_dim), np.float32)
        self.reward = np.empty((capacity, 1), np.float32)
        self.terminated = np.empty((capacity, 1), np.float32)
        self.size, self.cursor, self.rng = 0, 0, np.random.default_rng(seed)

    def add(self, obs, action, reward, next_obs, terminated) -> None:
        i = self.cursor
        self.obs[i], self.action[i], self.reward[i], self.next_obs[i], self.terminated[i] = (
            obs, action, reward, next_obs, terminated)
        self.cursor = (i + 1) % len(self.obs)
        self.size = min(self.size + 1, len(self.obs))

    def sample(self) -> list[torch.Tensor]:
        index = self.rng.integers(0, self.size, BATCH)
        return [torch.from_numpy(a[index]) for a in (self.obs, self.action, self.reward, self.next_obs, self.terminated)]


def polyak(target: nn.Module, online: nn.Module) -> None:
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), 1.0 - POLYAK)


class TD3:
    updates_per_frame = 1

    def __init__(self, obs_dim: int, action_dim: int) -> None:
        self.actor, self.q1, self.q2 = mlp(obs_dim, action_dim), mlp(obs_dim + action_dim, 1), mlp(obs_dim + action_dim, 1)
        self.targets = copy.deepcopy((self.actor, self.q1, self.q2))
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=LR, eps=1e-4)
        self.critic_optim = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=LR, eps=1e-4)
        self.updates = 0

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        action = self.actor(obs).tanh()
        return (action + 0.1 * torch.randn_like(action)).clamp(-1.0, 1.0)

    def update(self, obs, action, reward, next_obs, terminated) -> float:
        target_actor, target_q1, target_q2 = self.targets
        with torch.no_grad():
            smoothing = (0.2 * torch.randn_like(action)).clamp(-0.5, 0.5)
            next_action = (target_actor(next_obs).tanh() + smoothing).clamp(-1.0, 1.0)
            next_in = torch.cat([next_obs, next_action], -1)
            target = reward + GAMMA * (1.0 - terminated) * torch.min(target_q1(next_in), target_q2(next_in))
        q_in = torch.cat([obs, action], -1)
        critic_loss = F.mse_loss(self.q1(q_in), target) + F.mse_loss(self.q2(q_in), target)
        self.critic_optim.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optim.step()
        self.updates += 1
        if self.updates % 2 == 0:
            actor_loss = -self.q1(torch.cat([obs, self.actor(obs).tanh()], -1)).mean()
            self.actor_optim.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_optim.step()
            for target_net, net in zip(self.targets, (self.actor, self.q1, self.q2)):
                polyak(target_net, net)
        return critic_loss.item()

    @torch.no_grad()
    def values(self, obs, action, reward, next_obs, terminated) -> tuple[torch.Tensor, torch.Tensor]:
        """Q̂ and G of a transition as LEAST's hook computes them for TD3 (the target actor, no smoothing)."""
        target_actor, target_q1, target_q2 = self.targets
        q_in = torch.cat([obs, action], -1)
        q = torch.min(self.q1(q_in), self.q2(q_in))
        next_in = torch.cat([next_obs, target_actor(next_obs).tanh()], -1)
        next_value = torch.min(target_q1(next_in), target_q2(next_in))
        return q, (reward + GAMMA * (1.0 - terminated) * next_value - q).abs()


class SAC:
    updates_per_frame = 1
    critic_dropout, critic_layer_norm = 0.0, False

    def __init__(self, obs_dim: int, action_dim: int) -> None:
        self.actor = mlp(obs_dim, 2 * action_dim)
        self.q1, self.q2 = (mlp(obs_dim + action_dim, 1, self.critic_dropout, self.critic_layer_norm) for _ in range(2))
        self.target_q1, self.target_q2 = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.log_alpha = torch.zeros((), requires_grad=True)  # α starts at 1, as the recipe's alpha_init
        self.target_entropy = -float(action_dim)
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=LR)
        self.critic_optim = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=LR)
        self.alpha_optim = torch.optim.Adam([self.log_alpha], lr=LR)

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A tanh-squashed Gaussian action and its log-probability."""
        mean, pre_scale = self.actor(obs).chunk(2, -1)
        std = F.softplus(pre_scale + SOFTPLUS_BIAS).clamp_min(SCALE_LB)
        normal = torch.distributions.Normal(mean, std)
        raw = normal.rsample()
        action = raw.tanh()
        log_prob = normal.log_prob(raw) - 2.0 * (math.log(2.0) - raw - F.softplus(-2.0 * raw))
        return action, log_prob.sum(-1, keepdim=True)

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.sample(obs)[0]

    def update(self, obs, action, reward, next_obs, terminated) -> float:
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            next_action, next_log_prob = self.sample(next_obs)
            next_in = torch.cat([next_obs, next_action], -1)
            next_value = torch.min(self.target_q1(next_in), self.target_q2(next_in)) - alpha * next_log_prob
            target = reward + GAMMA * (1.0 - terminated) * next_value
        q_in = torch.cat([obs, action], -1)
        critic_loss = F.mse_loss(self.q1(q_in), target) + F.mse_loss(self.q2(q_in), target)
        self.critic_optim.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optim.step()

        new_action, log_prob = self.sample(obs)
        new_in = torch.cat([obs, new_action], -1)
        actor_loss = (alpha * log_prob - torch.min(self.q1(new_in), self.q2(new_in))).mean()
        self.actor_optim.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optim.step()
        alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        self.alpha_optim.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_optim.step()
        polyak(self.target_q1, self.q1)
        polyak(self.target_q2, self.q2)
        return critic_loss.item()

    @torch.no_grad()
    def values(self, obs, action, reward, next_obs, terminated) -> tuple[torch.Tensor, torch.Tensor]:
        """Q̂ and G as LEAST's hook computes them for SAC (the actor's deterministic action, no entropy)."""
        q_in = torch.cat([obs, action], -1)
        q = torch.min(self.q1(q_in), self.q2(q_in))
        next_in = torch.cat([next_obs, self.actor(next_obs).chunk(2, -1)[0].tanh()], -1)
        next_value = torch.min(self.target_q1(next_in), self.target_q2(next_in))
        return q, (reward + GAMMA * (1.0 - terminated) * next_value - q).abs()


class DroQ(SAC):
    """SAC with dropout and layer-norm critics at 20 updates per frame: the recipes' ``preset=droq``."""

    updates_per_frame = DROQ_UTD
    critic_dropout, critic_layer_norm = DROQ_DROPOUT, True


AGENTS = {"td3": TD3, "sac": SAC, "droq": DroQ}


def train(algorithm: str, env_name: str, warmup_frames: int, train_frames: int, seed: int,
          capacity: int = 1_000_000, progress_every: int = 0, value_forwards: bool = False) -> dict[str, float]:
    """Runs the loop; returns its training-phase frames/s and mean recent critic loss.

    ``value_forwards``: also compute LEAST's Q̂ and G at every training frame (see the module's docstring).

    ``progress_every`` > 0 prints ``[plain_loop] frames N`` on stderr every that many frames: the
    progress ``benchmarks/breakdown.py`` reads to start its profiler after the warm-up.
    """
    if progress_every < 0:
        raise ValueError(f"progress_every must be >= 0, got {progress_every}")
    if warmup_frames < BATCH:
        raise ValueError(f"warmup_frames must be >= the batch size {BATCH}, got {warmup_frames}")
    if train_frames < 1:
        raise ValueError(f"train_frames must be >= 1, got {train_frames}")
    if value_forwards and algorithm == "droq":
        raise ValueError("value_forwards is for td3 and sac (the throughput table's algorithms), not droq")
    torch.manual_seed(seed)
    env = gym.make(env_name)
    if not np.allclose(np.abs(env.action_space.low), 1.0) or not np.allclose(env.action_space.high, 1.0):
        raise ValueError(f"{env_name}'s actions must lie in [-1, 1] (the actor's tanh), got {env.action_space}")
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    if algorithm not in AGENTS:
        raise ValueError(f"algorithm must be one of {sorted(AGENTS)}, got {algorithm!r}")
    agent = AGENTS[algorithm](obs_dim, action_dim)
    updates_per_frame = agent.updates_per_frame
    replay = Replay(capacity, obs_dim, action_dim, seed)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    losses: list[float] = []
    last_q = math.nan
    start = None
    for frame in range(warmup_frames + train_frames):
        if frame == warmup_frames:
            start = time.perf_counter()
        if frame < warmup_frames:
            action = env.action_space.sample()
        else:
            action = agent.act(torch.as_tensor(obs, dtype=torch.float32)).numpy()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        replay.add(obs, action, reward, next_obs, float(terminated))
        if value_forwards and frame >= warmup_frames:
            transition = (obs, action, [reward], next_obs, [float(terminated)])
            q, td_error = agent.values(*(torch.as_tensor(np.asarray(x), dtype=torch.float32)[None] for x in transition))
            last_q, _ = q.item(), td_error.item()  # the transform reads both on the host
        obs = env.reset()[0] if terminated or truncated else next_obs
        if frame >= warmup_frames:
            for _ in range(updates_per_frame):
                losses.append(agent.update(*replay.sample()))
        if progress_every and (frame + 1) % progress_every == 0:
            print(f"[plain_loop] frames {frame + 1}", file=sys.stderr, flush=True)
    seconds = time.perf_counter() - start
    result = {"training_fps": train_frames / seconds, "critic_loss": float(np.mean(losses[-100:])),
              "threads": torch.get_num_threads()}
    if value_forwards:
        result["last_q"] = last_q
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithm", choices=sorted(AGENTS), required=True)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--warmup-frames", type=int, default=1000)
    parser.add_argument("--train-frames", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None, help="torch threads; default: torch's own")
    parser.add_argument("--progress-every", type=int, default=0,
                        help="print '[plain_loop] frames N' on stderr every N frames (0: never)")
    parser.add_argument("--value-forwards", action="store_true",
                        help="also run LEAST's value forwards at every training frame (td3, sac)")
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    result = train(args.algorithm, args.env, args.warmup_frames, args.train_frames, args.seed,
                   progress_every=args.progress_every, value_forwards=args.value_forwards)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
