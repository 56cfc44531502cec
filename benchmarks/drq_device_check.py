"""DrQ-v2 + LEAST device check: where a training step's time goes, end-to-end frames/s, GPU memory, 1M-frame cost.

Measures, on this machine and ``--device``:

1. the pieces of one agent step: the env step (physics of the repeated frames, then one render
   at 84x84), the policy forward (encoder + actor + noise, batch 1) and LEAST's value hook (both
   observations encoded, critics, target critics);
2. the pieces of one update at ``--batch-size`` and at the task's own batch size: replay sampling
   (frame-stack gather, n-step returns, copy to the device) and the update (augment + encode,
   critic step, actor step, target update), with the peak GPU memory;
3. ``recipes/drq_least.py`` end to end for ``--frames`` frames with LEAST on (a subprocess; the
   recipe logs ``time/training_fps`` and, on CUDA, ``time/cuda_max_memory_gb``);
4. the extrapolated cost of a 1M-frame run (500k agent steps, 250k updates, DrQ-v2's evaluation of
   10 episodes every 10k frames) from (1) and (2).

Run: ``python benchmarks/drq_device_check.py`` (CUDA if present, else CPU with a tiny batch);
``--device cpu --batch-size 16 --frames 400`` is the CPU smoke configuration. Only ``--frames``
frames are trained, a few minutes at most.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir

from torchrl_least.drqv2 import make_drqv2_value_hook, setup_rendering
from torchrl_least.drqv2.builders import make_agent, make_env, make_noise, make_policy, make_replay_buffer
from torchrl_least.drqv2.config import resolve_drq_config

REPO = Path(__file__).resolve().parents[1]
FULL_FRAMES = 1_000_000


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device: torch.device, repeats: int, warmup: int = 2) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls, after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        sync(device)
        start = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def config(args, batch_size: int | None = None):
    """The recipe's resolved config for ``--env`` (the task's batch size unless ``batch_size``)."""
    overrides = [
        f"env.name={args.env}", f"device={args.device}", "replay_buffer.size=20000",
        f"logger.log_dir={tempfile.gettempdir()}/drq_device_check", "resume=null",
    ]
    if batch_size is not None:
        overrides.append(f"optim.batch_size={batch_size}")
    with initialize_config_dir(config_dir=str(REPO / "recipes" / "config"), version_base=None):
        cfg = compose(config_name="drq", overrides=overrides)
    return resolve_drq_config(cfg, overrides)


def env_costs(cfg, repeats: int) -> dict[str, float]:
    """Seconds per agent step: the whole env step, and its physics and render parts."""
    env = make_env(cfg, seed=0)
    td = env.reset()
    action_spec = env.action_spec_unbatched

    def env_step():
        nonlocal td
        td = env.rand_step(td)
        td = env.step_mdp(td) if not td["next", "done"].any() else env.reset()

    step = timed(env_step, torch.device("cpu"), repeats)
    physics = env.base_env._env.physics  # through the pixel wrapper and the action repeat
    render_kwargs = env.base_env._env._render_kwargs
    render = timed(lambda: physics.render(**render_kwargs), torch.device("cpu"), repeats)
    zeros = np.zeros(action_spec.shape)
    raw = env.base_env._env._env  # ActionRepeat, under the pixel wrapper: physics only

    def physics_step():
        if raw.step(zeros).last():
            raw.reset()

    physics_only = timed(physics_step, torch.device("cpu"), repeats)
    env.close()
    return {"env_step": step, "physics": physics_only, "render": render}


def agent_costs(cfg, env, repeats: int) -> dict[str, float]:
    """Seconds of the policy forward and LEAST's hook (batch 1), on ``cfg.device``."""
    device = torch.device(cfg.device)
    agent = make_agent(cfg, env)
    noise = make_noise(cfg, env.action_spec_unbatched.to(device))
    policy = make_policy(agent, noise)
    hook = make_drqv2_value_hook(agent.loss)
    td = env.reset()
    td = env.rand_step(td)
    with torch.no_grad():
        act = timed(lambda: policy(td.exclude("next").to(device)), device, repeats)
        value = timed(lambda: hook(td.clone()), device, repeats)
    return {"policy": act, "least_hook": value}


def update_costs(cfg, env, repeats: int) -> dict[str, float]:
    """Seconds of a replay sample and of one update at ``cfg.optim.batch_size``; peak GPU memory."""
    device = torch.device(cfg.device)
    agent = make_agent(cfg, env)
    rb = make_replay_buffer(cfg)
    rollout = env.rollout(120, break_when_any_done=False)  # real frames, a few episodes' worth of rows
    while len(rb) < 4 * cfg.optim.batch_size + 10:
        rb.extend(rollout)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    sample = timed(lambda: rb.sample().to(device, non_blocking=True), device, repeats)
    batch = rb.sample().to(device)
    update = timed(lambda: agent.update(batch.copy(), 0.5), device, repeats, warmup=1)
    loss = agent.loss
    encode = timed(lambda: loss.encode(batch.copy()), device, repeats, warmup=1)
    out = {"sample": sample, "update": update, "encode_fwd": encode}
    if device.type == "cuda":
        out["cuda_max_memory_gb"] = torch.cuda.max_memory_allocated(device) / 2**30
    return out


def recipe_run(args, batch_size: int) -> dict[str, float]:
    """``recipes/drq_least.py`` for ``--frames`` frames with LEAST forced on early; its logged throughput."""
    with tempfile.TemporaryDirectory() as tmp:
        random_frames = max(args.frames // 4 // 20 * 20, 20)
        overrides = [
            f"env.name={args.env}", f"device={args.device}", f"collector.total_frames={args.frames}",
            f"collector.init_random_frames={random_frames}", "collector.frames_per_batch=20",
            f"optim.batch_size={batch_size}", "replay_buffer.size=20000", "env.max_episode_steps=50",
            f"least.start_frames={random_frames}", "least.init_episodes=2", "logger.eval_every=0",
            "logger.backend=csv", "logger.log_every=5", "checkpoint.every=0",
            f"logger.log_dir={tmp}/run", f"hydra.run.dir={tmp}/hydra",
        ]
        if args.num_threads:
            overrides.append(f"num_threads={args.num_threads}")
        start = time.perf_counter()
        result = subprocess.run([sys.executable, str(REPO / "recipes" / "drq_least.py"), *overrides],
                                capture_output=True, text=True, cwd=tmp)
        wall = time.perf_counter() - start
        if result.returncode != 0:
            print(result.stderr[-4000:])
            raise SystemExit("the recipe run failed")
        out = {"wall_s": wall}
        for name in ("time/training_fps", "time/cuda_max_memory_gb", "least/num_cuts"):
            files = list(Path(tmp, "run").glob(f"*/scalars/{name}.csv"))
            if files:
                with open(files[0]) as file:
                    out[name] = float(list(csv.reader(file))[-1][1])
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--env", default="walker-walk")
    parser.add_argument("--batch-size", type=int, default=None, help="update batch (default: the task's on CUDA, 16 on CPU)")
    parser.add_argument("--frames", type=int, default=None, help="frames of the recipe run (default 4000 CUDA, 400 CPU)")
    parser.add_argument("--num-threads", type=int, default=None, help="torch CPU threads (default PyTorch's)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-recipe", action="store_true")
    args = parser.parse_args()
    device = torch.device(args.device)
    cuda = device.type == "cuda"
    args.frames = args.frames or (4000 if cuda else 400)
    if args.num_threads:
        torch.set_num_threads(args.num_threads)
    torch.manual_seed(0)

    print(f"torch {torch.__version__}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"{torch.get_num_threads()} torch threads, device {device}"
          + (f" ({torch.cuda.get_device_name(device)})" if cuda else ""))
    try:
        print(f"MUJOCO_GL={setup_rendering()}")
    except RuntimeError as err:
        raise SystemExit(str(err)) from err
    task_batch = config(args).optim.batch_size
    small_batch = args.batch_size or (task_batch if cuda else 16)
    cfg = config(args, small_batch)
    env = make_env(cfg, seed=0)

    costs = env_costs(cfg, 4 * args.repeats)
    costs.update(agent_costs(cfg, env, 4 * args.repeats))
    print("\nper agent step (ms): " + ", ".join(f"{k} {v * 1e3:.2f}" for k, v in costs.items()))
    updates = {small_batch: update_costs(cfg, env, args.repeats)}
    if task_batch != small_batch:
        updates[task_batch] = update_costs(config(args, task_batch), env, max(2, args.repeats // 2))
    for batch, cost in updates.items():
        print(f"per update at batch {batch} (ms): " + ", ".join(
            f"{k} {v * 1e3:.1f}" if k != "cuda_max_memory_gb" else f"peak GPU memory {v:.2f} GB" for k, v in cost.items()))
    env.close()

    if not args.skip_recipe:
        run = recipe_run(args, small_batch)
        print(f"\nrecipe, {args.frames} frames at batch {small_batch} with LEAST: " + ", ".join(
            f"{k} {v:.4g}" for k, v in run.items()))

    # 1M frames = 500k agent steps (action repeat 2), 250k updates (one per 2 steps), and
    # DrQ-v2's evaluation: 10 episodes of 500 steps every 10k frames (100 evaluations).
    steps = FULL_FRAMES // cfg.env.action_repeat
    num_updates = steps // cfg.optim.update_every
    eval_steps = FULL_FRAMES // cfg.logger.eval_every * cfg.logger.eval_episodes * cfg.env.max_episode_steps
    act = costs["env_step"] + costs["policy"]
    print(f"\n1M-frame run, extrapolated ({steps} agent steps, {num_updates} updates, {eval_steps} eval steps):")
    for batch, cost in updates.items():
        parts = {
            "collect": steps * act,
            "least_hook": steps * costs["least_hook"],
            "updates": num_updates * (cost["sample"] + cost["update"]),
            "eval": eval_steps * act,
        }
        total = sum(parts.values())
        print(f"  batch {batch}: {total / 3600:.1f} h = " + " + ".join(f"{k} {v / 3600:.1f} h" for k, v in parts.items()))


if __name__ == "__main__":
    main()
