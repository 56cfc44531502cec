"""Resolve a recipe's Hydra config (presets, resume) and check it before anything is built.

:func:`resolve_config` is the first line of every recipe. It

1. on ``resume=auto`` with a checkpoint in the run folder, or ``resume=<dir>``, checks that the
   request is that run (:mod:`torchrl_least.training.resume`: a mismatch in a key that defines
   the run is an error listing every such key, raised before anything on disk changes), then
   takes the checkpoint's config with the keys given on this command line (so
   ``resume=DIR collector.total_frames=2000000`` extends a run, and a plain ``resume=DIR``
   continues it as it was);
2. otherwise applies the backbone preset ``preset=`` (:data:`~torchrl_least.training.BACKBONE_PRESETS`)
   to every key the command line did not set;
3. fills the ``null`` task-dependent keys from the task's preset
   (:data:`~torchrl_least.training.ENV_PRESETS`);
4. calls :func:`validate_config`, which raises a ``ValueError`` naming the offending key.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
from collections.abc import Iterable, Sequence
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_least.functional import CLIP_MODES, check_omega_band
from torchrl_least.training.presets import (
    ALGORITHMS,
    BACKBONE_PRESETS,
    EARLY_STEP_FRACTION,
    PAPER_BUDGET,
    task_preset,
)
from torchrl_least.training.resume import ResumeMismatch, RunFinished, resolve_resume

__all__ = [
    "ResumeMismatch",
    "RunFinished",
    "command_line_overrides",
    "overridden_keys",
    "resolve_config",
    "task_name",
    "validate_config",
]

log = logging.getLogger("torchrl_least.training")

_LOGGER_BACKENDS = ("csv", "wandb", "tensorboard", "none")
_WANDB_MODES = ("online", "offline", "disabled")
_ENV_BACKENDS = ("serial", "parallel")
_MAZE_REWARDS = ("dense", "l2", "sparse")


def command_line_overrides() -> list[str]:
    """The overrides of the running Hydra app (``[]`` outside one)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return []
    return list(HydraConfig.get().overrides.task)


def overridden_keys(overrides: Iterable[str]) -> set[str]:
    """Dotted keys set by Hydra override strings (``a.b=1``, ``+a.b=1``, ``++a.b=1``, ``~a.b``).

    Examples:
        >>> sorted(overridden_keys(["optim.lr=1e-3", "+x.y=2", "seed=3"]))
        ['optim.lr', 'seed', 'x.y']
    """
    keys = set()
    for override in overrides:
        key = override.split("=", 1)[0].lstrip("+~")
        keys.add(key)
    return keys


def _hydra_output_dir() -> str | None:
    from hydra.core.hydra_config import HydraConfig

    return HydraConfig.get().runtime.output_dir if HydraConfig.initialized() else None


def resolve_config(cfg: DictConfig, algorithm: str, overrides: Sequence[str] | None = None) -> DictConfig:
    """The run's final config: presets applied, ``null`` keys filled, checked.

    Args:
        cfg: the config Hydra composed (left untouched).
        algorithm: ``"td3"``, ``"sac"`` or ``"redq"``.
        overrides: the command-line overrides; ``None`` reads them from the running Hydra app.

    Returns:
        A new, fully concrete ``DictConfig`` (no ``null`` left where a value is needed).

    Raises:
        ValueError: on a bad config, naming the key (see :func:`validate_config`).
        RunFinished: ``resume=auto`` and the run folder's run is already finished.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    explicit = overridden_keys(command_line_overrides() if overrides is None else overrides)
    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))

    def resolve_fresh(fresh: DictConfig) -> DictConfig:
        preset = fresh.get("preset", "sota")
        if preset not in BACKBONE_PRESETS:
            raise ValueError(f"preset: must be one of {sorted(BACKBONE_PRESETS)}, got {preset!r}")
        if algorithm not in BACKBONE_PRESETS[preset]:
            valid = sorted(name for name, algos in BACKBONE_PRESETS.items() if algorithm in algos)
            raise ValueError(f"preset: {preset!r} is not an option of {algorithm}; valid presets are {valid}")
        for key, value in BACKBONE_PRESETS[preset][algorithm].items():
            if key not in explicit:
                OmegaConf.update(fresh, key, value, force_add=True)
        _fill_task_defaults(fresh, algorithm)
        validate_config(fresh, algorithm)
        return fresh

    # The check against a checkpoint comes first and writes nothing (torchrl_least.training.resume).
    resumed = resolve_resume(cfg, algorithm, explicit, resolve_fresh, lambda saved: migrate_least_config(saved.least))
    if resumed is None:
        cfg.resume = None
        return resolve_fresh(cfg)
    cfg = resumed[0]
    _fill_task_defaults(cfg, algorithm)
    validate_config(cfg, algorithm)
    return cfg


def migrate_least_config(least: DictConfig) -> None:
    """Brings a ``least`` config saved by an earlier version up to date (a resumed run's).

    ``clip_threshold: true`` was the column clip, the first version's rule: such a run resumes
    with ``clip: column`` (``false``: ``none``), never silently with the band.
    """
    if "clip_threshold" in least:
        clip = "column" if least.clip_threshold else "none"
        del least["clip_threshold"]
        if "clip" not in least:
            least.clip = clip
    if "omega_band" not in least:
        least.omega_band = [0.25, 0.75]


def task_name(env: DictConfig) -> str:
    """``env.name``, or ``DOMAIN-TASK`` for a dm_control task: the task in run names and titles."""
    return f"{env.name}-{env.task}" if env.get("library") == "dm_control" else str(env.name)


def _fill_task_defaults(cfg: DictConfig, algorithm: str) -> None:
    """Fills the ``null`` keys whose value depends on the task, the algorithm or the run.

    A task without a preset (:func:`~torchrl_least.training.presets.task_preset`) gets the
    paper's rule of thumb, and the run logs one line naming every value it chose that way.
    """
    if "library" not in cfg.env:  # a config saved before env.library existed (resume)
        OmegaConf.update(cfg, "env.library", "gymnasium", force_add=True)
    if "task" not in cfg.env:
        OmegaConf.update(cfg, "env.task", None, force_add=True)
    preset = task_preset(cfg.env.library, cfg.env.name, cfg.env.task)
    derived = {}

    def fill(key: str, value: Any) -> None:
        if value is not None and OmegaConf.select(cfg, key) is None:
            OmegaConf.update(cfg, key, value)
            derived[key] = value

    fill("env.max_episode_steps", preset.max_episode_steps)
    fill("optim.gamma", preset.gamma)
    fill("replay_buffer.size", preset.replay_buffer_size)
    if cfg.replay_buffer.device is None:
        cfg.replay_buffer.device = cfg.device
    for key in ("actor_lr", "critic_lr"):
        if key in cfg.optim and cfg.optim[key] is None:
            cfg.optim[key] = cfg.optim.lr
    least = cfg.least
    migrate_least_config(least)
    if isinstance(cfg.collector.total_frames, int):
        # The paper's start is for a 1M-frame run: keep its fraction of this run's budget.
        fraction = preset.least_start[algorithm] / PAPER_BUDGET
        fill("least.start_frames", int(round(fraction * cfg.collector.total_frames)))
    fill("least.omega_scale", preset.omega_scale[algorithm])
    if isinstance(cfg.env.max_episode_steps, int):
        fill("least.early_step", max(1, int(round(EARLY_STEP_FRACTION[algorithm] * cfg.env.max_episode_steps))))
    if preset.derived and least.enabled:
        derived["least.init_episodes"] = least.init_episodes  # K: the yaml's 150 unless given
    if preset.derived:
        chosen = ", ".join(f"{key}={value}" for key, value in derived.items())
        log.info("%s has no preset; defaults derived for %s: %s", task_name(cfg.env), algorithm, chosen or "none")
    if cfg.logger.exp_name is None:
        mode = "least" if least.enabled else "vanilla"
        cfg.logger.exp_name = f"{algorithm}_{task_name(cfg.env)}_{mode}_seed{cfg.seed}"
    if "snapshot_frames" not in cfg.logger:  # a config saved before the key existed (resume)
        cfg.logger.snapshot_frames = []
    if cfg.logger.log_dir is None:
        cfg.logger.log_dir = _hydra_output_dir() or os.path.join("outputs", cfg.logger.exp_name)
    cfg.logger.log_dir = os.path.abspath(os.path.expanduser(cfg.logger.log_dir))


# -- checks ---------------------------------------------------------------------------------------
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
    _choice(cfg, "env.maze_continuing_task", (True, False))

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
    if "fused_adam" in cfg.optim:
        _choice(cfg, "optim.fused_adam", (True, False))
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

    if least_on:
        _validate_least(cfg, total)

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
