"""One update step on one device: TorchRL's loss vs its fused view, and the recipe's frames/s.

The GPU check of the throughput issue (SAC by default), runnable on any device (``--device cpu``
works too, so the script is tested where no GPU is lent). Two parts:

1. the update step alone, with the recipe's own ``make_loss_module`` / ``make_update`` on
   HalfCheetah-sized inputs (17-d observations, 6-d actions, 256-256 networks, batch 256): ms per
   update through TorchRL's loss and through its fused view, median of ``--repeats`` timed blocks
   (TD3: critic updates, the actor and targets every second one, as the recipe). For TD3 the
   ``plain`` variants add a hand-written PyTorch update of the same shapes and schedule (plain
   tensors, no tensordict: the floor an eager update can reach) and the same under
   ``torch.compile``, which is what a compile-friendly fused update would give;
2. the recipe end to end on HalfCheetah-v5 at UTD 1 (LEAST off), its ``time/training_fps``;
   skipped with ``--update-only``;
3. short TD3+LEAST and SAC+LEAST trainings on ``--device`` with the env stepping on the CPU
   (LEAST active after the warm-up, so its value hook moves every transition to the critic's
   device and back): each must finish with LEAST active; skipped with ``--update-only``.

    python benchmarks/update_device_check.py --device cuda
    python benchmarks/update_device_check.py --device cpu --update-only --algorithm td3
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def _recipe(algorithm: str):
    spec = importlib.util.spec_from_file_location(f"{algorithm}_recipe", ROOT / "recipes" / f"{algorithm}_least.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


VARIANTS = ("TorchRL", "fused", "fused+compile", "fused bf16", "plain", "plain+compile")
PLAIN_VARIANTS = ("plain", "plain+compile")


def plain_td3_update(cfg, obs_dim: int, action_dim: int, device: torch.device, compile_losses: bool = False):
    """A hand-written PyTorch TD3 update at the recipe's settings: ``update(batch) -> {"loss_qvalue": ...}``.

    The same arithmetic as the recipe's fused TD3 update (twin 256-256 ReLU critics as one
    ``baddbmm`` per layer, a tanh actor, target smoothing noise, clipped double-Q, the critic's
    squared error summed over the critics, the actor's loss on the first critic, fused Adam, the actor and the targets every
    ``policy_update_delay`` updates, foreach target lerp) on plain tensors: no tensordict, no
    TorchRL loss. With ``compile_losses`` both losses run under ``torch.compile``. A timing
    reference, not a training path: it is not checked against the recipe's numbers.
    """
    hidden = list(cfg.network.hidden_sizes)
    generator = torch.Generator().manual_seed(0)

    def layers(num_nets, sizes):
        params = []
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bound = fan_in ** -0.5
            weight = (torch.rand(num_nets, fan_out, fan_in, generator=generator) * 2 - 1) * bound
            params += [weight.to(device).requires_grad_(), torch.zeros(num_nets, fan_out, device=device, requires_grad=True)]
        return params

    critic = layers(2, [obs_dim + action_dim, *hidden, 1])
    actor = layers(1, [obs_dim, *hidden, action_dim])
    target_critic = [p.detach().clone() for p in critic]
    target_actor = [p.detach().clone() for p in actor]
    gamma, tau = cfg.optim.gamma, 1.0 - cfg.optim.target_update_polyak  # lerp weight of the online net
    noise, noise_clip = cfg.optim.policy_noise, cfg.optim.noise_clip

    def mlp(x, params, num_nets):
        x = x.expand(num_nets, *x.shape[-2:]) if x.dim() == 2 else x
        for i in range(0, len(params), 2):
            x = torch.baddbmm(params[i + 1].unsqueeze(1), x, params[i].transpose(-1, -2))
            if i + 2 < len(params):
                x = x.relu()
        return x

    def critic_loss(obs, action, next_obs, reward, terminated, critic, target_critic, target_actor):
        with torch.no_grad():
            smoothing = (torch.randn_like(action) * noise).clamp(-noise_clip, noise_clip)
            next_action = (mlp(next_obs, target_actor, 1)[0].tanh() + smoothing).clamp(-1.0, 1.0)
            next_value = mlp(torch.cat([next_obs, next_action], -1), target_critic, 2).amin(0)
            target = reward + gamma * (~terminated) * next_value
        q = mlp(torch.cat([obs, action], -1), critic, 2)
        return (q - target).pow(2).mean((1, 2)).sum()

    def actor_loss(obs, actor, first_critic):
        action = mlp(obs, actor, 1)[0].tanh()
        return -mlp(torch.cat([obs, action], -1), first_critic, 1)[0].mean()

    if compile_losses:
        critic_loss, actor_loss = torch.compile(critic_loss), torch.compile(actor_loss)
    adam = dict(lr=cfg.optim.lr, eps=cfg.optim.adam_eps, fused=True)
    critic_optim, actor_optim = torch.optim.Adam(critic, **adam), torch.optim.Adam(actor, **adam)
    counter = itertools.count(1)

    def update(batch):
        obs, action = batch["observation"], batch["action"]
        next_obs, reward, terminated = batch["next", "observation"], batch["next", "reward"], batch["next", "terminated"]
        loss = critic_loss(obs, action, next_obs, reward, terminated, critic, target_critic, target_actor)
        critic_optim.zero_grad(set_to_none=True)
        loss.backward()
        critic_optim.step()
        if next(counter) % cfg.optim.policy_update_delay == 0:
            policy_loss = actor_loss(obs, actor, [p.detach()[:1] for p in critic])
            actor_optim.zero_grad(set_to_none=True)
            policy_loss.backward()
            actor_optim.step()
            with torch.no_grad():
                torch._foreach_lerp_(target_critic, [p.detach() for p in critic], tau)
                torch._foreach_lerp_(target_actor, [p.detach() for p in actor], tau)
        return {"loss_qvalue": loss.detach()}

    return update


def _recipe_update(recipe, cfg, name: str, algorithm: str, obs_dim: int, action_dim: int, spec, dev):
    """The recipe's update step for variant ``name``: ``update(batch) -> loss tensordict``."""
    from torchrl.objectives import group_optimizers

    from torchrl_least.training import Bf16Loss, make_adam, make_critic, make_tanh_normal_actor
    from torchrl_least.training.fused_losses import fuse_loss

    if algorithm == "td3":
        actor = recipe.make_td3_actor(cfg, obs_dim, spec, dev)
    else:
        actor = make_tanh_normal_actor(cfg, obs_dim, spec, dev)
    loss_module, target_updater = recipe.make_loss_module(cfg, actor, make_critic(cfg, obs_dim, action_dim, dev), spec)
    loss = loss_module if name == "TorchRL" else fuse_loss(loss_module)
    if name == "fused bf16":
        loss = Bf16Loss(loss, dev.type)
    if algorithm == "td3":
        step = recipe.make_update(
            loss, make_adam(loss_module.qvalue_network_params, cfg.optim.lr, cfg),
            make_adam(loss_module.actor_network_params, cfg.optim.lr, cfg), target_updater,
        )
        counter = itertools.count(1)  # the recipe's update counter: actor on every second update
        if name == "fused+compile":
            step = torch.compile(step)

        def update(sampled, step=step, counter=counter):
            return step(sampled, next(counter) % cfg.optim.policy_update_delay == 0)
    else:
        optimizer = group_optimizers(
            make_adam(loss_module.actor_network_params, cfg.optim.lr, cfg),
            make_adam(loss_module.qvalue_network_params, cfg.optim.lr, cfg),
            torch.optim.Adam([loss_module.log_alpha], lr=cfg.optim.alpha_lr),
        )
        update = recipe.make_update(loss, optimizer, target_updater)
        if name == "fused+compile":
            update = torch.compile(update)
    return update


def make_updates(algorithm: str, device: str, batch_size: int = 256,
                 variants: tuple[str, ...] = ("TorchRL", "fused")) -> tuple[dict, object]:
    """``({variant: update function}, batch)``: fresh networks per variant, one HalfCheetah-sized batch.

    ``"TorchRL"``: TorchRL's loss; ``"fused"``: its fused view (the recipes' default);
    ``"fused+compile"``: the fused update step under ``torch.compile`` (default mode; the
    warm-up updates pay the compilation); ``"fused bf16"``: the fused view with
    ``optim.precision=bf16`` (:class:`~torchrl_least.training.Bf16Loss`); ``"plain"`` and
    ``"plain+compile"`` (TD3 only): :func:`plain_td3_update`, eager and compiled.
    """
    if algorithm != "td3" and set(variants) & set(PLAIN_VARIANTS):
        raise ValueError(f"the plain variants {PLAIN_VARIANTS} exist for td3 only, got algorithm={algorithm!r}")
    import hydra
    from tensordict import TensorDict
    from torchrl.data import Bounded

    from torchrl_least.training import (
        resolve_config,
    )

    recipe = _recipe(algorithm)
    with hydra.initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        cfg = hydra.compose(algorithm, overrides=[f"device={device}", "logger.backend=none"])
    cfg = resolve_config(cfg, algorithm, overrides=[])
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
    updates = {}
    for name in variants:
        if name in PLAIN_VARIANTS:
            updates[name] = plain_td3_update(cfg, obs_dim, action_dim, dev, compile_losses=name == "plain+compile")
        else:
            updates[name] = _recipe_update(recipe, cfg, name, algorithm, obs_dim, action_dim, spec, dev)
    return updates, batch


def time_updates(algorithm: str, device: str, updates: int, repeats: int, batch_size: int = 256,
                 variants: tuple[str, ...] = ("TorchRL", "fused")) -> dict[str, float]:
    """Median ms per update for each of ``variants`` (see :func:`make_updates`)."""
    dev = torch.device(device)
    functions, batch = make_updates(algorithm, device, batch_size, variants)
    results = {}
    for name, update in functions.items():
        warmup_start = time.perf_counter()
        for _ in range(10):
            update(batch)
        if name.endswith("+compile"):
            print(f"  {name}: 10 warm-up updates (compilation included) took {time.perf_counter() - warmup_start:.1f} s",
                  flush=True)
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


MATMUL_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def matmul_ms(update, batch, updates: int = 50) -> float:
    """ms per update spent in matrix products (CPU self time under ``torch.profiler``).

    The part of an update that no Python, fusion or compilation removes at fp32: the same
    shapes go through the same BLAS whichever form the networks take. The profiler adds a
    constant per op, which the products (100 µs and more each at batch 256) barely feel.
    """
    from torch.profiler import ProfilerActivity, profile

    for _ in range(10):
        update(batch)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(updates):
            update(batch)
    return sum(event.self_cpu_time_total for event in prof.key_averages() if event.key in MATMUL_OPS) / updates / 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithm", default="sac", choices=["td3", "sac", "redq"])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--updates", type=int, default=200, help="updates per timed block")
    parser.add_argument("--repeats", type=int, default=5, help="timed blocks (median)")
    parser.add_argument("--update-only", action="store_true", help="skip the end-to-end recipe run")
    parser.add_argument("--train-frames", type=int, default=3000)
    parser.add_argument("--variants", nargs="+", default=["TorchRL", "fused"], choices=VARIANTS,
                        help="update paths to time (quote the ones with spaces)")
    parser.add_argument("--matmul-share", action="store_true",
                        help="also profile each variant: ms per update in matrix products (CPU)")
    args = parser.parse_args()
    if args.updates < 1 or args.repeats < 1:
        parser.error("--updates and --repeats must be >= 1")
    name = torch.cuda.get_device_name(args.device) if args.device.startswith("cuda") else "CPU"
    print(f"device {args.device} ({name}), torch {torch.__version__}, threads {torch.get_num_threads()}")
    timings = time_updates(args.algorithm, args.device, args.updates, args.repeats, variants=tuple(args.variants))
    for label, ms in timings.items():
        print(f"{args.algorithm.upper()} update at batch 256, {label:13s}: {ms:7.2f} ms  ({1e3 / ms:6.0f} updates/s)")
    if args.matmul_share:
        functions, batch = make_updates(args.algorithm, args.device, variants=tuple(args.variants))
        for label, update in functions.items():
            products = matmul_ms(update, batch)
            print(f"{args.algorithm.upper()} update, {label:13s}: matrix products {products:5.2f} ms per update, "
                  f"{products / timings[label]:.0%} of the timed {timings[label]:.2f} ms")
    if args.update_only:
        return
    import tempfile

    from throughput import _recipe_fps, _spawn, _wait, recipe_command

    bench_args = argparse.Namespace(env="HalfCheetah-v5", warmup_frames=1000, train_frames=args.train_frames,
                                    frames_per_batch=200)
    with tempfile.TemporaryDirectory(prefix="update_device_") as tmp:
        log_dir = Path(tmp) / args.algorithm
        command = recipe_command(args.algorithm, False, bench_args, log_dir) + [f"device={args.device}"]
        _, peak = _wait(_spawn(command, Path(tmp), None), f"{args.algorithm} recipe")
        print(f"recipes/{args.algorithm}_least.py on {args.device}, UTD 1, LEAST off: "
              f"{_recipe_fps(log_dir, args.algorithm):.1f} "
              f"training frames/s (peak RSS {peak:.0f} MiB)")
        for algorithm in ("td3", "sac"):  # LEAST on: the hook on the device, the env on the CPU
            log_dir = Path(tmp) / f"{algorithm}_least"
            command = recipe_command(algorithm, True, bench_args, log_dir) + [f"device={args.device}"]
            _wait(_spawn(command, Path(tmp), None), f"{algorithm}+LEAST recipe")
            active = _last_logged(log_dir, "least/active")
            print(f"recipes/{algorithm}_least.py on {args.device}, LEAST on (env on the CPU): "
                  f"{_recipe_fps(log_dir, algorithm):.1f} training frames/s, least/active {active:.0f}, "
                  f"cuts {_last_logged(log_dir, 'least/num_cuts'):.0f}")
            if active != 1.0:
                raise SystemExit(f"{algorithm}+LEAST on {args.device}: LEAST never became active")


def _last_logged(log_dir: Path, name: str) -> float:
    """The last value of a scalar a recipe logged under ``log_dir`` (CSV logger)."""
    import csv

    (path,) = log_dir.glob(f"*/scalars/{name}.csv")
    with open(path) as file:
        return float(list(csv.reader(file))[-1][1])


if __name__ == "__main__":
    main()
