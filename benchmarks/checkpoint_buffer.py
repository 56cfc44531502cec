"""Size and time of a checkpoint that holds a full 1M-transition replay buffer (the recipes' default).

The state-based recipes save the replay buffer in every checkpoint, so that a resume is exact. This
measures what that costs at the paper's budget: a TD3 run on ``--env`` (Hopper-v5 by default) is
started for a few hundred frames to get the recipe's exact transition layout (every key the
collector and LEAST write), a replay buffer of ``--size`` transitions of that layout is filled
with random values, and a checkpoint of it is written (``Checkpointer.save``: ``torch.save``,
fsync, atomic rename) and loaded back (``Checkpointer.restore``), ``--repeats`` times.

Run: ``python benchmarks/checkpoint_buffer.py [--env Hopper-v5] [--size 1000000] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_least.training import (
    Checkpointer,
    Counters,
    find_checkpoint,
    load_checkpoint,
    make_replay_buffer,
)

ROOT = Path(__file__).resolve().parents[1]


def transition_layout(env_name: str, folder: Path) -> tuple[dict, dict]:
    """``({key: (shape, dtype)}, config)`` of one stored transition of a short TD3 run on ``env_name``."""
    command = [sys.executable, str(ROOT / "recipes" / "td3_least.py"), f"env.name={env_name}",
               "collector.total_frames=400", "collector.init_random_frames=200", "collector.frames_per_batch=200",
               "least.start_frames=200", "least.init_episodes=1", "network.hidden_sizes=[8]", "logger.eval_every=0",
               "logger.backend=none", "num_threads=1", f"logger.log_dir={folder}", f"hydra.run.dir={folder}"]
    subprocess.run(command, check=True, capture_output=True, env=dict(os.environ, MUJOCO_GL="egl"))
    state = load_checkpoint(find_checkpoint(folder))
    stored = state["replay_buffer"]["_storage"]["_storage"]
    layout = {key: (tuple(value.shape[1:]), value.dtype) for key, value in stored.items()}
    return layout, state["config"]


def random_transitions(layout: dict, count: int) -> TensorDict:
    data = {}
    for key, (shape, dtype) in layout.items():
        if dtype.is_floating_point:
            data[tuple(key.split("."))] = torch.randn(count, *shape, dtype=dtype)
        elif dtype == torch.bool:
            data[tuple(key.split("."))] = torch.rand(count, *shape) < 0.01
        else:
            data[tuple(key.split("."))] = torch.randint(0, 1000, (count, *shape), dtype=dtype)
    return TensorDict(data, [count])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--size", type=int, default=1_000_000, help="transitions in the buffer")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        layout, config = transition_layout(args.env, Path(tmp) / "layout")
        cfg = OmegaConf.create(config)
        cfg.replay_buffer.size = args.size
        buffer = make_replay_buffer(cfg)
        for start in range(0, args.size, 100_000):  # in chunks: one 1M random tensordict would double the peak memory
            buffer.extend(random_transitions(layout, min(100_000, args.size - start)))
        bytes_per_transition = sum(torch.empty(0, dtype=d).element_size() * max(1, int(torch.tensor(s).prod()))
                                   for s, d in layout.values())
        folder = Path(tmp) / "checkpoints"
        checkpointer = Checkpointer(folder, every=0, keep=1, save_buffer=True, config=config, algorithm="td3")
        saves, loads, sizes = [], [], []
        for repeat in range(args.repeats):
            start = time.perf_counter()
            path = checkpointer.save(Counters(frames=args.size + repeat), {}, buffer)
            saves.append(time.perf_counter() - start)
            sizes.append(path.stat().st_size)
            restored = make_replay_buffer(cfg)
            start = time.perf_counter()
            Checkpointer(folder, 0, 1, True, config, "td3").restore(path, {}, restored)
            loads.append(time.perf_counter() - start)
            assert len(restored) == args.size
        kept = sorted(p.name for p in folder.iterdir())
    print(f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, 1 thread")
    print(f"{args.env}: {len(layout)} stored keys, {bytes_per_transition} bytes per transition")
    print(f"checkpoint with a {args.size:,}-transition buffer: {statistics.median(sizes) / 2**20:,.0f} MiB; "
          f"save (write, fsync, rename) median {statistics.median(saves):.2f} s over {args.repeats} "
          f"(min {min(saves):.2f}), load median {statistics.median(loads):.2f} s; checkpoints kept: {kept}")


if __name__ == "__main__":
    main()
