"""The start and end of a recipe run: run folder, resume, logger, final checkpoint and summary."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import Logger

from torchrl_least.training.builders import close_logger, make_logger, prepare_run_dir
from torchrl_least.training.checkpoint import Checkpointer, Counters
from torchrl_least.training.metrics import least_counters, log_metrics

__all__ = ["finish_run", "start_run"]

log = logging.getLogger("torchrl_least.training")


def start_run(
    cfg: DictConfig, algorithm: str, parts: dict[str, Any], replay_buffer=None
) -> tuple[Checkpointer, Counters, Logger | None]:
    """Opens the run: its folder, its checkpointer, the resumed state if any, its logger.

    On ``resume``, every part is loaded from the checkpoint (call this once they are all built:
    the RNG states are restored last), and the logger continues the interrupted run (CSV rows past
    the checkpoint dropped, the same wandb run id).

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
        prepare_run_dir(cfg),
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
    logger = make_logger(cfg, counters.frames if cfg.resume else None, extra.get("logger"))
    checkpointer.logger = logger
    log.info("run folder %s (%s)", cfg.logger.log_dir, "LEAST" if cfg.least.enabled else "vanilla")
    return checkpointer, counters, logger


def finish_run(
    checkpointer: Checkpointer,
    counters: Counters,
    parts: dict[str, Any],
    replay_buffer,
    logger: Logger | None,
    summary: dict[str, float] | Callable[[], dict[str, float]],
) -> None:
    """Writes the final checkpoint, logs ``summary`` at the last frame and closes the logger.

    ``summary`` may be a function (``lambda: meters.compute() | ...``): it is called after the
    checkpoint is written, so that the checkpoint keeps the metric windows it empties, and a run
    extended from it logs the same as a run that had the longer budget from the start.
    """
    checkpointer.save(counters, parts, replay_buffer)
    summary = summary() if callable(summary) else summary
    log_metrics(logger, summary, counters.frames)
    log.info("done: %d frames, %d updates, %s", counters.frames, counters.updates, summary)
    close_logger(logger)
