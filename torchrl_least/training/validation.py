"""Every check of a recipe's resolved config, each raising a ``ValueError`` that names the bad key.

Run by :func:`~torchrl_least.training.resolve_config` before anything is built, so a run never
fails minutes or hours in on a value it could have refused at once.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Sequence
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_least.functional import CLIP_MODES, check_omega_band
from torchrl_least.training.presets import task_preset

__all__ = ["validate_config", "validate_logging", "validate_stop_rule", "validate_switches"]

_LOGGER_BACKENDS = ("csv", "wandb", "tensorboard", "none")
_WANDB_MODES = ("online", "offline", "disabled")
_ENV_BACKENDS = ("serial", "parallel")
_MAZE_REWARDS = ("dense", "l2", "sparse")
# every recipe's true/false keys (those a config lacks are skipped)
_SWITCHES = ("least.enabled", "least.noise_only", "least.use_td_weight", "env.maze_continuing_task",
             "optim.fused_adam", "network.critic_layer_norm", "checkpoint.save_buffer", "compile.compile",
             "compile.cudagraphs")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _int(cfg: DictConfig, key: str, minimum: int, hint: str = "") -> int:
    value = OmegaConf.select(cfg, key)
    if not _is_int(value) or value < minimum:
        raise ValueError(f"{key} must be an int >= {minimum}, got {value!r}{hint}")
    return value


def _number(cfg: DictConfig, key: str, low: float, high: float = math.inf, low_open: bool = False) -> float:
    value = OmegaConf.select(cfg, key)
    ok = _is_number(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bounds = f"{'(' if low_open else '['}{low}, {high}]"
        raise ValueError(f"{key} must be a number in {bounds}, got {value!r}")
    return float(value)


def _frames_list(cfg: DictConfig, key: str, total: int | None = None) -> list[int]:
    """A list of frames (non-negative ints, at most ``total``): ``logger.snapshot_frames``."""
    value = OmegaConf.select(cfg, key)
    items = list(value) if OmegaConf.is_list(value) or isinstance(value, (list, tuple)) else None
    if items is None or not all(_is_int(item) and item >= 0 for item in items):
        shown = OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
        raise ValueError(f"{key} must be a list of non-negative ints (frames), got {shown!r}")
    if total is not None and any(item > total for item in items):
        raise ValueError(f"{key}={items} has frames beyond collector.total_frames={total}: they would never be reached")
    return items


def validate_switches(cfg: DictConfig) -> None:
    """Checks that every true/false key the config has is ``true`` or ``false`` (every recipe).

    A string such as ``"off"`` (Hydra reads ``least.enabled=off`` so) is truthy: unchecked,
    the vanilla baseline asked for would run with LEAST on.
    """
    for key in _SWITCHES:
        value = OmegaConf.select(cfg, key, default=False)
        if not isinstance(value, bool):
            raise ValueError(f"{key} must be true or false, got {value!r}")


def _choice(cfg: DictConfig, key: str, choices: Sequence) -> Any:
    value = OmegaConf.select(cfg, key)
    if value not in choices:
        raise ValueError(f"{key} must be one of {list(choices)}, got {value!r}")
    return value


def _device(cfg: DictConfig, key: str) -> torch.device:
    value = OmegaConf.select(cfg, key)
    try:
        device = torch.device(value)
    except (RuntimeError, TypeError) as err:
        raise ValueError(f"{key} must be a torch device (cpu, cuda, cuda:1, ...), got {value!r}") from err
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"{key}={value!r} but no CUDA device is available here (torch.cuda.is_available() is False)")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise ValueError(f"{key}={value!r} but only {torch.cuda.device_count()} CUDA device(s) are visible")
    return device


def validate_config(cfg: DictConfig, algorithm: str) -> None:
    """Checks a resolved config; raises a ``ValueError`` naming the first bad key.

    Everything a run would otherwise fail on minutes or hours later is checked here: value
    ranges, cross-key constraints (``least.start_frames`` within ``collector.total_frames``,
    ``least.init_episodes <= least.max_episodes``, batches divisible among the envs, ...),
    the devices, and that LEAST has a time limit to work with.
    """
    validate_switches(cfg)
    device = _validate_run(cfg)
    total, per_batch = _validate_collector(cfg)
    _validate_optim(cfg, algorithm, per_batch, device)
    _validate_networks_and_noise(cfg, algorithm)
    if cfg.least.enabled:
        _validate_least(cfg, total)
    elif cfg.least.get("noise_only", False):
        raise ValueError("least.noise_only=true needs least.enabled=true: the noise schedule follows LEAST's "
                         "would-cuts, so the transform must run (it never cuts)")
    _validate_logging(cfg, algorithm, total, device)


def _validate_run(cfg: DictConfig) -> torch.device:
    """The seed, the devices, the task and its time limit."""
    _int(cfg, "seed", 0)
    device = _device(cfg, "device")
    _device(cfg, "replay_buffer.device")
    task_preset(cfg.env.library, cfg.env.name, cfg.env.task)
    least_on = bool(cfg.least.enabled)
    steps = cfg.env.max_episode_steps
    if not _is_int(steps) or steps < 1:
        if least_on:
            raise ValueError(
                f"least.enabled=true needs a time limit, but env.max_episode_steps={steps!r}: LEAST's "
                "reflection sets are indexed by the intra-episode step, up to env.max_episode_steps; "
                "set it to a positive int (or null for the task's preset)"
            )
        raise ValueError(f"env.max_episode_steps must be an int >= 1, got {steps!r}")
    _choice(cfg, "env.maze_reward_type", _MAZE_REWARDS)
    return device


def _validate_collector(cfg: DictConfig) -> tuple[int, int]:
    """The budget, the batches and the warm-up; returns ``(total_frames, frames_per_batch)``."""
    total = _int(cfg, "collector.total_frames", 1)
    per_batch = _int(cfg, "collector.frames_per_batch", 1)
    num_envs = _int(cfg, "collector.num_envs", 1)
    _choice(cfg, "collector.env_backend", _ENV_BACKENDS)
    if per_batch % num_envs:
        raise ValueError(
            f"collector.frames_per_batch={per_batch} must be a multiple of collector.num_envs={num_envs}"
        )
    if total % per_batch:
        # The collector would round the budget up; a resumed run must end where the first would have.
        raise ValueError(
            f"collector.total_frames={total} must be a multiple of collector.frames_per_batch={per_batch}"
        )
    random_frames = _int(cfg, "collector.init_random_frames", 0)
    if random_frames > total:
        raise ValueError(
            f"collector.init_random_frames={random_frames} is beyond collector.total_frames={total}: "
            "the run would never train"
        )
    return total, per_batch


def _validate_optim(cfg: DictConfig, algorithm: str, per_batch: int, device: torch.device) -> None:
    """The replay buffer, the update step and the algorithm's own optimiser keys."""
    batch_size = _int(cfg, "optim.batch_size", 1)
    size = _int(cfg, "replay_buffer.size", 1)
    if size < batch_size:
        raise ValueError(f"replay_buffer.size={size} must be >= optim.batch_size={batch_size}")
    utd = _number(cfg, "optim.utd_ratio", 0.0, low_open=True)
    if int(per_batch * utd) < 1:
        raise ValueError(
            f"optim.utd_ratio={utd} gives no update per batch of collector.frames_per_batch={per_batch} frames"
        )
    _number(cfg, "optim.gamma", 0.0, 1.0, low_open=True)
    for key in ("lr", "actor_lr", "critic_lr", "alpha_lr"):
        if key in cfg.optim:
            _number(cfg, f"optim.{key}", 0.0, low_open=True)
    _number(cfg, "optim.weight_decay", 0.0)
    _number(cfg, "optim.adam_eps", 0.0, low_open=True)
    _number(cfg, "optim.target_update_polyak", 0.0, 1.0)
    _choice(cfg, "optim.loss_function", ("l1", "l2", "smooth_l1"))
    if "fused_loss" in cfg.optim:
        _choice(cfg, "optim.fused_loss", ("auto", True, False))
    if "precision" in cfg.optim and _choice(cfg, "optim.precision", ("fp32", "bf16")) == "bf16":
        from torchrl_least.training.updates import bf16_unsupported

        reason = bf16_unsupported(device)
        if reason is not None:
            raise ValueError(f"optim.precision=bf16 is refused on device={cfg.device!r}: {reason}")
    if cfg.get("num_threads") is not None:
        _int(cfg, "num_threads", 1)
    if algorithm == "td3":
        _int(cfg, "optim.policy_update_delay", 1)
        _number(cfg, "optim.policy_noise", 0.0)
        _number(cfg, "optim.noise_clip", 0.0)
    else:
        _number(cfg, "optim.alpha_init", 0.0, low_open=True)
    if algorithm == "redq":
        num_q = _int(cfg, "network.num_qvalue_nets", 2)
        sub = _int(cfg, "optim.sub_sample_len", 1)
        if sub > num_q:
            raise ValueError(f"optim.sub_sample_len={sub} must be <= network.num_qvalue_nets={num_q}")


def _validate_networks_and_noise(cfg: DictConfig, algorithm: str) -> None:
    hidden = cfg.network.hidden_sizes
    if not hidden or not all(_is_int(width) and width >= 1 for width in hidden):
        raise ValueError(f"network.hidden_sizes must be a non-empty list of ints >= 1, got {hidden!r}")
    _choice(cfg, "network.activation", ("relu", "tanh", "leaky_relu", "elu"))
    if algorithm == "sac":
        _number(cfg, "network.critic_dropout", 0.0, 1.0)
        if cfg.network.critic_dropout >= 1.0:
            raise ValueError(f"network.critic_dropout must be < 1, got {cfg.network.critic_dropout!r}")

    sigma_min = _number(cfg, "noise.sigma_min", 0.0)
    sigma_max = _number(cfg, "noise.sigma_max", 0.0, low_open=True)
    if sigma_min > sigma_max:
        raise ValueError(f"noise.sigma_min={sigma_min} must be <= noise.sigma_max={sigma_max}")
    _number(cfg, "noise.temperature", 0.0, low_open=True)
    _number(cfg, "noise.offset", -math.inf)


def validate_logging(cfg: DictConfig, total: int) -> None:
    """The logger, the evaluation schedule, the replay snapshots and the checkpoints (every recipe, DrQ-v2's included)."""
    backend = _choice(cfg, "logger.backend", _LOGGER_BACKENDS)
    if backend in ("wandb", "tensorboard") and importlib.util.find_spec(backend) is None:
        raise ValueError(f"logger.backend={backend} needs the {backend} package, which is not installed")
    _choice(cfg, "logger.mode", _WANDB_MODES)
    _int(cfg, "logger.log_every", 1)
    _int(cfg, "logger.eval_every", 0)
    _int(cfg, "logger.eval_episodes", 1)
    _frames_list(cfg, "logger.snapshot_frames", total)
    _int(cfg, "checkpoint.every", 0)
    _int(cfg, "checkpoint.keep", 1)


def _validate_logging(cfg: DictConfig, algorithm: str, total: int, device: torch.device) -> None:
    """Logging, evaluation, snapshots, checkpoints and compilation."""
    validate_logging(cfg, total)
    if cfg.compile.cudagraphs and device.type != "cuda":
        raise ValueError(f"compile.cudagraphs=true needs device=cuda, got device={cfg.device!r}")
    if cfg.compile.cudagraphs and algorithm == "td3":
        raise ValueError(
            "compile.cudagraphs=true is not supported by the TD3 recipe: its update step branches on the "
            "delayed actor update, which one captured graph cannot follow (use compile.compile=true)"
        )



def validate_stop_rule(cfg: DictConfig) -> None:
    """Checks ``least.clip`` and ``least.omega_band`` (every recipe, DrQ-v2's included)."""
    _choice(cfg, "least.clip", CLIP_MODES)
    try:
        check_omega_band(cfg.least.omega_band, "least.omega_band")
    except ValueError as err:
        raise ValueError(f"{err} (e.g. least.omega_band=[0.25,0.75])") from None


def _validate_least(cfg: DictConfig, total: int) -> None:
    least = cfg.least
    start = _int(cfg, "least.start_frames", 0)
    if start > total:
        raise ValueError(
            f"least.start_frames={start} is beyond collector.total_frames={total}: LEAST would never start"
        )
    init = _int(cfg, "least.init_episodes", 1)
    if least.max_episodes is not None:
        maximum = _int(cfg, "least.max_episodes", 1)
        if init > maximum:
            raise ValueError(f"least.init_episodes={init} must be <= least.max_episodes={maximum}")
    _number(cfg, "least.omega_scale", 0.0, low_open=True)
    _choice(cfg, "least.statistic", ("median", "mean"))
    validate_stop_rule(cfg)
    _choice(cfg, "least.q_reduction", ("min", "mean"))
    if least.entropy_gamma is not None:
        _number(cfg, "least.entropy_gamma", 0.0)
    if least.entropy_baseline is not None:
        _number(cfg, "least.entropy_baseline", 0.0)
    _int(cfg, "least.entropy_every", 1)
    _int(cfg, "least.resize_step", 1)
    _int(cfg, "least.entropy_bins", 2)
    _int(cfg, "least.noise_window", 1)
    _int(cfg, "least.early_step", 1)
