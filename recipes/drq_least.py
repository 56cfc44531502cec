"""DrQ-v2 + LEAST on DeepMind Control from pixels, a TorchRL SOTA-style recipe.

``python recipes/drq_least.py env.name=walker-walk`` trains DrQ-v2 with LEAST for 1M frames;
``least.enabled=false`` is vanilla DrQ-v2 from the same script and seed stream. The config is
``recipes/config/drq.yaml`` (with ``config/least/default.yaml``); DrQ-v2's parts live in
:mod:`torchrl_least.drqv2`, the logging / checkpoint / metric helpers shared with the TD3, SAC and
REDQ recipes in :mod:`torchrl_least.training`. What LEAST adds to a plain TorchRL recipe is marked
``# LEAST:``.

Frames are env frames (agent steps × action repeat, DrQ-v2's unit): ``collector.total_frames=1000000``
is 500k actions and 250k updates.
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
import tqdm
from omegaconf import DictConfig

from torchrl_least.drqv2.builders import (
    evaluate,
    make_agent,
    make_collector,
    make_env,
    make_least,
    make_noise,
    make_policy,
    make_replay_buffer,
    make_stddev_schedule,
    steps,
)
from torchrl_least.drqv2.config import ALGORITHM, resolve_drq_config
from torchrl_least.drqv2.envs import setup_rendering
from torchrl_least.drqv2.hook import make_drqv2_value_hook
from torchrl_least.training import (
    BatchMetrics,
    LeastRunFiles,
    LossMeter,
    Throughput,
    TrainingEpisodeLog,
    begin_run,
    check_override_keys,
    configure_run,
    critic_fau,
    finish_run,
    log_metrics,
    make_replay_snapshot,
    next_multiple,
    seed_everything,
    start_run,
)


@hydra.main(version_base=None, config_path="config", config_name="drq")
def main(cfg: DictConfig) -> None:
    cfg = configure_run(cfg, ALGORITHM, resolve_drq_config)  # presets, resume and every check; a bad value exits
    if cfg is None:  # resume=auto on a finished run (a sweep started again): nothing to do
        return
    setup_rendering(cfg.env.gl_backend)  # MUJOCO_GL, before dm_control is imported; fails clearly without GL
    device = torch.device(cfg.device)
    if cfg.num_threads is not None:
        torch.set_num_threads(cfg.num_threads)
    seed_everything(cfg.seed)

    # Environments: training and evaluation, each built from scratch (the eval env never has LEAST).
    train_env = make_env(cfg, seed=cfg.seed)
    eval_env = make_env(cfg, seed=cfg.seed + 1)

    # Agent: encoder, actor, twin critics, the DrQ-v2 loss, its optimisers and target updater.
    agent = make_agent(cfg, train_env)
    action_spec = train_env.action_spec_unbatched.to(device)
    # LEAST: the transform goes on the training env only; it judges each step with the live encoder and critics.
    least = make_least(cfg, agent.loss)
    if least is not None:
        train_env.append_transform(least)
    # LEAST: a shadow view judges each evaluation episode with the training rule and sets, never cutting it
    shadow = least.shadow_view() if least is not None else None
    # LEAST: σ* = DrQ-v2's std schedule, raised with the stop rate β (σ = σ* without LEAST: vanilla DrQ-v2).
    noise = make_noise(cfg, action_spec)
    policy = make_policy(agent, noise)
    replay_buffer = make_replay_buffer(cfg)
    schedule = make_stddev_schedule(cfg)  # the std of the target and actor-loss actions, at the agent step

    # Checkpoints hold every stateful part; a resumed run restores them all (RNG states last).
    parts = {
        "loss_module": agent.loss,  # encoder, actor, critics and target critics
        "optimizer_critic": agent.optimizer_critic,
        "optimizer_actor": agent.optimizer_actor,
        "noise": noise,  # frames noised, the schedule's clock
        "least": least,  # LEAST: reflection sets, counters, β window
    }
    checkpointer, counters, logger = start_run(cfg, ALGORITHM, parts, replay_buffer)
    collector = make_collector(cfg, train_env, policy, frames_done=counters.frames)
    # LEAST: Q̂ and TD error of the last collected transitions, saved at logger.snapshot_frames (vanilla too)
    snapshots = make_replay_snapshot(cfg, least, agent.loss, counters.frames, make_hook=make_drqv2_value_hook)
    # LEAST: the cut-step histogram and the reflection set at LEAST's start, beside the logs
    least_files = LeastRunFiles(least, cfg.logger.log_dir)
    # Every finished training episode: its length (agent steps), return and whether LEAST cut it
    episode_log = TrainingEpisodeLog(cfg.logger.log_dir, counters.frames)

    seed_steps = steps(cfg, cfg.collector.init_random_frames)
    batch_metrics, loss_meter, timer = BatchMetrics(least), LossMeter(), Throughput()
    next_eval = next_multiple(counters.frames, cfg.logger.eval_every)
    pbar = tqdm.tqdm(total=cfg.collector.total_frames, initial=counters.frames, desc=f"DrQ-v2 {cfg.env.name}")

    begin_run(cfg, checkpointer)  # the run folder changes from here on: config.yaml, logs past the checkpoint
    for batch in collector:
        timer.mark("collect")
        random_actions = counters.frames < cfg.collector.init_random_frames
        frames = batch.numel() * cfg.env.action_repeat
        counters.frames += frames
        counters.batches += 1
        batch_metrics.update(batch, random_actions)  # LEAST: also the batch's cuts and thresholds
        snapshots.update(batch, counters.frames)
        least_files.update(counters.frames)
        episode_log.update(batch, counters.frames)
        replay_buffer.extend(batch)  # keeps the newest frame, action, reward and ends: never LEAST's diagnostics

        # One update every `update_every` agent steps once the seed frames are collected, as DrQ-v2.
        agent_step = steps(cfg, counters.frames)
        updates_due = max(agent_step - seed_steps, 0) // cfg.optim.update_every
        trained = updates_due > counters.updates
        if trained:
            stddev = schedule(agent_step)
            for _ in range(updates_due - counters.updates):
                sample = replay_buffer.sample().to(device, non_blocking=True)
                loss_meter.add(agent.update(sample, stddev))
                counters.updates += 1
        collector.update_policy_weights_()
        timer.mark("train")
        timer.count(frames, trained)
        pbar.update(frames)

        metrics = {}
        if counters.batches % cfg.logger.log_every == 0:
            metrics.update(batch_metrics.compute() | loss_meter.compute() | timer.compute())
            metrics["train/stddev"] = schedule(agent_step)
        if next_eval is not None and counters.frames >= next_eval:
            metrics.update(evaluate(eval_env, agent.eval_actor, cfg.logger.eval_episodes, cfg.env.max_episode_steps, shadow=shadow))
            metrics.update(critic_fau(agent.loss, replay_buffer))  # train/critic_fau: active units of Q1
            next_eval = next_multiple(counters.frames, cfg.logger.eval_every)
        log_metrics(logger, metrics, counters.frames, pbar)
        if checkpointer.due(counters.frames):
            checkpointer.save(counters, parts, replay_buffer)
        timer.mark(None)  # evaluation, logging and checkpoints are not throughput

    pbar.close()
    collector.shutdown()
    eval_env.close()
    summary = batch_metrics.compute() | loss_meter.compute() | timer.summary()
    if device.type == "cuda":
        summary["time/cuda_max_memory_gb"] = torch.cuda.max_memory_allocated(device) / 2**30
    least_files.update(counters.frames, final=True)
    finish_run(checkpointer, counters, parts, replay_buffer, logger, summary)


if __name__ == "__main__":
    check_override_keys(str(Path(__file__).parent / "config"), "drq")  # a misspelt key: one line naming the key meant
    main()
