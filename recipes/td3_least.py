"""TD3 + LEAST, a TorchRL SOTA-style recipe.

``python recipes/td3_least.py`` trains TD3 with LEAST on HalfCheetah-v5 for 1M frames;
``least.enabled=false`` is vanilla TD3 from the same script and seed stream. The config is
``recipes/config/td3.yaml`` (with ``config/least/default.yaml``); the builders shared with the SAC
and REDQ recipes live in :mod:`torchrl_least.training`. What LEAST adds to a plain TorchRL recipe
is marked ``# LEAST:``.
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
import tqdm
from omegaconf import DictConfig
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.modules import MLP, TanhModule
from torchrl.objectives import SoftUpdate, TD3Loss

from torchrl_least.training import (
    ACTIVATIONS,
    OBSERVATION_KEY,
    BatchMetrics,
    ForeachSoftUpdate,
    LeastRunFiles,
    LossMeter,
    RuntimeState,
    Throughput,
    TrainingEpisodeLog,
    begin_run,
    check_override_keys,
    configure_run,
    critic_fau,
    evaluate,
    finish_run,
    log_metrics,
    make_adam,
    make_collector,
    make_critic,
    make_env,
    make_eval_env,
    make_fused_loss,
    make_least,
    make_noise,
    make_replay_buffer,
    make_replay_snapshot,
    maybe_compile,
    next_multiple,
    replay_keys,
    seed_everything,
    set_num_threads,
    start_run,
    task_name,
)

ALGORITHM = "td3"


def make_td3_actor(cfg: DictConfig, obs_dim: int, action_spec, device: torch.device) -> TensorDictSequential:
    """The deterministic actor: an MLP squashed into the action box by ``TanhModule``."""
    net = MLP(
        in_features=obs_dim,
        out_features=action_spec.shape[-1],
        num_cells=list(cfg.network.hidden_sizes),
        activation_class=ACTIVATIONS[cfg.network.activation],
        device=device,
    )
    return TensorDictSequential(
        TensorDictModule(net, in_keys=[OBSERVATION_KEY], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
    )


def make_loss_module(cfg: DictConfig, actor, critic, action_spec) -> tuple[TD3Loss, SoftUpdate]:
    """TorchRL's TD3 loss (two vmapped critics, target actor and critics) and its target updater."""
    loss_module = TD3Loss(
        actor_network=actor,
        qvalue_network=critic,
        num_qvalue_nets=2,
        loss_function=cfg.optim.loss_function,
        delay_actor=True,
        delay_qvalue=True,
        action_spec=action_spec,
        policy_noise=cfg.optim.policy_noise,
        noise_clip=cfg.optim.noise_clip,
    )
    loss_module.make_value_estimator(gamma=cfg.optim.gamma)
    return loss_module, ForeachSoftUpdate(loss_module, eps=cfg.optim.target_update_polyak)


def make_update(loss, optimizer_critic, optimizer_actor, target_updater: SoftUpdate):
    """One TD3 update on a sampled batch: the critic step, then (when asked) the actor and target step.

    ``loss`` is the ``TD3Loss`` or its fused view (:func:`~torchrl_least.training.make_fused_loss`):
    both give the same losses.
    """

    def update(sampled: TensorDict, update_actor: bool) -> TensorDict:
        q_loss, *_ = loss.value_loss(sampled)
        optimizer_critic.zero_grad(set_to_none=True)
        q_loss.backward()
        optimizer_critic.step()
        losses = TensorDict(loss_qvalue=q_loss.detach())
        if update_actor:  # delayed policy and target updates
            actor_loss, *_ = loss.actor_loss(sampled)
            optimizer_actor.zero_grad(set_to_none=True)
            actor_loss.backward()
            optimizer_actor.step()
            target_updater.step()
            losses["loss_actor"] = actor_loss.detach()
        return losses

    return update


@hydra.main(version_base=None, config_path="config", config_name="td3")
def main(cfg: DictConfig) -> None:
    cfg = configure_run(cfg, ALGORITHM)  # presets, resume and every check; a bad value exits with its message
    if cfg is None:  # resume=auto on a finished run (a sweep started again): nothing to do
        return
    device = torch.device(cfg.device)
    set_num_threads(cfg.num_threads)
    seed_everything(cfg.seed)

    # Environments: training (batched) and evaluation, each built from scratch.
    train_env = make_env(cfg, cfg.collector.num_envs, cfg.collector.env_backend)
    eval_env = make_eval_env(cfg)
    action_spec = train_env.action_spec_unbatched.to(device)
    obs_dim = train_env.observation_spec[OBSERVATION_KEY].shape[-1]

    # Agent, loss, optimisers.
    actor = make_td3_actor(cfg, obs_dim, action_spec, device)
    critic = make_critic(cfg, obs_dim, action_spec.shape[-1], device)
    loss_module, target_updater = make_loss_module(cfg, actor, critic, action_spec)
    optimizer_actor = make_adam(loss_module.actor_network_params, cfg.optim.actor_lr, cfg)
    optimizer_critic = make_adam(loss_module.qvalue_network_params, cfg.optim.critic_lr, cfg)

    # LEAST: the transform goes on the training env only; it judges each step with the loss' live critics.
    least = make_least(cfg, loss_module)
    if least is not None:
        train_env.append_transform(least)
    # LEAST: a shadow view judges each evaluation episode with the training rule and sets, never cutting it
    shadow = least.shadow_view() if least is not None else None
    # LEAST: Gaussian exploration whose σ rises with the stop rate β (σ = σ* = 0.1 without LEAST: vanilla TD3).
    noise = make_noise(cfg, action_spec, device)
    policy = TensorDictSequential(actor, noise)
    replay_buffer = make_replay_buffer(cfg)
    stored_keys = replay_keys(loss_module)  # what the loss reads; the rest of a batch stays out of the replay

    # Checkpoints hold every stateful part; a resumed run restores them all (RNG states last).
    parts = {
        "loss_module": loss_module,  # actor, critics and their targets
        "optimizer_actor": optimizer_actor,
        "optimizer_critic": optimizer_critic,
        "noise": noise,
        "least": least,  # LEAST: reflection sets, counters, β window
    }
    checkpointer, counters, logger = start_run(cfg, ALGORITHM, parts, replay_buffer)
    collector = make_collector(cfg, train_env, policy, frames_done=counters.frames)
    # LEAST: Q̂ and TD error of the last collected transitions, saved at logger.snapshot_frames (vanilla too)
    snapshots = make_replay_snapshot(cfg, least, loss_module, counters.frames)
    # LEAST: the cut-step histogram and the reflection set at LEAST's start, beside the logs
    least_files = LeastRunFiles(least, cfg.logger.log_dir)
    # Every finished training episode: its length, return, end position (mazes) and whether LEAST cut it
    episode_log = TrainingEpisodeLog(cfg.logger.log_dir, counters.frames)

    # The update step: TorchRL's TD3 loss, evaluated through fused forwards when the networks allow.
    update = maybe_compile(
        make_update(make_fused_loss(cfg, loss_module), optimizer_critic, optimizer_actor, target_updater), cfg
    )

    updates_per_batch = int(cfg.collector.frames_per_batch * cfg.optim.utd_ratio)
    batch_metrics, loss_meter, timer = BatchMetrics(least), LossMeter(), Throughput()
    # A resume continues the checkpoint's episodes and metric windows: the envs' simulator states, the
    # collector's carrier and the meters go in every checkpoint (gymnasium MuJoCo envs, one or serial).
    checkpointer.attach_runtime(
        RuntimeState(collector, train_env, eval_env, {"batch_metrics": batch_metrics, "losses": loss_meter}),
        parts,
    )
    next_eval = next_multiple(counters.frames, cfg.logger.eval_every)
    pbar = tqdm.tqdm(total=cfg.collector.total_frames, initial=counters.frames, desc=f"TD3 {task_name(cfg.env)}")

    begin_run(cfg, checkpointer)  # the run folder changes from here on: config.yaml, logs past the checkpoint
    for batch in collector:
        timer.mark("collect")
        random_actions = counters.frames < cfg.collector.init_random_frames
        counters.frames += batch.numel()
        counters.batches += 1
        batch_metrics.update(batch, random_actions)  # LEAST: also the batch's cuts and thresholds
        snapshots.update(batch, counters.frames)
        least_files.update(counters.frames)
        episode_log.update(batch, counters.frames)
        replay_buffer.extend(batch.reshape(-1).select(*stored_keys, strict=False))

        trained = counters.frames >= cfg.collector.init_random_frames
        if trained:
            for _ in range(updates_per_batch):
                counters.updates += 1
                loss_meter.add(update(replay_buffer.sample(), counters.updates % cfg.optim.policy_update_delay == 0))
        collector.update_policy_weights_()
        timer.mark("train")
        timer.count(batch.numel(), training_phase=trained and not random_actions)
        pbar.update(batch.numel())

        metrics = {}
        if counters.batches % cfg.logger.log_every == 0:
            metrics.update(batch_metrics.compute() | loss_meter.compute() | timer.compute())
        if next_eval is not None and counters.frames >= next_eval:
            metrics.update(evaluate(eval_env, actor, cfg.logger.eval_episodes, cfg.env.max_episode_steps, cfg.env.name,
                                    log_dir=cfg.logger.log_dir, frames=counters.frames, shadow=shadow))  # mazes: final (x, y)
            metrics.update(critic_fau(loss_module, replay_buffer))  # train/critic_fau: the first critic's active units
            next_eval = next_multiple(counters.frames, cfg.logger.eval_every)
        log_metrics(logger, metrics, counters.frames, pbar)
        if checkpointer.due(counters.frames):
            checkpointer.save(counters, parts, replay_buffer)
        timer.mark(None)  # evaluation, logging and checkpoints are not throughput

    pbar.close()
    least_files.update(counters.frames, final=True)
    # The final checkpoint before the shutdown: it saves the envs' state (a longer budget resumes them).
    finish_run(checkpointer, counters, parts, replay_buffer, logger,
               lambda: batch_metrics.compute() | loss_meter.compute() | timer.summary())
    collector.shutdown()
    eval_env.close()


if __name__ == "__main__":
    check_override_keys(str(Path(__file__).parent / "config"), "td3")  # a misspelt key: one line naming the key meant
    main()
