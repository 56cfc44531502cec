"""What the shadow evaluation adds to a recipe's evaluation time.

Every recipe judges its evaluation episodes with a shadow view of the training LEAST
(``evaluate(..., shadow=least.shadow_view())``): after each episode, :meth:`LEAST.judge` runs the
value hook and the rule on the whole episode in one batched pass. This times, on the recipes' own
evaluation env and TD3 networks (256-256, untrained, deterministic actor), with an active LEAST
whose reflection sets are full (``max_episodes`` episodes of ``L = 1000`` steps):

1. ``plain``: ``evaluate`` without a shadow (a vanilla run's evaluation);
2. ``judge``: ``evaluate`` with the shadow view (what the recipes do);
3. ``per-step``: the same view appended to the env as a transform, deciding at every step (what a
   user who wants ``("least", "would_stop")`` online pays).

The three run alternately, ``--repeats`` times, and the median time of each is reported with its
ratio to ``plain``. HalfCheetah's episodes always run to the 1000-step limit, the case of a trained
agent; Hopper's untrained actor falls within a few dozen steps, the worst case for a fixed
per-episode cost.

Run: ``MUJOCO_GL=egl python benchmarks/shadow_eval.py [--repeats N] [--episodes N]``.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import hydra
import torch

from torchrl_least import LEAST, LEASTValueHook
from torchrl_least.training import make_critic, make_eval_env, resolve_config
from torchrl_least.training.evaluation import evaluate

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"


def build(task: str, max_episodes: int):
    """The TD3 recipe's eval env and actor for ``task``, and an active LEAST with full sets."""
    import sys

    sys.path.insert(0, str(CONFIG_DIR.parent))
    import td3_least  # the recipe's own builders

    overrides = [f"env.name={task}", "logger.backend=none"]
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        cfg = resolve_config(hydra.compose(config_name="td3", overrides=overrides), "td3", overrides=overrides)
    eval_env = make_eval_env(cfg)
    action_spec = eval_env.action_spec_unbatched
    obs_dim = eval_env.observation_spec["observation"].shape[-1]
    actor = td3_least.make_td3_actor(cfg, obs_dim, action_spec, torch.device("cpu"))
    critic = make_critic(cfg, obs_dim, action_spec.shape[-1], torch.device("cpu"))
    loss, _ = td3_least.make_loss_module(cfg, actor, critic, action_spec)
    least = LEAST(LEASTValueHook.from_loss(loss), max_episode_steps=cfg.env.max_episode_steps,
                  init_episodes=max_episodes // 2, max_episodes=max_episodes, entropy_gamma=None)
    generator = torch.Generator().manual_seed(0)
    q = torch.randn(max_episodes, cfg.env.max_episode_steps, generator=generator)
    least.reflection_set.push(q, q.abs() + 0.1, torch.full((max_episodes,), cfg.env.max_episode_steps))
    assert least.active
    return cfg, eval_env, actor, least


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["HalfCheetah-v5", "Hopper-v5"])
    parser.add_argument("--episodes", type=int, default=5, help="evaluation episodes per timing (the recipes' default)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--max-episodes", type=int, default=300, help="reflection-set capacity (2 × K = 150)")
    args = parser.parse_args()
    print(f"[shadow_eval] {platform.machine()} {platform.processor() or ''}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")
    print("| task | mean episode length | plain (s) | judge (s) | per-step view (s) | judge / plain | per-step / plain |")
    print("|---|---|---|---|---|---|---|")
    for task in args.tasks:
        cfg, eval_env, actor, least = build(task, args.max_episodes)
        view = least.shadow_view()
        online_env = make_eval_env(cfg)
        online_env.append_transform(least.shadow_view())
        timings = {"plain": [], "judge": [], "per-step": []}
        lengths = []
        for repeat in range(args.repeats):
            order = list(timings) if repeat % 2 == 0 else list(reversed(timings))
            for name in order:
                env = online_env if name == "per-step" else eval_env
                shadow = view if name == "judge" else None
                start = time.perf_counter()
                metrics = evaluate(env, actor, args.episodes, cfg.env.max_episode_steps, task, shadow=shadow)
                timings[name].append(time.perf_counter() - start)
                lengths.append(metrics["eval/episode_length"])
                if name != "plain":
                    assert "eval/would_cut_fraction" in metrics
        median = {name: statistics.median(values) for name, values in timings.items()}
        print(f"| {task} | {statistics.mean(lengths):.0f} | {median['plain']:.3f} | {median['judge']:.3f} | "
              f"{median['per-step']:.3f} | {median['judge'] / median['plain']:.3f} | "
              f"{median['per-step'] / median['plain']:.3f} |")
        eval_env.close()
        online_env.close()


if __name__ == "__main__":
    main()
