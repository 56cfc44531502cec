"""The run folder: where a run writes, and what a start may change there.

A run folder holds one run: its ``config.yaml``, logs and checkpoints. This module is the one
place that names it (:func:`run_folder`: ``logger.log_dir``, else Hydra's job folder, else
``outputs/<exp_name>``) and the one place that changes what an earlier start left in it, once the
new run is built (:func:`set_aside_previous_run`, :func:`set_aside_checkpoints_after`):

- a fresh start moves a previous run's files into ``replaced/<time>/`` and a previous run's
  checkpoints into ``checkpoints/replaced/<time>/``, so that no file of the old run is mixed
  with the new one's (a later ``resume=auto`` would otherwise continue the old run's checkpoint
  over the new run's logs), and nothing is deleted;
- a resume from the checkpoint at ``N`` frames moves every checkpoint past ``N`` (a branch
  abandoned by resuming from an older one) into ``checkpoints/replaced/<time>/``.

Both say in the log what they moved. Nothing here runs before the checks of a resume have passed.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from omegaconf import DictConfig

from torchrl_least.training.checkpoint import CHECKPOINT_DIR, checkpoint_frames
from torchrl_least.training.diagnostics import STOP_STEPS_FILE
from torchrl_least.training.episode_log import TRAIN_EPISODES_FILE
from torchrl_least.training.evaluation import EVAL_POSITIONS_FILE
from torchrl_least.training.snapshots import SNAPSHOT_GLOB

__all__ = [
    "CONFIG_FILE",
    "REPLACED_DIR",
    "RESUMES_FILE",
    "RUN_LOG_FILE",
    "experiment_name",
    "hydra_output_dir",
    "previous_run_files",
    "remove_empty_job_folder",
    "run_folder",
    "set_aside_checkpoints_after",
    "set_aside_previous_run",
    "task_name",
]

log = logging.getLogger("torchrl_least.training")

CONFIG_FILE = "config.yaml"
"""``<log_dir>/`` file of the resolved config the run used (presets applied, nulls filled)."""

RESUMES_FILE = "resumes.csv"
"""``<log_dir>/`` file with a ``frames,buffer_restored`` row per resume of the run (none: never resumed)."""

RUN_LOG_FILE = "run.log"
"""``<log_dir>/`` file of the run's log lines (each start of the run appends to it)."""

REPLACED_DIR = "replaced"
"""Sub-folder (of the run folder, and of its checkpoint folder) where a start moves an earlier run's files."""

# What a run writes at the top of its folder, besides its logger's folder and its checkpoints.
# (wandb keeps each run in its own wandb/ sub-folder: nothing there mixes.)
_RUN_FILES = (CONFIG_FILE, RUN_LOG_FILE, RESUMES_FILE, TRAIN_EPISODES_FILE, EVAL_POSITIONS_FILE, STOP_STEPS_FILE,
              SNAPSHOT_GLOB, "reflection_set_*.npz")


def task_name(env: DictConfig) -> str:
    """``env.name``, or ``DOMAIN-TASK`` for a dm_control task: the task in run names and titles."""
    return f"{env.name}-{env.task}" if env.get("library") == "dm_control" else str(env.name)


def experiment_name(cfg: DictConfig, algorithm: str) -> str:
    """``logger.exp_name``, else ``<algo>_<task>_<least|vanilla>_seed<seed>``."""
    if cfg.logger.get("exp_name"):
        return str(cfg.logger.exp_name)
    mode = "least" if cfg.least.enabled else "vanilla"
    return f"{algorithm}_{task_name(cfg.env)}_{mode}_seed{cfg.seed}"


def hydra_output_dir() -> str | None:
    """The running Hydra job's output folder (``hydra.run.dir``, or a multirun's job folder); ``None`` outside Hydra."""
    from hydra.core.hydra_config import HydraConfig

    return HydraConfig.get().runtime.output_dir if HydraConfig.initialized() else None


def run_folder(cfg: DictConfig, algorithm: str) -> str:
    """The absolute run folder of ``cfg``: ``logger.log_dir``, else Hydra's job folder, else ``outputs/<exp_name>``."""
    folder = cfg.logger.get("log_dir") or hydra_output_dir() or os.path.join("outputs", experiment_name(cfg, algorithm))
    return os.path.abspath(os.path.expanduser(str(folder)))


def previous_run_files(folder: str | os.PathLike, exp_name: str) -> list[Path]:
    """The files and folders a run wrote at the top of ``folder`` (its logger's ``<exp_name>/`` included), sorted."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = {path for pattern in (*_RUN_FILES, exp_name) for path in folder.glob(pattern)}
    return sorted(found)


def _moved_to(root: Path, paths: list[Path], stamp: str) -> Path:
    target = root / REPLACED_DIR / stamp
    target.mkdir(parents=True, exist_ok=True)
    for path in paths:
        os.replace(path, target / path.name)  # a rename in the same folder tree: nothing is copied
    return target


def _stamp() -> str:
    return time.strftime("%Y-%m-%d_%H-%M-%S")


def set_aside_previous_run(folder: str | os.PathLike, files: list[Path]) -> list[str]:
    """Moves what an earlier run left in ``folder`` aside, before a fresh start there; returns what moved.

    ``files`` (:func:`previous_run_files`, listed before this start's logger made its own folder)
    go to ``replaced/<time>/``, and every checkpoint to ``checkpoints/replaced/<time>/``
    (``checkpoints/`` may be a link to other storage: the files stay on it). The log names both.
    """
    folder = Path(folder)
    stamp = _stamp()
    moved = []
    checkpoints = [path for path, _ in _checkpoints(folder / CHECKPOINT_DIR)]
    if checkpoints:
        target = _moved_to(folder / CHECKPOINT_DIR, checkpoints, stamp)
        moved += [str(Path(CHECKPOINT_DIR) / p.name) for p in checkpoints]
        log.warning("fresh start in %s: the %d checkpoint(s) of the run there moved to %s (delete them once you do "
                    "not need them)", folder, len(checkpoints), target)
    files = [path for path in files if path.exists()]
    if files:
        target = _moved_to(folder, files, stamp)
        moved += [p.name for p in files]
        log.warning("fresh start in %s: the files of the run there (%s) moved to %s",
                    folder, ", ".join(p.name for p in files), target)
    return moved


def set_aside_checkpoints_after(folder: str | os.PathLike, frames: int) -> list[str]:
    """Moves the checkpoints past ``frames`` to ``checkpoints/replaced/<time>/`` (a resume from an older one); returns them.

    They belong to the branch the resume abandons: left in place, a later ``resume=auto`` would
    continue that branch over the logs this one rewrites.
    """
    directory = Path(folder) / CHECKPOINT_DIR
    later = [path for path, at in _checkpoints(directory) if at > frames]
    if later:
        target = _moved_to(directory, later, _stamp())
        log.warning("resume from %d frames: the later checkpoint(s) %s belong to the branch this resume abandons; "
                    "moved to %s", frames, ", ".join(p.name for p in later), target)
    return [str(Path(CHECKPOINT_DIR) / p.name) for p in later]


def _checkpoints(directory: Path) -> list[tuple[Path, int]]:
    if not directory.is_dir():
        return []
    return sorted((path, at) for path in directory.iterdir() if (at := checkpoint_frames(path)) is not None)


def remove_empty_job_folder() -> None:
    """Removes Hydra's job folder when this start left it empty (it stopped at a config error, or had nothing to do).

    Hydra creates the folder before any recipe code runs, and the recipes have it write nothing
    there; so an empty one is this start's. Its empty parents go too, up to the working folder
    (``outputs/<date>/``); a job folder outside the working folder goes alone.
    """
    folder = hydra_output_dir()
    if folder is None:
        return
    path, cwd = Path(folder).resolve(), Path.cwd().resolve()
    while path != cwd:
        try:
            path.rmdir()  # an empty folder only
        except OSError:
            return
        path = path.parent
        if cwd not in path.parents:
            return
