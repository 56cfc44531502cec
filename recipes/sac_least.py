"""SAC (and DroQ) + LEAST, a TorchRL SOTA-style recipe.

``python recipes/sac_least.py`` trains SAC with LEAST on HalfCheetah-v5 for 1M frames with the
paper's LEAST defaults; ``least.enabled=false`` is vanilla SAC from the same script and seed
stream; ``preset=droq`` gives DroQ (dropout + layer-norm critics, UTD 20); ``env.name=pointmaze-medium``
the paper's dead-end maze (γ = 0.95). The config is ``recipes/config/sac.yaml`` (with
``config/least/default.yaml``); the builders shared with the TD3 and REDQ recipes live in
:mod:`torchrl_least.training`. What LEAST adds to a plain TorchRL recipe is marked ``# LEAST:``.

SAC explores with its own stochastic policy and has no additive noise. LEAST's noise schedule is
applied as extra Gaussian noise on the sampled action with σ* = ``noise.sigma_min`` = 0: at β = 0
it adds ~0.007 σ̄ (Eq. noise's floor, σ̄ / (1 + e⁵)), and it grows towards σ̄ = 0.2 as LEAST keeps
cutting early. Without LEAST no β reaches the policy and the noise is exactly zero (vanilla SAC).
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
import tqdm
from omegaconf import DictConfig
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.objectives import SACLoss, SoftUpdate, group_optimizers

from torchrl_least.modules import TanhNormalSampler
from torchrl_least.training import (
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
    make_tanh_normal_actor,
    maybe_compile,
    next_multiple,
    replay_keys,
    seed_everything,
    set_num_threads,
    start_run,
    task_name,
)

ALGORITHM = "sac"
LOGGED_LOSSES = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


def make_loss_module(cfg: DictConfig, actor, critic, action_spec) -> tuple[SACLoss, SoftUpdate]:
    """TorchRL's SAC loss (two vmapped critics and their targets, learned α) and its target updater."""
    loss_module = SACLoss(
        actor_network=actor,
        qvalue_network=critic,
        num_qvalue_nets=2,
        loss_function=cfg.optim.loss_function,
        delay_actor=False,
        delay_qvalue=True,
        alpha_init=cfg.optim.alpha_init,
        action_spec=action_spec,  # target entropy −|A|
    )
    loss_module.make_value_estimator(gamma=cfg.optim.gamma)
    return loss_module, ForeachSoftUpdate(loss_module, eps=cfg.optim.target_update_polyak)


def make_update(loss, optimizer, target_updater: SoftUpdate):
    """One SAC update on a sampled batch: actor, critic and α losses, one optimiser step, the target update.

    ``loss`` is the ``SACLoss`` or its fused view (:func:`~torchrl_least.training.make_fused_loss`):
    both give the same losses.
    """

    def update(sampled: TensorDict) -> TensorDict:
        loss_td = loss(sampled)
        (loss_td["loss_actor"] + loss_td["loss_qvalue"] + loss_td["loss_alpha"]).backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        target_updater.step()
        return loss_td.select(*LOGGED_LOSSES, strict=False).detach()

    return update


@hydra.main(version_base=None, config_path="config", config_name="sac")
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

    # Agent, loss, optimisers (DroQ: dropout and layer norm in the critics).
    actor = make_tanh_normal_actor(cfg, obs_dim, action_spec, device)
    critic = make_critic(
        cfg, obs_dim, action_spec.shape[-1], device,
        dropout=cfg.network.critic_dropout, layer_norm=cfg.network.critic_layer_norm,
    )
    loss_module, target_updater = make_loss_module(cfg, actor, critic, action_spec)
    # One Adam over three parameter groups (it holds the moments: checkpoint it, not its parts).
    optimizer = group_optimizers(
        make_adam(loss_module.actor_network_params, cfg.optim.lr, cfg),
        make_adam(loss_module.qvalue_network_params, cfg.optim.lr, cfg),
        torch.optim.Adam([loss_module.log_alpha], lr=cfg.optim.alpha_lr),
    )

    # LEAST: the transform goes on the training env only; it judges each step with the loss' live critics.
    least = make_least(cfg, loss_module)
    if least is not None:
        train_env.append_transform(least)
    # LEAST: a shadow view judges each evaluation episode with the training rule and sets, never cutting it
    shadow = least.shadow_view() if least is not None else None
    # LEAST: extra Gaussian action noise, σ* = 0, raised with the stop rate β (zero without LEAST).
    noise = make_noise(cfg, action_spec, device)
    # The actor's random draw, without building its TanhNormal at every step (the same actions, bit for bit).
    policy = TensorDictSequential(TanhNormalSampler(actor), noise)
    replay_buffer = make_replay_buffer(cfg)
    stored_keys = replay_keys(loss_module)  # what the loss reads; the rest of a batch stays out of the replay

    # Checkpoints hold every stateful part; a resumed run restores them all (RNG states last).
    parts = {
        "loss_module": loss_module,  # actor, critics, their targets and log α
        "optimizer": optimizer,  # actor, critic and α parameter groups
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

    # The update step: TorchRL's SAC loss, evaluated through fused forwards when the networks allow.
    update = maybe_compile(make_update(make_fused_loss(cfg, loss_module), optimizer, target_updater), cfg)

    updates_per_batch = int(cfg.collector.frames_per_batch * cfg.optim.utd_ratio)
    batch_metrics, loss_meter, timer = BatchMetrics(least), LossMeter(), Throughput()
    # A resume continues the checkpoint's episodes and metric windows: the envs' simulator states, the
    # collector's carrier and the meters go in every checkpoint (gymnasium MuJoCo envs, one or serial).
    checkpointer.attach_runtime(
        RuntimeState(collector, train_env, eval_env, {"batch_metrics": batch_metrics, "losses": loss_meter}),
        parts,
    )
    next_eval = next_multiple(counters.frames, cfg.logger.eval_every)
    pbar = tqdm.tqdm(total=cfg.collector.total_frames, initial=counters.frames, desc=f"SAC {task_name(cfg.env)}")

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
                loss_meter.add(update(replay_buffer.sample()))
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
    check_override_keys(str(Path(__file__).parent / "config"), "sac")  # a misspelt key: one line naming the key meant
    main()
