"""``make_*`` builders of the DrQ-v2 recipe (``recipes/drq_least.py``) and of its device check.

Each takes the resolved config (:func:`~torchrl_least.drqv2.config.resolve_drq_config`). Frames in
the config are env frames; the collector, LEAST and the noise count agent steps, so the
conversions (``// env.action_repeat``) all happen here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.objectives import SoftUpdate

from torchrl_least import LEAST, LEAST_KEYS, AdaptiveGaussianNoise
from torchrl_least.drqv2.augmentation import RandomShiftsAug
from torchrl_least.drqv2.envs import make_dmc_env
from torchrl_least.drqv2.hook import make_drqv2_value_hook
from torchrl_least.drqv2.loss import DrQv2Loss
from torchrl_least.drqv2.networks import ACTION_KEY, PIXELS_KEY, make_drqv2_modules
from torchrl_least.drqv2.presets import dmc_task
from torchrl_least.drqv2.replay import FrameStackReplayBuffer
from torchrl_least.drqv2.schedules import LinearSchedule
from torchrl_least.training.builders import env_seed

__all__ = [
    "DrQv2Agent",
    "evaluate",
    "make_agent",
    "make_collector",
    "make_env",
    "make_least",
    "make_noise",
    "make_policy",
    "make_replay_buffer",
    "make_stddev_schedule",
    "steps",
]


def steps(cfg: DictConfig, frames: int) -> int:
    """Agent steps in ``frames`` env frames."""
    return frames // cfg.env.action_repeat


def make_env(cfg: DictConfig, seed: int | None = None) -> TransformedEnv:
    """The task of ``cfg.env`` from pixels (see :func:`~torchrl_least.drqv2.envs.make_dmc_env`); built fresh each call."""
    task = dmc_task(cfg.env.name)
    return make_dmc_env(
        task.domain,
        task.task,
        action_repeat=cfg.env.action_repeat,
        frame_stack=cfg.env.frame_stack,
        image_size=cfg.env.image_size,
        camera_id=cfg.env.camera_id,
        max_episode_steps=cfg.env.max_episode_steps,
        seed=seed,
    )


def make_stddev_schedule(cfg: DictConfig, offset: int = 0) -> LinearSchedule:
    """DrQ-v2's ``linear(init, final, duration)`` std, in agent steps (``offset``: see :class:`LinearSchedule`)."""
    return LinearSchedule(cfg.noise.stddev_init, cfg.noise.stddev_final, cfg.noise.stddev_duration, offset=offset)


@dataclass
class DrQv2Agent:
    """DrQ-v2's parts: the TensorDict modules, the loss (which owns them all), the optimisers and the target updater."""

    encoder: TensorDictModule
    actor: TensorDictModule
    critic: TensorDictModule
    loss: DrQv2Loss
    optimizer_critic: torch.optim.Adam  # encoder and critic: the critic loss trains both
    optimizer_actor: torch.optim.Adam
    target_updater: SoftUpdate

    @property
    def eval_actor(self) -> TensorDictSequential:
        """pixels → deterministic action (the actor's mean)."""
        return TensorDictSequential(self.encoder, self.actor)

    def update(self, batch, stddev: float) -> dict[str, torch.Tensor]:
        """One DrQ-v2 update, in its order: critic (and encoder) step, then actor step, then target update."""
        loss = self.loss
        loss.encode(batch)
        critic_loss, info = loss.critic_loss(batch, stddev)
        self.optimizer_critic.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.optimizer_critic.step()
        actor_loss = loss.actor_loss(batch, stddev)
        self.optimizer_actor.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.optimizer_actor.step()
        self.target_updater.step()
        return {"loss_critic": critic_loss.detach(), "loss_actor": actor_loss.detach(), **info}


def make_agent(cfg: DictConfig, env: EnvBase) -> DrQv2Agent:
    """Encoder, actor, twin critics (on ``cfg.device``), the DrQ-v2 loss, Adam and the soft target update."""
    device = torch.device(cfg.device)
    pixels_shape = env.observation_spec[PIXELS_KEY].shape
    action_dim = env.action_spec_unbatched.shape[-1]
    encoder, actor, critic = make_drqv2_modules(
        pixels_shape[-3],
        action_dim,
        image_size=cfg.env.image_size,
        feature_dim=cfg.network.feature_dim,
        hidden_dim=cfg.network.hidden_dim,
        device=device,
    )
    loss = DrQv2Loss(
        encoder, actor, critic,
        gamma=cfg.optim.gamma,
        stddev_clip=cfg.optim.stddev_clip,
        augmentation=RandomShiftsAug(cfg.network.aug_pad),
    )
    # Fused Adam: the same update as DrQ-v2's Adam in one kernel per step (several times faster on a CPU).
    adam = {"lr": cfg.optim.lr, "eps": cfg.optim.adam_eps, "fused": True}
    critic_params = [*encoder.parameters(), *loss.qvalue_network_params.values(True, True)]
    optimizer_critic = torch.optim.Adam(critic_params, **adam)
    optimizer_actor = torch.optim.Adam(list(loss.actor_network_params.values(True, True)), **adam)
    target_updater = SoftUpdate(loss, tau=cfg.optim.target_update_tau)
    return DrQv2Agent(encoder, actor, critic, loss, optimizer_critic, optimizer_actor, target_updater)


def make_least(cfg: DictConfig, loss: DrQv2Loss) -> LEAST | None:
    """The LEAST transform for the training env, fed by the loss' live networks; ``None`` when off.

    Config frames (``start_frames``, ``entropy_every``) are env frames; LEAST counts its env's
    steps, i.e. agent steps, so they are divided by the action repeat.
    """
    least = cfg.least
    if not least.enabled:
        return None
    return LEAST(
        make_drqv2_value_hook(loss),
        max_episode_steps=cfg.env.max_episode_steps,
        start_frames=steps(cfg, least.start_frames),
        init_episodes=least.init_episodes,
        max_episodes=least.max_episodes,
        omega_scale=least.omega_scale,
        statistic=least.statistic,
        use_td_weight=least.use_td_weight,
        clip=least.clip,
        omega_band=tuple(least.omega_band),
        entropy_gamma=least.entropy_gamma,
        entropy_every=max(1, steps(cfg, least.entropy_every)),
        resize_step=least.resize_step,
        entropy_baseline=least.entropy_baseline,
        entropy_bins=least.entropy_bins,
        noise_window=least.noise_window,
        early_step=least.early_step,
    )


def make_noise(cfg: DictConfig, action_spec) -> AdaptiveGaussianNoise:
    """Exploration: N(0, σ²) on the actor's mean, σ* = DrQ-v2's schedule, raised by LEAST's stop rate.

    Without LEAST no stop rate reaches the policy, so σ = σ*: DrQ-v2's own exploration
    (its truncated normal sampled without clip, clamped to the action box). The noise module
    counts the actions it noised, and the collector's random warm-up never calls it, so the
    schedule is offset by the warm-up steps to see DrQ-v2's global step.
    """
    warmup = steps(cfg, cfg.collector.init_random_frames)
    return AdaptiveGaussianNoise(
        action_spec,
        sigma_min=make_stddev_schedule(cfg, offset=warmup),
        sigma_max=cfg.noise.sigma_max,
        temperature=cfg.noise.temperature,
        offset=cfg.noise.offset,
    ).to(torch.device(cfg.device))


def make_policy(agent: DrQv2Agent, noise: AdaptiveGaussianNoise) -> TensorDictSequential:
    """pixels → encoding → mean action → noisy action; only the action and σ leave the policy.

    The encoding (39200 floats) is dropped so that it is not stored with every collected frame.
    """
    return TensorDictSequential(agent.encoder, agent.actor, noise, selected_out_keys=[ACTION_KEY, LEAST_KEYS.sigma])


def make_collector(cfg: DictConfig, env: EnvBase, policy, frames_done: int = 0) -> Collector:
    """The synchronous collector for the frames still to collect after ``frames_done`` (env frames).

    The env steps on the CPU; the policy runs on ``cfg.device``; batches stay on the CPU, where
    the replay buffer copies their newest frames.
    """
    remaining = cfg.collector.total_frames - frames_done
    # Seed before the collector's own first reset (see torchrl_least.training.make_collector).
    env.set_seed(env_seed(cfg.seed, frames_done))
    collector = Collector(
        env,
        policy,
        frames_per_batch=steps(cfg, cfg.collector.frames_per_batch),
        total_frames=max(steps(cfg, remaining), 1),
        init_random_frames=steps(cfg, max(cfg.collector.init_random_frames - frames_done, 0)),
        policy_device=torch.device(cfg.device),
        env_device=torch.device("cpu"),
        storing_device=torch.device("cpu"),
        reset_at_each_iter=False,
    )
    return collector


def make_replay_buffer(cfg: DictConfig) -> FrameStackReplayBuffer:
    """The uint8, one-frame-per-step replay buffer with n-step, frame-stacked sampling."""
    return FrameStackReplayBuffer(
        cfg.replay_buffer.size,
        frame_stack=cfg.env.frame_stack,
        n_step=cfg.replay_buffer.n_step,
        gamma=cfg.optim.gamma,
        batch_size=cfg.optim.batch_size,
        device=cfg.replay_buffer.device,
    )


@torch.no_grad()
def evaluate(env: EnvBase, actor, episodes: int, max_steps: int, shadow: LEAST | None = None) -> dict[str, float]:
    """Plays ``episodes`` full episodes with the deterministic actor; returns ``eval/...`` metrics.

    ``eval/episode_return`` is DMC's episode reward (summed over the repeated frames, up to 1000).
    With ``shadow``, a shadow view of the training LEAST, every episode is judged with the
    training rule (:meth:`~torchrl_least.LEAST.judge`) and the would-cut metrics of
    :func:`torchrl_least.training.evaluation.shadow_metrics` are added.
    """
    from torchrl_least.training.evaluation import first_would_stop_step, play_episode, shadow_metrics

    start = time.perf_counter()
    returns, lengths, first_would_stop = [], [], []
    for _ in range(episodes):
        rollout = play_episode(env, actor, max_steps, shadow)
        returns.append(float(rollout["next", "reward"].sum()))
        lengths.append(rollout.shape[-1])
        first = first_would_stop_step(rollout)
        if first is not None:
            first_would_stop.append(first)
    metrics = {
        "eval/episode_return": sum(returns) / len(returns),
        "eval/episode_length": sum(lengths) / len(lengths),
        "eval/time": time.perf_counter() - start,
    }
    if first_would_stop:
        metrics.update(shadow_metrics(returns, first_would_stop))
    return metrics
