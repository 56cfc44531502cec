"""Resume a run only when the request is that run: the config check behind ``resume=auto`` and ``resume=<dir>``.

A run folder's logs, ``config.yaml`` and checkpoints describe one run. Continuing it with a config
that trains differently would leave a folder whose config no longer says what produced its logs,
so :func:`resolve_resume` compares the request with the checkpoint's config *before* anything on
disk changes, and refuses a mismatch with one error listing every differing key as ``old → new``.

The rule (the recipes' README says the same):

- keys that define the run must match: everything not listed below (seed, env, LEAST, algorithm,
  networks, noise, optimiser, replay, collector) and the evaluation schedule
  (``logger.eval_every``, ``logger.eval_episodes``): the evaluation curve is the run's result, and
  its env's random stream would no longer be that of an uninterrupted run;
- ``collector.total_frames`` may change while it stays above the frames already collected: a
  longer budget extends the run, and the log says so (values derived from the budget, such as
  LEAST's default start, stay those of the run's own budget);
- keys that change no training number may differ and are logged: the logging backends and their
  names and folders, the log cadence, the replay snapshots, the checkpoint cadence and whether the
  buffer is saved, the cluster resources;
- keys that choose how the same run is computed (``num_threads``, ``device``, ``replay_buffer.device``,
  ``compile.*``) may
  differ with a warning: the resumed numbers can differ from an uninterrupted run in the last bits.

``resume=auto`` compares the whole config this command line would start (presets applied and
``null`` keys filled, as for a fresh run); ``resume=<dir>`` names its run, so only the keys given
on the command line are compared (a plain ``resume=<dir>`` continues the run as it was).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_least.training.checkpoint import CHECKPOINT_DIR, find_checkpoint, load_checkpoint
from torchrl_least.training.run_folder import CONFIG_FILE, REPLACED_DIR, run_folder

__all__ = [
    "BUDGET_KEY",
    "FREE_KEYS",
    "WARNED_KEYS",
    "ResumeMismatch",
    "RunFinished",
    "check_stopped_run",
    "config_differences",
    "flatten_config",
    "resolve_resume",
    "resolve_run",
]

log = logging.getLogger("torchrl_least.training")

_WAYS_OUT = ("To keep that run, ask for it as it was; to start this one, pass resume=null (a fresh run in that "
             f"folder: the old run's files move to {REPLACED_DIR}/) or another logger.log_dir.")

BUDGET_KEY = "collector.total_frames"
"""The one run-defining key a resume may change (upwards of the frames already collected)."""

FREE_KEYS = (
    "resume", "logger.backend", "logger.mode", "logger.project_name", "logger.group_name", "logger.exp_name",
    "logger.log_dir", "logger.log_every", "logger.snapshot_frames", "checkpoint.", "resources.", "hydra.",
)
"""Keys (or prefixes ending in ``.``) that change no training number: they may differ on resume."""

WARNED_KEYS = ("num_threads", "device", "replay_buffer.device", "compile.")
"""Keys that compute the same run another way: they may differ on resume, with a warning."""


class RunFinished(Exception):
    """``resume=auto`` found the run folder's run already at ``collector.total_frames``: nothing to do.

    Raised only when the request is that run's config (else :class:`ResumeMismatch`). The recipes
    catch it and exit with success, so that a restarted sweep (a SLURM array run again, a requeued
    job that had in fact finished) skips its finished jobs.
    """


class ResumeMismatch(ValueError):
    """The request differs from the checkpoint's run in keys that define it (the message lists them)."""


def _matches(key: str, patterns: Iterable[str]) -> bool:
    return any(key == p or (p.endswith(".") and key.startswith(p)) for p in patterns)


def flatten_config(config: Mapping | DictConfig, prefix: str = "") -> dict[str, Any]:
    """``{"a.b": value}`` for every leaf of a nested config (lists are leaves).

    Examples:
        >>> flatten_config({"a": {"b": 1, "c": [1, 2]}, "d": None})
        {'a.b': 1, 'a.c': [1, 2], 'd': None}
    """
    if isinstance(config, DictConfig):
        config = OmegaConf.to_container(config, resolve=True)
    flat: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_config(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def config_differences(saved: Mapping, requested: Mapping, keys: Iterable[str] | None = None) -> dict[str, dict]:
    """The keys whose values differ, sorted into ``defining``, ``budget``, ``warned`` and ``free``.

    Args:
        saved: the checkpoint's config (flat or nested).
        requested: the config asked for now (flat or nested).
        keys: compare only these (``None``: every key both configs hold; a key only one of them
            holds is a config of another version of this code and is not compared).

    Returns:
        ``{group: {key: (old, new)}}`` for the four groups.
    """
    old, new = flatten_config(saved), flatten_config(requested)
    names = sorted(set(old) & set(new) if keys is None else (k for k in set(keys) if k in old or k in new))
    groups: dict[str, dict] = {"defining": {}, "budget": {}, "warned": {}, "free": {}}
    for key in names:
        before, after = old.get(key, "<absent>"), new.get(key, "<absent>")
        if before == after:
            continue
        group = ("budget" if key == BUDGET_KEY else "free" if _matches(key, FREE_KEYS)
                 else "warned" if _matches(key, WARNED_KEYS) else "defining")
        groups[group][key] = (before, after)
    return groups


def _listing(pairs: Mapping[str, tuple]) -> str:
    return "\n".join(f"  {key}: {old!r} → {new!r}" for key, (old, new) in pairs.items())


def resolve_resume(
    cfg: DictConfig,
    algorithm: str,
    explicit: set[str],
    resolve_fresh: Callable[[DictConfig], DictConfig],
) -> tuple[DictConfig, int] | None:
    """The resumed run's config and frames, or ``None`` for a fresh run; writes nothing.

    Args:
        cfg: the composed config (its ``resume`` is ``auto``, ``None`` or a path); not changed.
        algorithm: the recipe's algorithm (a checkpoint of another one is refused).
        explicit: the keys given on the command line.
        resolve_fresh: the recipe's resolution of a fresh run (presets, filled ``null`` keys,
            checks): what ``resume=auto`` compares against.

    Returns:
        ``(config, frames)``: the checkpoint's config with this command line's keys applied and
        ``resume`` set to the checkpoint file, and the frames it holds.

    Raises:
        ResumeMismatch: the request differs in keys that define the run (all of them listed).
        RunFinished: ``resume=auto``, the same config, and the run is already at its budget.
        ValueError: a checkpoint of another algorithm, or a budget not above the frames done.
    """
    mode = cfg.get("resume")
    found = _checkpoint_of(cfg, mode, algorithm) if mode else None
    if found is None:
        return None
    checkpoint, run_dir = found
    saved = load_checkpoint(checkpoint, mmap=True)
    if saved["algorithm"] != algorithm:
        raise ValueError(f"resume: {str(checkpoint)!r} is a {saved['algorithm']} run, not {algorithm}")
    saved_cfg = OmegaConf.create(saved["config"])
    frames = int(saved["counters"]["frames"])
    folder = run_dir
    if mode == "auto":
        probe = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
        probe.resume = None
        # Values derived from the budget (LEAST's start) are derived from the run's own budget: a
        # longer one extends the run, it does not move its start.
        requested_total = OmegaConf.select(probe, BUDGET_KEY)
        OmegaConf.update(probe, BUDGET_KEY, saved_cfg.collector.total_frames)
        requested = resolve_fresh(probe)
        OmegaConf.update(requested, BUDGET_KEY, requested_total)
        differences = config_differences(saved_cfg, requested)
    else:
        requested = cfg
        differences = config_differences(saved_cfg, cfg, explicit - {"resume"})
    if differences["defining"]:
        raise ResumeMismatch(
            f"resume={mode}: {folder} holds a run ({frames} frames) that this command does not describe; "
            f"these keys differ (checkpoint → requested):\n{_listing(differences['defining'])}\n"
            f"Nothing was changed on disk. {_WAYS_OUT}"
        )
    old_total = saved_cfg.collector.total_frames
    new_total = OmegaConf.select(requested, BUDGET_KEY) if differences["budget"] else old_total
    if frames >= new_total:
        if mode == "auto" and new_total == old_total:
            raise RunFinished(f"resume=auto: {folder} already finished ({frames} of {old_total} frames); nothing to do")
        raise ValueError(
            f"resume: {str(checkpoint)!r} already reached collector.total_frames={new_total} "
            f"({frames} frames); pass a larger collector.total_frames to extend the run"
        )
    resumed = saved_cfg
    keys = set(explicit) - {"resume"}
    if mode == "auto":
        keys |= set(differences["free"]) | set(differences["warned"]) | set(differences["budget"])
    for key in sorted(keys):
        OmegaConf.update(resumed, key, OmegaConf.select(requested, key), force_add=True)
    _check_run_folder(mode, run_dir, saved_cfg, requested, explicit)
    resumed.logger.log_dir = run_dir
    resumed.resume = str(checkpoint)
    _log_differences(differences, old_total, new_total)
    log.info("resume=%s: %s holds a checkpoint at %d frames; continuing that run", mode, folder, frames)
    return resumed, frames


def _check_run_folder(mode: str, run_dir: str, saved_cfg: DictConfig, requested: DictConfig, explicit: set[str]) -> None:
    """A resumed run writes into ``run_dir``, the folder its checkpoint was found in.

    Never the folder the checkpoint's config names: a copied run folder resumes into the copy (a
    saved path, absolute or relative, may point elsewhere). An explicit ``logger.log_dir``
    elsewhere is refused, naming both.
    """
    if "logger.log_dir" in explicit and os.path.abspath(os.path.expanduser(str(requested.logger.log_dir))) != run_dir:
        raise ValueError(
            f"resume={mode}: the checkpoint was found in {run_dir}, but logger.log_dir={requested.logger.log_dir} asks "
            "for another folder; a resumed run writes into the folder its checkpoint is in (copy the folder "
            "there first, or drop logger.log_dir). Nothing was changed on disk."
        )
    saved_dir = saved_cfg.logger.get("log_dir")
    if saved_dir is not None and os.path.abspath(os.path.expanduser(saved_dir)) != run_dir:
        log.info("resume: the checkpoint was written by a run in %s; this run continues in %s, where it was found",
                 os.path.abspath(os.path.expanduser(saved_dir)), run_dir)


def _checkpoint_of(cfg: DictConfig, mode: str, algorithm: str) -> tuple[Path, str] | None:
    """``(checkpoint, its run folder)`` that ``resume=mode`` points at; ``None``: a fresh run.

    The run folder is read from the path given (``<run>``, ``<run>/checkpoints`` or a file in
    it), not from the resolved checkpoint: ``checkpoints/`` may be a link to other storage.
    """
    if mode != "auto":
        given = Path(mode).expanduser()
        checkpoint = find_checkpoint(given)
        folder = given.parent if given.is_file() else given
        if folder.name == CHECKPOINT_DIR:
            folder = folder.parent
        return checkpoint, os.path.abspath(folder)
    run_dir = run_folder(cfg, algorithm)
    try:
        return find_checkpoint(run_dir), run_dir
    except ValueError:
        return None  # no checkpoint yet: a fresh run


def _log_differences(differences: Mapping[str, dict], old_total: int, new_total: int) -> None:
    if differences["budget"]:
        log.info("resume: collector.total_frames %d → %d: %s the run", old_total, new_total,
                 "extending" if new_total > old_total else "shortening")
    if differences["free"]:
        log.info("resume: keys that change no training number differ from the checkpoint's (the new values "
                 "are used):\n%s", _listing(differences["free"]))
    if differences["warned"]:
        log.warning("resume: these keys compute the run another way than the checkpoint's; the resumed numbers "
                    "may differ from an uninterrupted run in the last bits:\n%s", _listing(differences["warned"]))


def resolve_run(
    cfg: DictConfig,
    algorithm: str,
    explicit: set[str],
    resolve_fresh: Callable[[DictConfig], DictConfig],
    complete: Callable[[DictConfig], DictConfig],
) -> DictConfig:
    """A recipe's final config: a fresh run's (``resolve_fresh``) or a checked resume's (``complete``d).

    The check against a checkpoint (:func:`resolve_resume`) comes first and writes nothing;
    ``complete`` fills and checks the checkpoint's config with this command line's keys applied.
    """
    mode = cfg.get("resume")
    resumed = resolve_resume(cfg, algorithm, explicit, resolve_fresh)
    if resumed is not None:
        return complete(resumed[0])
    cfg.resume = None
    fresh = resolve_fresh(cfg)
    if mode == "auto":
        check_stopped_run(fresh)
    return fresh


def check_stopped_run(fresh: DictConfig) -> None:
    """``resume=auto`` with no checkpoint: the run folder's ``config.yaml``, if any, must be the requested run's.

    A run killed before its first checkpoint (or with ``checkpoint.every=0``) leaves its logs and
    ``config.yaml``. Starting the same run again replaces them (the start moves them aside and
    says so); another run is refused like a checkpoint of another run.

    Raises:
        ResumeMismatch: the folder's ``config.yaml`` differs in keys that define the run.
    """
    path = Path(fresh.logger.log_dir) / CONFIG_FILE
    if not path.is_file():
        return
    saved = OmegaConf.load(path)
    differences = config_differences(saved, fresh)
    if differences["defining"]:
        raise ResumeMismatch(
            f"resume=auto: {fresh.logger.log_dir} holds the logs of a run stopped before its first checkpoint, and "
            f"this command does not describe it; these keys differ ({CONFIG_FILE} → requested):\n"
            f"{_listing(differences['defining'])}\nNothing was changed on disk. {_WAYS_OUT}"
        )
    log.info("resume=auto: %s holds the logs of this run, stopped before its first checkpoint: it starts again from "
             "frame 0, and its earlier files move to %s/ when it starts", fresh.logger.log_dir, REPLACED_DIR)
