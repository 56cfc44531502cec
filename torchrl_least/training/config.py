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

import difflib
import logging
import sys
from collections.abc import Iterable, Sequence
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_least.training.presets import (
    ALGORITHMS,
    BACKBONE_PRESETS,
    EARLY_STEP_FRACTION,
    PAPER_BUDGET,
    task_preset,
)
from torchrl_least.training.resume import ResumeMismatch, RunFinished, flatten_config, resolve_run
from torchrl_least.training.run_folder import experiment_name, run_folder, task_name
from torchrl_least.training.validation import validate_config, validate_stop_rule

__all__ = [
    "ResumeMismatch",
    "RunFinished",
    "check_override_keys",
    "command_line_overrides",
    "overridden_keys",
    "resolve_config",
    "task_name",
    "validate_config",
    "validate_stop_rule",
]

log = logging.getLogger("torchrl_least.training")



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


def check_override_keys(config_dir: str, config_name: str, argv: Sequence[str] | None = None) -> None:
    """Exits with one line when a command-line override sets a key the recipe's config lacks, naming the key meant.

    Call it before the recipe's ``@hydra.main`` function: Hydra would refuse the key too, but in
    several lines that do not say which key was meant (``least.start_frame`` for
    ``least.start_frames``). Config-group choices (``hydra/launcher=slurm``), ``+key=`` additions,
    ``~key`` deletions and ``hydra.*`` keys are left to Hydra.

    Raises:
        SystemExit: ``config error: ...`` for the first unknown key.
    """
    overrides = [arg for arg in (sys.argv[1:] if argv is None else argv)
                 if "=" in arg and not arg.startswith(("-", "+", "~", "hydra"))]
    keys = [override.split("=", 1)[0] for override in overrides]
    if not any("/" not in key for key in keys):
        return
    import hydra

    with hydra.initialize_config_dir(config_dir=str(config_dir), version_base=None):
        leaves = list(flatten_config(hydra.compose(config_name=config_name)))
    known = set(leaves) | {leaf.rsplit(".", depth)[0] for leaf in leaves for depth in range(1, leaf.count(".") + 1)}
    for key in keys:
        if "/" in key or key in known:
            continue
        meant = difflib.get_close_matches(key, leaves, n=1, cutoff=0.6)
        hint = f"did you mean {meant[0]}?" if meant else f"see {config_name}.yaml for the keys"
        raise SystemExit(f"config error: {key} is not a key of the {config_name} config; {hint} "
                         f"(+{key}=... adds a new key)")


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

    def complete(resumed: DictConfig) -> DictConfig:
        _fill_task_defaults(resumed, algorithm)
        validate_config(resumed, algorithm)
        return resumed

    return resolve_run(cfg, algorithm, explicit, resolve_fresh, complete)


def _fill_task_defaults(cfg: DictConfig, algorithm: str) -> None:
    """Fills the ``null`` keys whose value depends on the task, the algorithm or the run.

    A task without a preset (:func:`~torchrl_least.training.presets.task_preset`) gets the
    paper's rule of thumb, and the run logs one line naming every value it chose that way.
    """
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
    cfg.logger.exp_name = experiment_name(cfg, algorithm)
    cfg.logger.log_dir = run_folder(cfg, algorithm)
