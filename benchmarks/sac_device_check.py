"""SAC on one device: the update alone at batch 256 (fused and TorchRL's loss) and the recipe's frames/s.

The GPU check of the throughput issue, runnable on any device (``--device cpu`` works too, so the
script is tested where no GPU is lent). Two parts:

1. the update step alone, with the recipe's own ``make_loss_module`` / ``make_update`` on
   HalfCheetah-sized inputs (17-d observations, 6-d actions, 256-256 networks): ms per update
   through TorchRL's ``SACLoss`` and through its fused view, median of ``--repeats`` timed blocks;
2. ``recipes/sac_least.py`` end to end on HalfCheetah-v5 at UTD 1 (LEAST off), its
   ``time/training_fps``; skipped with ``--update-only``.

    python benchmarks/sac_device_check.py --device cuda
    python benchmarks/sac_device_check.py --device cpu --update-only --updates 50
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def _recipe():
    spec = importlib.util.spec_from_file_location("sac_recipe", ROOT / "recipes" / "sac_least.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def time_updates(device: str, updates: int, repeats: int, batch_size: int = 256) -> dict[str, float]:
    """Median ms per SAC update through TorchRL's loss and through the fused view."""
    import hydra
    from tensordict import TensorDict
    from torchrl.data import Bounded
    from torchrl.objectives import group_optimizers

    from torchrl_least.training import make_adam, make_critic, make_tanh_normal_actor, resolve_config
    from torchrl_least.training.fused_losses import fuse_loss

    recipe = _recipe()
    with hydra.initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        cfg = hydra.compose("sac", overrides=[f"device={device}", "logger.backend=none"])
    cfg = resolve_config(cfg, "sac", overrides=[])
    dev = torch.device(device)
    obs_dim, action_dim = 17, 6
    spec = Bounded(-torch.ones(action_dim), torch.ones(action_dim), (action_dim,), device=dev)
    batch = TensorDict({
        "observation": torch.randn(batch_size, obs_dim),
        "action": torch.rand(batch_size, action_dim) * 2 - 1,
        "next": {"observation": torch.randn(batch_size, obs_dim), "reward": torch.randn(batch_size, 1),
                 "done": torch.zeros(batch_size, 1, dtype=torch.bool),
                 "terminated": torch.zeros(batch_size, 1, dtype=torch.bool)},
    }, [batch_size]).to(dev)
    results = {}
    for name in ("TorchRL SACLoss", "fused"):
        actor = make_tanh_normal_actor(cfg, obs_dim, spec, dev)
        loss_module, target_updater = recipe.make_loss_module(cfg, actor, make_critic(cfg, obs_dim, action_dim, dev), spec)
        optimizer = group_optimizers(
            make_adam(loss_module.actor_network_params, cfg.optim.lr, cfg),
            make_adam(loss_module.qvalue_network_params, cfg.optim.lr, cfg),
            torch.optim.Adam([loss_module.log_alpha], lr=cfg.optim.alpha_lr),
        )
        loss = fuse_loss(loss_module) if name == "fused" else loss_module
        update = recipe.make_update(loss, optimizer, target_updater)
        for _ in range(10):
            update(batch)
        blocks = []
        for _ in range(repeats):
            if dev.type == "cuda":
                torch.cuda.synchronize()
            start = time.perf_counter()
            for _ in range(updates):
                out = update(batch)
            float(out["loss_qvalue"])  # waits for the device
            blocks.append((time.perf_counter() - start) / updates * 1e3)
        results[name] = statistics.median(blocks)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--updates", type=int, default=200, help="updates per timed block")
    parser.add_argument("--repeats", type=int, default=5, help="timed blocks (median)")
    parser.add_argument("--update-only", action="store_true", help="skip the end-to-end recipe run")
    parser.add_argument("--train-frames", type=int, default=3000)
    args = parser.parse_args()
    if args.updates < 1 or args.repeats < 1:
        parser.error("--updates and --repeats must be >= 1")
    name = torch.cuda.get_device_name(args.device) if args.device.startswith("cuda") else "CPU"
    print(f"device {args.device} ({name}), torch {torch.__version__}, threads {torch.get_num_threads()}")
    for label, ms in time_updates(args.device, args.updates, args.repeats).items():
        print(f"SAC update at batch 256, {label:16s}: {ms:7.2f} ms  ({1e3 / ms:6.0f} updates/s)")
    if args.update_only:
        return
    import tempfile

    from throughput import _recipe_fps, _spawn, _wait, recipe_command

    bench_args = argparse.Namespace(env="HalfCheetah-v5", warmup_frames=1000, train_frames=args.train_frames,
                                    frames_per_batch=200)
    with tempfile.TemporaryDirectory(prefix="sac_device_") as tmp:
        log_dir = Path(tmp) / "sac"
        command = recipe_command("sac", False, bench_args, log_dir) + [f"device={args.device}"]
        _, peak = _wait(_spawn(command, Path(tmp), None), "sac recipe")
        print(f"recipes/sac_least.py on {args.device}, UTD 1, LEAST off: {_recipe_fps(log_dir, 'sac'):.1f} "
              f"training frames/s (peak RSS {peak:.0f} MiB)")


if __name__ == "__main__":
    main()
