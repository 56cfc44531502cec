"""The run's logger and its folder: TorchRL's CSV / wandb / tensorboard loggers, ``config.yaml``, the CSV rows a resume drops."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import Logger, get_logger

from torchrl_least.training.checkpoint import CHECKPOINT_DIR, truncate_csv_scalars
from torchrl_least.training.run_folder import (
    CONFIG_FILE,
    RUN_LOG_FILE,
    previous_run_files,
    set_aside_checkpoints_after,
    set_aside_previous_run,
)

__all__ = [
    "RUN_LOG_FILE",
    "capture_start_log",
    "close_logger",
    "close_run_log",
    "make_logger",
    "open_run_log",
    "prepare_run_dir",
]

log = logging.getLogger("torchrl_least.training")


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


def prepare_run_dir(cfg: DictConfig, resume_frames: int | None = None, previous_files: list[Path] | None = None) -> Path:
    """The run's first change to its folder: an earlier run set aside, ``config.yaml`` written; returns the checkpoint folder.

    The recipes call it (through :func:`~torchrl_least.training.run.begin_run`) once everything
    is built and restored, so a start that fails earlier (a bad value, a resume that does not
    match, a crash while building) leaves the folder as it was. ``<log_dir>/config.yaml`` is the
    config the run really used (presets applied, nulls filled).

    Args:
        cfg: the resolved config.
        resume_frames: on resume, the checkpoint's frames: CSV rows logged after them by the
            interrupted run are dropped, since the resumed run logs those frames again, and the
            checkpoints past them (an abandoned branch) are moved aside. A fresh run (``None``)
            moves an earlier run's checkpoints and ``previous_files`` aside
            (:func:`~torchrl_least.training.run_folder.set_aside_previous_run`).
        previous_files: a fresh run's :func:`~torchrl_least.training.run_folder.previous_run_files`,
            listed before its logger was made; ``None``: list them now.
    """
    log_dir = Path(cfg.logger.log_dir)
    if resume_frames is None:
        if previous_files is None:
            previous_files = previous_run_files(log_dir, cfg.logger.exp_name)
        set_aside_previous_run(log_dir, previous_files)
    else:
        set_aside_checkpoints_after(log_dir, resume_frames)
        dropped = truncate_csv_scalars(log_dir / cfg.logger.exp_name, resume_frames)
        if dropped:
            log.info("resume from %d frames: dropped the %d CSV rows the interrupted run logged after them "
                     "(this run logs those frames again)", resume_frames, dropped)
    log_dir.mkdir(parents=True, exist_ok=True)
    tmp = log_dir / f".{CONFIG_FILE}.tmp"
    OmegaConf.save(cfg, tmp)
    os.replace(tmp, log_dir / CONFIG_FILE)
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


# -- the run's log file -------------------------------------------------------------------------
_FORMAT = "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"  # Hydra's own job log format


class _StartRecords(logging.Handler):
    """Holds the log records of a start until its run folder may change (:func:`open_run_log`)."""

    def __init__(self) -> None:
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def _remove_run_log_handlers() -> None:
    root = logging.getLogger()
    for handler in list(root.handlers):
        if isinstance(handler, _StartRecords) or getattr(handler, "_run_log", False):
            root.removeHandler(handler)
            handler.close()


def capture_start_log() -> None:
    """Keeps the log lines of a starting run in memory, for :func:`open_run_log` to write once the folder may change.

    A start that stops earlier (a bad value, a resume that does not match) writes no log file.
    """
    _remove_run_log_handlers()
    logging.getLogger().addHandler(_StartRecords())


def open_run_log(log_dir: str | os.PathLike) -> Path:
    """Appends the start's log lines, then every later one, to ``<log_dir>/run.log``; returns the file."""
    root = logging.getLogger()
    held = [record for handler in root.handlers if isinstance(handler, _StartRecords) for record in handler.records]
    _remove_run_log_handlers()
    path = Path(log_dir) / RUN_LOG_FILE
    handler = logging.FileHandler(path, mode="a")
    handler.setFormatter(logging.Formatter(_FORMAT))
    handler._run_log = True
    for record in held:
        handler.handle(record)
    root.addHandler(handler)
    return path


def close_run_log() -> None:
    """Stops writing ``run.log`` (the end of a run)."""
    _remove_run_log_handlers()

