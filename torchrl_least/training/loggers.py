"""The run's logger and its folder: TorchRL's CSV / wandb / tensorboard loggers, ``config.yaml``, the CSV rows a resume drops."""

from __future__ import annotations

import os
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import Logger, get_logger

from torchrl_least.training.checkpoint import CHECKPOINT_DIR, truncate_csv_scalars

__all__ = [
    "close_logger",
    "make_logger",
    "prepare_run_dir",
]


# -- logging ------------------------------------------------------------------------------------
def make_logger(cfg: DictConfig, resume_state: dict | None = None) -> Logger | None:
    """A TorchRL logger writing under ``cfg.logger.log_dir``; ``None`` for ``logger.backend=none``.

    It changes no file already in the run folder (:func:`prepare_run_dir` drops the CSV rows a
    resumed run logs again, once the run has started). ``csv`` writes
    ``<log_dir>/<exp_name>/scalars/<metric>.csv``; ``wandb`` writes its run under
    ``<log_dir>/wandb`` and, with ``logger.mode=offline``, needs no network.

    Args:
        cfg: the resolved config.
        resume_state: on resume, what :func:`logger_state` returned when the checkpoint was
            written (the wandb run id, so the resumed run continues the same wandb run).
    """
    backend = cfg.logger.backend
    if backend in (None, "", "none"):
        return None
    if backend == "wandb":
        offline = cfg.logger.mode == "offline"
        if offline:
            # Why: WandbLogger only sets WANDB_MODE when it starts the run; set it before, so
            # nothing earlier tries the network either.
            os.environ["WANDB_MODE"] = "offline"
        wandb_kwargs = {
            "offline": offline,
            "mode": cfg.logger.mode,
            "project": cfg.logger.project_name,
            "group": cfg.logger.group_name,
            "config": OmegaConf.to_container(cfg, resolve=True),
            "log_env_packages": False,
        }
        if resume_state and resume_state.get("wandb_id"):
            wandb_kwargs["id"] = resume_state["wandb_id"]
        return get_logger(
            "wandb", logger_name=cfg.logger.log_dir, experiment_name=cfg.logger.exp_name, wandb_kwargs=wandb_kwargs
        )
    return get_logger(backend, logger_name=cfg.logger.log_dir, experiment_name=cfg.logger.exp_name)


def prepare_run_dir(cfg: DictConfig, resume_frames: int | None = None) -> Path:
    """Writes the run's ``config.yaml`` and drops the CSV rows the run will log again; returns the checkpoint folder.

    The first change a run makes to its folder: the recipes call it (through
    :func:`~torchrl_least.training.run.begin_run`) once everything is built and restored, so a
    start that fails earlier (a bad value, a resume that does not match, a crash while building)
    leaves the folder as it was. ``<log_dir>/config.yaml`` is the config the run really used
    (presets applied, nulls filled); Hydra's own ``.hydra/config.yaml`` holds the unresolved one.

    Args:
        cfg: the resolved config.
        resume_frames: on resume, the checkpoint's frames: CSV rows logged after them by the
            interrupted run are dropped, since the resumed run logs those frames again. A fresh
            run (``None``) drops every row already in its folder.
    """
    log_dir = Path(cfg.logger.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    tmp = log_dir / ".config.yaml.tmp"
    OmegaConf.save(cfg, tmp)
    os.replace(tmp, log_dir / "config.yaml")
    # Rows past the checkpoint (resume), or every row (a fresh start in a folder where a killed run
    # logged before its first checkpoint), would be logged twice: drop them.
    truncate_csv_scalars(os.path.join(cfg.logger.log_dir, cfg.logger.exp_name), -1 if resume_frames is None else resume_frames)
    return log_dir / CHECKPOINT_DIR


def close_logger(logger: Logger | None) -> None:
    """Flushes and closes ``logger`` (for wandb: finishes the run, which writes an offline run's files)."""
    if logger is None:
        return
    experiment = getattr(logger, "experiment", None)
    if type(logger).__name__ == "WandbLogger" and hasattr(experiment, "finish"):
        experiment.finish()
    elif hasattr(experiment, "close"):
        experiment.close()  # tensorboard's SummaryWriter


