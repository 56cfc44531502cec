"""Resolve and check the DrQ-v2 recipe's config (``recipes/config/drq.yaml``) before anything is built.

Same contract as :func:`torchrl_least.training.resolve_config` for the state-based recipes: a
resume is checked against the checkpoint's run first (:mod:`torchrl_least.training.resume`), then
the saved config is taken and only the keys given on the command line are applied;
otherwise the ``null`` task-dependent keys are filled from :data:`~torchrl_least.drqv2.presets.DMC_TASKS`;
then every value is checked, and a ``ValueError`` names the first bad key.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from omegaconf import DictConfig, OmegaConf

from torchrl_least.drqv2.presets import LEAST_DMC, dmc_task
from torchrl_least.training.config import (  # the same resolution and checks, so errors read alike in every recipe
    command_line_overrides,
    overridden_keys,
)
from torchrl_least.training.resume import resolve_run
from torchrl_least.training.run_folder import experiment_name, run_folder
from torchrl_least.training.validation import (
    _choice,
    _device,
    _int,
    _number,
    validate_logging,
    validate_stop_rule,
    validate_switches,
)

__all__ = ["ALGORITHM", "resolve_drq_config", "validate_drq_config"]

ALGORITHM = "drqv2"
"""The name checkpoints of this recipe are saved under."""

_GL_BACKENDS = ("egl", "osmesa", "glfw")


def resolve_drq_config(cfg: DictConfig, overrides: Sequence[str] | None = None) -> DictConfig:
    """The run's final config: resumed or preset-filled, checked.

    Args:
        cfg: the config Hydra composed (left untouched).
        overrides: the command-line overrides; ``None`` reads them from the running Hydra app.
    """
    explicit = overridden_keys(command_line_overrides() if overrides is None else overrides)
    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))

    def resolve_fresh(fresh: DictConfig) -> DictConfig:
        _fill_task_defaults(fresh)
        validate_drq_config(fresh)
        return fresh

    # the resumed config is completed as a fresh one is: the task's defaults filled, then checked
    return resolve_run(cfg, ALGORITHM, explicit, resolve_fresh, resolve_fresh)


def _fill_task_defaults(cfg: DictConfig) -> None:
    task = dmc_task(cfg.env.name)
    fills = {
        "env.camera_id": task.camera_id,
        "replay_buffer.size": task.replay_buffer_size,
        "replay_buffer.n_step": task.n_step,
        "optim.lr": task.lr,
        "optim.batch_size": task.batch_size,
        "network.feature_dim": task.feature_dim,
        "noise.stddev_duration": task.stddev_duration,
    }
    if isinstance(cfg.env.action_repeat, int) and cfg.env.action_repeat > 0:
        fills["env.max_episode_steps"] = task.time_limit // cfg.env.action_repeat
    for key, value in fills.items():
        if OmegaConf.select(cfg, key) is None:
            OmegaConf.update(cfg, key, value)
    least = cfg.least
    if least.start_frames is None and isinstance(cfg.collector.total_frames, int):
        least.start_frames = int(round(LEAST_DMC["start_fraction"] * cfg.collector.total_frames))
    if least.omega_scale is None:
        least.omega_scale = LEAST_DMC["omega_scale"]
    if least.early_step is None and isinstance(cfg.env.max_episode_steps, int):
        least.early_step = max(1, int(round(LEAST_DMC["early_step_fraction"] * cfg.env.max_episode_steps)))
    cfg.logger.exp_name = experiment_name(cfg, ALGORITHM)
    cfg.logger.log_dir = run_folder(cfg, ALGORITHM)


# -- checks: the shared validators of torchrl_least.training.config -----------------------------
def validate_drq_config(cfg: DictConfig) -> None:
    """Checks a resolved config; raises a ``ValueError`` naming the first bad key."""
    validate_switches(cfg)
    _int(cfg, "seed", 0)
    if cfg.get("num_threads") is not None:
        _int(cfg, "num_threads", 1)
    _device(cfg, "device")
    _device(cfg, "replay_buffer.device")
    dmc_task(cfg.env.name)
    repeat = _int(cfg, "env.action_repeat", 1)
    _int(cfg, "env.frame_stack", 1)
    _int(cfg, "env.image_size", 17)
    _int(cfg, "env.camera_id", 0)
    steps = _int(cfg, "env.max_episode_steps", 1)
    _choice(cfg, "env.gl_backend", _GL_BACKENDS)

    total = _int(cfg, "collector.total_frames", repeat)
    per_batch = _int(cfg, "collector.frames_per_batch", repeat)
    if per_batch % repeat:
        raise ValueError(
            f"collector.frames_per_batch={per_batch} must be a multiple of env.action_repeat={repeat} "
            "(frames are env frames; the collector steps the agent)"
        )
    if per_batch > total:
        raise ValueError(f"collector.frames_per_batch={per_batch} is beyond collector.total_frames={total}")
    random_frames = _int(cfg, "collector.init_random_frames", 0)
    if random_frames > total:
        raise ValueError(
            f"collector.init_random_frames={random_frames} is beyond collector.total_frames={total}: the run would never train"
        )

    batch_size = _int(cfg, "optim.batch_size", 1)
    size = _int(cfg, "replay_buffer.size", 2)
    if size < batch_size:
        raise ValueError(f"replay_buffer.size={size} must be >= optim.batch_size={batch_size}")
    if size <= steps:
        raise ValueError(f"replay_buffer.size={size} must exceed env.max_episode_steps={steps}: an episode must fit")
    _int(cfg, "replay_buffer.n_step", 1)
    _int(cfg, "optim.update_every", 1)
    _number(cfg, "optim.lr", 0.0, low_open=True)
    _number(cfg, "optim.gamma", 0.0, 1.0, low_open=True)
    _number(cfg, "optim.target_update_tau", 0.0, 1.0, low_open=True)
    _number(cfg, "optim.adam_eps", 0.0, low_open=True)
    _number(cfg, "optim.stddev_clip", 0.0)
    _int(cfg, "network.feature_dim", 1)
    _int(cfg, "network.hidden_dim", 1)
    _int(cfg, "network.aug_pad", 0)

    stddev_init = _number(cfg, "noise.stddev_init", 0.0)
    stddev_final = _number(cfg, "noise.stddev_final", 0.0)
    _int(cfg, "noise.stddev_duration", 1)
    sigma_max = _number(cfg, "noise.sigma_max", 0.0, low_open=True)
    if max(stddev_init, stddev_final) > sigma_max:
        raise ValueError(
            f"noise.sigma_max={sigma_max} must be >= the std schedule's values (noise.stddev_init={stddev_init}, "
            f"noise.stddev_final={stddev_final}): LEAST's noise lies between the schedule and sigma_max"
        )
    _number(cfg, "noise.temperature", 0.0, low_open=True)
    _number(cfg, "noise.offset", -math.inf)

    if cfg.least.enabled:
        _validate_least(cfg, total)

    validate_logging(cfg, total)


def _validate_least(cfg: DictConfig, total: int) -> None:
    least = cfg.least
    start = _int(cfg, "least.start_frames", 0)
    if start > total:
        raise ValueError(f"least.start_frames={start} is beyond collector.total_frames={total}: LEAST would never start")
    init = _int(cfg, "least.init_episodes", 1)
    if least.max_episodes is not None and _int(cfg, "least.max_episodes", 1) < init:
        raise ValueError(f"least.init_episodes={init} must be <= least.max_episodes={least.max_episodes}")
    _number(cfg, "least.omega_scale", 0.0, low_open=True)
    _choice(cfg, "least.statistic", ("median", "mean"))
    validate_stop_rule(cfg)
    # DrQ-v2's critic outputs min(Q1, Q2) itself: the min is its clipped double-Q.
    _choice(cfg, "least.q_reduction", ("min",))
    if least.entropy_gamma is not None:
        _number(cfg, "least.entropy_gamma", 0.0)
    if least.entropy_baseline is not None:
        _number(cfg, "least.entropy_baseline", 0.0)
    _int(cfg, "least.entropy_every", cfg.env.action_repeat)
    _int(cfg, "least.resize_step", 1)
    _int(cfg, "least.entropy_bins", 2)
    _int(cfg, "least.noise_window", 1)
    early = _int(cfg, "least.early_step", 1)
    if early > cfg.env.max_episode_steps:
        raise ValueError(
            f"least.early_step={early} is beyond env.max_episode_steps={cfg.env.max_episode_steps} (both in agent steps)"
        )
