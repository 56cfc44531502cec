"""The start and end of a recipe run: resume, logger, the run folder's first change, final checkpoint and summary."""

from __future__ import annotations

import gc
import json
import logging
import shlex
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import Logger

from torchrl_least.training.batch_metrics import least_counters, log_metrics
from torchrl_least.training.checkpoint import CHECKPOINT_DIR, Checkpointer, Counters
from torchrl_least.training.config import RunFinished, resolve_config
from torchrl_least.training.loggers import (
    capture_start_log,
    close_logger,
    close_run_log,
    make_logger,
    open_run_log,
    prepare_run_dir,
)
from torchrl_least.training.run_folder import RESUMES_FILE, previous_run_files, remove_empty_job_folder

__all__ = ["RESUMES_FILE", "begin_run", "configure_run", "finish_run", "start_run"]

log = logging.getLogger("torchrl_least.training")


def configure_run(
    cfg: DictConfig, algorithm: str, resolve: Callable[[DictConfig], DictConfig] | None = None
) -> DictConfig | None:
    """A recipe's first line: its final config (:func:`resolve_config`), or ``None`` when the run is already finished.

    A config error (a bad value, a resume that does not match, a missing checkpoint) stops the
    command with its message alone and a non-zero exit (``SystemExit``): the message names the
    key, what was expected and what was given, and a traceback would add nothing. It leaves no
    folder behind: Hydra's job folder, still empty, is removed (a run creates its folder when it
    starts). Errors raised later, while
    building or training, keep their tracebacks. ``resolve``: the recipe's resolution (default:
    :func:`resolve_config` for ``algorithm``).
    """
    capture_start_log()
    try:
        return resolve(cfg) if resolve is not None else resolve_config(cfg, algorithm)
    except RunFinished as finished:  # resume=auto on a finished run (a sweep started again): nothing to do
        log.info("%s", finished)
        return None
    except ValueError as error:
        raise SystemExit(f"config error: {error}") from None
    finally:
        remove_empty_job_folder()


def start_run(
    cfg: DictConfig, algorithm: str, parts: dict[str, Any], replay_buffer=None
) -> tuple[Checkpointer, Counters, Logger | None]:
    """Opens the run: its checkpointer, the resumed state if any, its logger; changes no file in the run folder.

    On ``resume``, every part is loaded from the checkpoint (call this once they are all built:
    the RNG states are restored last), and the logger continues the interrupted run (the same
    wandb run id). The folder itself changes only at :func:`begin_run`, once the rest is built.

    Args:
        cfg: the resolved config.
        algorithm: the recipe's algorithm (checked against the checkpoint's).
        parts: ``name -> object with state_dict() / load_state_dict()`` (``None`` values skipped).
        replay_buffer: saved when ``checkpoint.save_buffer``, restored if it was saved.

    Returns:
        The checkpointer (its :meth:`~Checkpointer.save` also records the logger's state), the
        counters (zeros for a fresh run) and the logger (``None`` for ``logger.backend=none``).
    """
    checkpointer = Checkpointer(
        Path(cfg.logger.log_dir) / CHECKPOINT_DIR,
        cfg.checkpoint.every,
        cfg.checkpoint.keep,
        cfg.checkpoint.save_buffer,
        OmegaConf.to_container(cfg),
        algorithm,
    )
    counters, extra = Counters(), {}
    if cfg.resume:
        counters, extra = checkpointer.restore(cfg.resume, parts, replay_buffer)
        least = parts.get("least")
        log.info(
            "resumed %s at %d frames; LEAST state %s",
            cfg.resume, counters.frames, json.dumps(least_counters(least) if least is not None else None),
        )
        if replay_buffer is not None and not extra["buffer_restored"]:
            log.warning(
                "resumed without the replay buffer (the checkpoint has none: checkpoint.save_buffer=false): "
                "it refills from here, so the run is no longer the one an uninterrupted run would give; "
                "the run folder's %s records it", RESUMES_FILE,
            )
    checkpointer.resume_info = (counters.frames, extra.get("buffer_restored")) if cfg.resume else None
    # Before the logger makes its folder: what an earlier run left, which a fresh start moves aside.
    checkpointer.previous_files = None if cfg.resume else previous_run_files(cfg.logger.log_dir, cfg.logger.exp_name)
    logger = make_logger(cfg, extra.get("logger"))
    checkpointer.logger = logger
    log.info("run folder %s (%s)", cfg.logger.log_dir, "LEAST" if cfg.least.enabled else "vanilla")
    return checkpointer, counters, logger


def begin_run(cfg: DictConfig, checkpointer: Checkpointer) -> None:
    """The run's first change to its folder: an earlier run set aside, ``config.yaml``, ``run.log``, the resume noted.

    Call it once everything is built and restored, just before the training loop, so that a start
    that fails earlier leaves the folder as it was. A fresh start moves an earlier run's files and
    checkpoints aside; a resume drops the CSV rows it logs again and moves aside the checkpoints
    past its own (:func:`~torchrl_least.training.loggers.prepare_run_dir`). The log lines of the
    start so far open ``run.log``. A resumed run appends ``frames,buffer_restored``
    to :data:`RESUMES_FILE` (the report marks a run resumed without its buffer).

    Last, it collects the build's garbage and freezes the objects alive (``gc.freeze``) until
    :func:`finish_run`: the objects a recipe's imports and builds leave are long-lived, and each
    full garbage collection in the loop would walk them all again (``benchmarks/gc_pauses.py``
    measures what that costs).
    """
    resume = getattr(checkpointer, "resume_info", None)
    prepare_run_dir(cfg, None if resume is None else resume[0], getattr(checkpointer, "previous_files", None))
    open_run_log(cfg.logger.log_dir)
    if resume is not None:
        path = Path(cfg.logger.log_dir) / RESUMES_FILE
        new = not path.exists()
        with open(path, "a") as file:
            if new:
                file.write("frames,buffer_restored\n")
            file.write(f"{resume[0]},{int(bool(resume[1]))}\n")
    gc.collect()  # garbage of the build (a restored checkpoint's included) is freed, not frozen with the rest
    gc.freeze()


def finish_run(
    checkpointer: Checkpointer,
    counters: Counters,
    parts: dict[str, Any],
    replay_buffer,
    logger: Logger | None,
    summary: dict[str, float] | Callable[[], dict[str, float]],
) -> None:
    """Writes the final checkpoint, logs ``summary`` at the last frame, closes the logger, ends with the run folder.

    The last lines name the run folder and the command that reports on it. ``summary`` may be a function (``lambda: meters.compute() | ...``): it is called after the
    checkpoint is written, so that the checkpoint keeps the metric windows it empties, and a run
    extended from it logs the same as a run that had the longer budget from the start.
    """
    checkpointer.save(counters, parts, replay_buffer)
    gc.unfreeze()  # what begin_run froze can be collected again (the next run of a sweep in this process)
    summary = summary() if callable(summary) else summary
    log_metrics(logger, summary, counters.frames)
    log.info("done: %d frames, %d updates, %s", counters.frames, counters.updates, summary)
    close_logger(logger)
    folder = checkpointer.directory.parent
    log.info("run folder: %s\nreport: python -m torchrl_least.report %s --out %s", folder,
             shlex.quote(str(folder)), shlex.quote(str(folder / "report")))
    close_run_log()
