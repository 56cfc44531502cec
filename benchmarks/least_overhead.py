"""Per-step cost of LEAST: the decision and bookkeeping alone, and with the value hook.

Measures, on this machine:
1. ``LEAST._step`` with ``value_hook=None`` (Q̂ and G already in the step output), the
   reflection sets full (``max_episodes`` episodes of ``L`` steps) and LEAST active, at
   env batch 1 and 8 — everything LEAST adds to a step except the networks' forward;
2. the same transform with a :class:`LEASTValueHook` on TD3-sized networks (256-256);
3. one TD3 training step for scale: a HalfCheetah-v5 env step, the policy forward, and
   one gradient update (critic + actor + target update) at batch 256.

4. what a late-start hook could save (issue 12, item 3) in a default 1M-frame TD3 run
   (``start_frames`` 600k, ``max_episodes`` M = 300, L = 1000, one env): the hook's cost per
   call times the frames before ``start_frames − (M + 1) · L``, the earliest start whose output
   can still reach the sets by the issue's count. Under docs/design.md §3's fill rule no start is
   exact (a fill is a column minimum over the stored rows, fills included, so it can carry a
   value pushed any number of episodes earlier); filling from real values only would bound it
   at ``(2M + 1) · L`` frames, which is past the start of such a run.

5. the hook alone beside its floor: the same forwards (both critics at (s, a), the target actor
   at s', both target critics at (s', a')) on plain ``nn.Module`` copies that share the loss'
   weights, with no tensordict, timed alternately at env batch 1 and 8.

Run: ``python benchmarks/least_overhead.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import copy
import math
import statistics
import time

import torch
from layer_forms import time_alternating  # a sibling script (this folder)
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from throughput import cpu_model  # a sibling script too
from torchrl.data import Bounded
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss

from torchrl_least import LEAST, LEAST_KEYS, LEASTValueHook

OBS_DIM, ACT_DIM = 17, 6  # HalfCheetah-v5


def filled_transform(value_hook, num_envs, max_episodes, max_steps, seed=0):
    """A LEAST transform whose reflection sets hold ``max_episodes`` full episodes, active."""
    generator = torch.Generator().manual_seed(seed)
    least = LEAST(value_hook, max_episode_steps=max_steps, init_episodes=max_episodes // 2,
                  max_episodes=max_episodes, entropy_every=10**9)
    q = torch.randn(max_episodes, max_steps, generator=generator)
    least.reflection_set.push(q, q.abs() + 0.1, torch.full((max_episodes,), max_steps))
    least._reset(None, TensorDict({"step_count": torch.zeros(num_envs, 1, dtype=torch.long)}, [num_envs]))
    assert least.active
    return least


def step_inputs(num_envs, step, with_values):
    root = TensorDict(
        observation=torch.randn(num_envs, OBS_DIM), action=torch.rand(num_envs, ACT_DIM) * 2 - 1,
        step_count=torch.full((num_envs, 1), step, dtype=torch.long), batch_size=[num_envs],
    )
    nxt = TensorDict(
        observation=torch.randn(num_envs, OBS_DIM), reward=torch.randn(num_envs, 1),
        step_count=torch.full((num_envs, 1), step + 1, dtype=torch.long),
        terminated=torch.zeros(num_envs, 1, dtype=torch.bool), truncated=torch.zeros(num_envs, 1, dtype=torch.bool),
        done=torch.zeros(num_envs, 1, dtype=torch.bool), batch_size=[num_envs],
    )
    if with_values:
        # high Q̂ so nothing is cut and the step count keeps running
        nxt[LEAST_KEYS.q] = torch.full((num_envs, 1), 10.0)
        nxt[LEAST_KEYS.td_error] = torch.ones(num_envs, 1)
    return root, nxt


def time_least_steps(least, num_envs, max_steps, repeats, with_values):
    """Median µs per env step over ``repeats`` runs of ``max_steps - 1`` steps.

    Each step gets a fresh shallow copy of its step output, made before the clock starts: the
    timing is ``LEAST._step`` alone.
    """
    inputs = [step_inputs(num_envs, i, with_values) for i in range(max_steps - 1)]
    per_step = []
    for _ in range(repeats):
        least.episode_traces.fill_(math.nan)
        steps = [(root, nxt.clone(False)) for root, nxt in inputs]
        start = time.perf_counter()
        for root, nxt in steps:
            least._step(root, nxt)
        per_step.append((time.perf_counter() - start) / len(inputs) * 1e6)
    return statistics.median(per_step)


def make_td3(hidden=(256, 256)):
    # ReLU hidden layers, as the recipes' networks (TorchRL's MLP defaults to Tanh, whose kernel is
    # several times slower than the matmuls on AVX2-only CPUs and would dominate the update)
    actor = TensorDictModule(
        torch.nn.Sequential(MLP(in_features=OBS_DIM, out_features=ACT_DIM, num_cells=list(hidden),
                                activation_class=torch.nn.ReLU), torch.nn.Tanh()),
        in_keys=["observation"], out_keys=["action"],
    )
    critic = ValueOperator(MLP(in_features=OBS_DIM + ACT_DIM, out_features=1, num_cells=list(hidden),
                               activation_class=torch.nn.ReLU), in_keys=["observation", "action"])
    loss = TD3Loss(actor, critic, action_spec=Bounded(-1.0, 1.0, shape=(ACT_DIM,)))
    loss.make_value_estimator(gamma=0.99)
    return actor, loss


def plain_hook_floor(loss):
    """The hook's arithmetic on plain ``nn.Module`` copies sharing ``loss``' live weights: its floor.

    Returns ``floor(observation, action, next_observation, reward, terminated) -> (Q̂, G)``, what
    :class:`LEASTValueHook` computes for a ``TD3Loss`` (minimum of the two critics, the target
    actor's action, γ from the loss' value estimator), without tensordict or the hook's fused path.
    """

    def sharing(module, params):
        module = copy.deepcopy(module)
        params.to_module(module)  # the loss' tensors themselves: optimiser steps show through
        return module

    critics = [sharing(loss.qvalue_network.module, loss.qvalue_network_params[i]["module"]) for i in range(2)]
    targets = [sharing(loss.qvalue_network.module, loss.target_qvalue_network_params[i]["module"]) for i in range(2)]
    target_actor = sharing(loss.actor_network.module, loss.target_actor_network_params["module"])
    gamma = loss.value_estimator.gamma

    @torch.no_grad()
    def floor(observation, action, next_observation, reward, terminated):
        inputs = torch.cat([observation, action], -1)
        q = torch.minimum(critics[0](inputs), critics[1](inputs))
        next_inputs = torch.cat([next_observation, target_actor(next_observation)], -1)
        next_value = torch.minimum(targets[0](next_inputs), targets[1](next_inputs))
        return q, (reward + gamma * (~terminated) * next_value - q).abs()

    return floor


def time_hook_and_floor(hook, floor, num_envs, repeats, calls=500):
    """Median µs per call of ``hook`` on a transition and of ``floor`` on the same tensors, alternating."""
    root, nxt = step_inputs(num_envs, 5, with_values=False)
    transition = root.clone(False).set("next", nxt)
    args = (root["observation"], root["action"], nxt["observation"], nxt["reward"], nxt["terminated"])
    timing = time_alternating({"hook": lambda: hook(transition), "floor": lambda: floor(*args)}, calls, repeats)
    return timing["hook"], timing["floor"]


def time_td3_training_step(repeats, batch_size=256):
    """(env step µs, policy forward µs, update µs) of one TD3 training step."""
    actor, loss = make_td3()
    updater = SoftUpdate(loss, tau=0.005)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=3e-4)
    optim_critic = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=3e-4)
    batch = TensorDict(
        observation=torch.randn(batch_size, OBS_DIM), action=torch.rand(batch_size, ACT_DIM) * 2 - 1,
        next=TensorDict(observation=torch.randn(batch_size, OBS_DIM), reward=torch.randn(batch_size, 1),
                        done=torch.zeros(batch_size, 1, dtype=torch.bool),
                        terminated=torch.zeros(batch_size, 1, dtype=torch.bool), batch_size=[batch_size]),
        batch_size=[batch_size],
    )

    def update():
        loss_td = loss(batch)
        optim_critic.zero_grad()
        loss_td["loss_qvalue"].backward()
        optim_critic.step()
        optim_actor.zero_grad()
        loss(batch)["loss_actor"].backward()
        optim_actor.step()
        updater.step()

    env = TransformedEnv(GymEnv("HalfCheetah-v5"), DoubleToFloat())
    env.set_seed(0)
    td = env.reset()

    def env_step():
        nonlocal td
        td["action"] = env.action_spec.rand()
        td = env.step_and_maybe_reset(td)[1]

    def policy():
        with torch.no_grad():
            actor(td.select("observation"))

    timings = []
    for fn, n in ((env_step, 500), (policy, 500), (update, 50)):
        for _ in range(5):
            fn()
        runs = []
        for _ in range(repeats):
            start = time.perf_counter()
            for _ in range(n):
                fn()
            runs.append((time.perf_counter() - start) / n * 1e6)
        timings.append(statistics.median(runs))
    env.close()
    return timings


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--max-episodes", type=int, default=350)
    parser.add_argument("--max-steps", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's own)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"# LEAST per-step overhead — torch {torch.__version__}, {cpu_model()}, "
          f"{torch.get_num_threads()} threads, max_episodes={args.max_episodes}, L={args.max_steps}")
    rows = []
    for num_envs in (1, 8):
        least = filled_transform(None, num_envs, args.max_episodes, args.max_steps)
        total = time_least_steps(least, num_envs, args.max_steps, args.repeats, with_values=True)
        rows.append((f"decision + bookkeeping (no hook), batch {num_envs}", total, total / num_envs))
    actor, loss = make_td3()
    hook = LEASTValueHook.from_loss(loss)
    for num_envs in (1, 8):
        least = filled_transform(hook, num_envs, args.max_episodes, args.max_steps)
        total = time_least_steps(least, num_envs, args.max_steps, args.repeats, with_values=False)
        rows.append((f"whole transform + LEASTValueHook (TD3 256-256), batch {num_envs}", total, total / num_envs))
    floor = plain_hook_floor(loss)
    for num_envs in (1, 8):
        hook_us, floor_us = time_hook_and_floor(hook, floor, num_envs, args.repeats)
        rows.append((f"LEASTValueHook alone, batch {num_envs}", hook_us, hook_us / num_envs))
        rows.append((f"  its floor: the same forwards in plain PyTorch, batch {num_envs}", floor_us, floor_us / num_envs))
    env_us, policy_us, update_us = time_td3_training_step(args.repeats)
    print(f"{'what':<62} {'µs per call':>12} {'µs per env step':>16}")
    for name, per_call, per_env in rows:
        print(f"{name:<62} {per_call:>12.1f} {per_env:>16.1f}")
    train_step = env_us + policy_us + update_us
    print(f"{'TD3 training step: env step':<62} {env_us:>12.1f}")
    print(f"{'TD3 training step: policy forward (batch 1)':<62} {policy_us:>12.1f}")
    print(f"{'TD3 training step: one update at batch 256':<62} {update_us:>12.1f}")
    hook_batch1 = rows[2][1]
    print(f"LEAST with hook at batch 1 = {hook_batch1:.0f} µs = {100 * hook_batch1 / train_step:.1f}% of one TD3 "
          f"training step ({train_step:.0f} µs: env step + policy + one update)")
    total, start, max_episodes, steps = 1_000_000, 600_000, 300, 1000
    hook_only = hook_batch1 - rows[0][1]
    for label, span in (("(M + 1)·L, the issue's count", (max_episodes + 1) * steps),
                        ("(2M + 1)·L, fills from real values only", (2 * max_episodes + 1) * steps)):
        skippable = max(start - span, 0)
        print(f"late-start hook, {label}: {skippable:,} of {total:,} frames without the hook = "
              f"{skippable * hook_only / 1e6:.0f} s of a {total * (train_step + hook_batch1) / 1e6 / 3600:.1f} h "
              f"TD3+LEAST run ({100 * skippable * hook_only / (total * (train_step + hook_batch1)):.1f} %)")


if __name__ == "__main__":
    main()
