"""Checkpoints of a recipe run: atomic writes, the latest one found, everything needed to resume.

A checkpoint is one ``torch.save`` file ``<log_dir>/checkpoints/ckpt_<frames>.pt`` holding the
resolved config, the counters, the ``state_dict`` of every stateful part (the loss module, which
holds the networks and their targets, the optimisers, the LEAST transform, the noise module), the
RNG states and, optionally, the replay buffer. It is written to a temporary file in the same
folder, flushed to disk, then renamed over the final name (``os.replace`` is atomic on POSIX), so
a run killed at any moment leaves either the previous checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import copy
import os
import random
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = [
    "CHECKPOINT_DIR",
    "Checkpointer",
    "Counters",
    "checkpoint_frames",
    "find_checkpoint",
    "full_capacity",
    "get_rng_state",
    "load_checkpoint",
    "logger_state",
    "save_checkpoint",
    "set_rng_state",
    "stored_part",
    "truncate_csv_scalars",
]

CHECKPOINT_DIR = "checkpoints"
"""Sub-folder of the run's ``log_dir`` the checkpoints go to."""

_NAME = re.compile(r"^ckpt_(\d+)\.pt$")


@dataclass
class Counters:
    """Progress of a run, saved in every checkpoint.

    Attributes:
        frames: env frames collected (summed over the batched envs).
        updates: gradient updates done (critic updates for TD3).
        batches: collector batches processed.
    """

    frames: int = 0
    updates: int = 0
    batches: int = 0


def checkpoint_frames(path: str | os.PathLike) -> int | None:
    """The frames of a checkpoint file's name (``ckpt_<frames>.pt``); ``None`` for any other name."""
    match = _NAME.match(Path(path).name)
    return int(match.group(1)) if match else None


def get_rng_state() -> dict[str, Any]:
    """The RNG states of torch (CPU and every CUDA device), NumPy and Python's ``random``."""
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restores what :func:`get_rng_state` returned."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(state: dict[str, Any], path: str | os.PathLike) -> Path:
    """Writes ``state`` to ``path`` atomically (temporary file, fsync, ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as file:
        torch.save(state, file)
        file.flush()
        os.fsync(file.fileno())
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike, mmap: bool = False) -> dict[str, Any]:
    """Loads a checkpoint on the CPU.

    ``weights_only=False``: the file holds NumPy and Python RNG states and the config, and it is
    one this package wrote; do not load checkpoints from untrusted sources.
    """
    return torch.load(path, map_location="cpu", weights_only=False, mmap=mmap)


def find_checkpoint(path: str | os.PathLike) -> Path:
    """The checkpoint ``resume=path`` points at: a file, or the latest one in a run or checkpoint folder.

    Raises:
        ValueError: naming ``resume`` if there is no such file or no checkpoint in the folder.
    """
    path = Path(path).expanduser()
    if path.is_file():
        return path.resolve()
    for folder in (path / CHECKPOINT_DIR, path):
        if folder.is_dir():
            found = sorted(
                (int(match.group(1)), child)
                for child in folder.iterdir()
                if (match := _NAME.match(child.name))
            )
            if found:
                return found[-1][1].resolve()
    raise ValueError(f"resume: no checkpoint (ckpt_<frames>.pt) in {str(path)!r} or its {CHECKPOINT_DIR}/ folder")


def truncate_csv_scalars(folder: str | os.PathLike, max_step: int) -> int:
    """Drops the rows logged after ``max_step`` from every ``<metric>.csv`` under ``folder``; returns how many.

    A run killed after its last checkpoint logged frames that the resumed run collects again;
    without this, those steps would appear twice in the CSV files.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return 0
    dropped = 0
    for csv_file in folder.rglob("*.csv"):
        lines = csv_file.read_text().splitlines()
        kept = [line for line in lines if line and int(float(line.split(",", 1)[0])) <= max_step]
        if len(kept) != len(lines):
            dropped += len(lines) - len(kept)
            tmp = csv_file.with_name(f".{csv_file.name}.tmp")
            tmp.write_text("".join(line + "\n" for line in kept))
            os.replace(tmp, csv_file)
    return dropped


def _map_rows(tensors: Any, fn) -> Any:
    if isinstance(tensors, torch.Tensor):
        return fn(tensors)
    mapped = copy.copy(tensors)  # a shallow copy keeps a TensorDict state dict's _metadata (its batch size)
    for key, value in tensors.items():
        mapped[key] = _map_rows(value, fn)
    return mapped


def stored_part(buffer_state: dict[str, Any]) -> dict[str, Any]:
    """A replay buffer's ``state_dict`` with only its stored rows: a checkpoint grows with frames, not with capacity.

    A ``LazyTensorStorage`` preallocates its whole capacity (1e6 transitions by default) at the
    first write; its ``state_dict`` holds all of it. The rows past ``_len`` were never written, so
    only the first ``_len`` are kept (copied: ``torch.save`` of a view would write the whole
    storage); :func:`full_capacity` gives the rest back on load. Another layout is returned as it is.
    """
    storage = buffer_state.get("_storage")
    if not isinstance(storage, dict) or not isinstance(storage.get("_storage"), dict) or "_len" not in storage:
        return buffer_state
    stored = int(storage["_len"])

    def rows(tensor: torch.Tensor) -> torch.Tensor:
        return tensor if tensor.shape[0] <= stored else tensor[:stored].clone()

    return {**buffer_state, "_storage": {**storage, "_storage": _map_rows(storage["_storage"], rows)}}


def full_capacity(buffer_state: dict[str, Any], capacity: int) -> dict[str, Any]:
    """The inverse of :func:`stored_part`: each storage tensor back to ``capacity`` rows (zeros past the stored ones)."""
    storage = buffer_state.get("_storage")
    if not isinstance(storage, dict) or not isinstance(storage.get("_storage"), dict):
        return buffer_state

    def rows(tensor: torch.Tensor) -> torch.Tensor:
        if tensor.shape[0] >= capacity:
            return tensor
        full = torch.zeros((capacity, *tensor.shape[1:]), dtype=tensor.dtype, device=tensor.device)
        full[: tensor.shape[0]] = tensor
        return full

    return {**buffer_state, "_storage": {**storage, "_storage": _map_rows(storage["_storage"], rows)}}


def _tensors_to(obj: Any, device: torch.device) -> Any:
    """``obj`` with every tensor in its nested dicts, lists and tuples moved to ``device``."""
    if isinstance(obj, torch.Tensor):
        return obj.to(device)
    if isinstance(obj, dict):
        moved = copy.copy(obj)  # a shallow copy keeps attributes such as a state dict's _metadata
        for key, value in obj.items():
            moved[key] = _tensors_to(value, device)
        return moved
    if isinstance(obj, (list, tuple)):
        return type(obj)(_tensors_to(value, device) for value in obj)
    return obj


def logger_state(logger) -> dict:
    """What a resumed run needs to continue ``logger``'s run: the wandb run id (nothing for CSV)."""
    if logger is None or type(logger).__name__ != "WandbLogger":
        return {}
    run_id = getattr(logger.experiment, "id", None)
    return {"wandb_id": run_id} if run_id else {}


class Checkpointer:
    """Saves a run's state every ``every`` frames and restores it on resume.

    Args:
        directory: where checkpoints go (``<log_dir>/checkpoints``).
        every: frames between two checkpoints; 0 saves only at the end.
        keep: how many of the most recent checkpoints stay on disk.
        save_buffer: also save the replay buffer (large: its whole storage).
        config: the resolved config, as a plain container (saved in every checkpoint).
        algorithm: the recipe's algorithm, checked on resume.

    The stateful parts are passed as a mapping ``name -> object with state_dict() and
    load_state_dict()`` (``None`` values are skipped: the LEAST transform of a vanilla run).
    Set :attr:`logger` to have its resume state (the wandb run id) saved too.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        every: int,
        keep: int,
        save_buffer: bool,
        config: dict[str, Any],
        algorithm: str,
    ) -> None:
        self.directory = Path(directory)
        self.every = every
        self.keep = keep
        self.save_buffer = save_buffer
        self.config = config
        self.algorithm = algorithm
        self.logger = None
        self.resume_info: tuple[int, bool] | None = None  # (frames, buffer restored) of a resume
        self.runtime = None  # a RuntimeState: the envs' and the collector's state, saved when it can be
        self._resumed: dict[str, Any] | None = None
        self.next_frames: int | None = None
        self._schedule_after(0)

    def _schedule_after(self, frames: int) -> None:
        self.next_frames = (frames // self.every + 1) * self.every if self.every > 0 else None

    def due(self, frames: int) -> bool:
        """Whether a checkpoint is due after ``frames`` frames."""
        return self.next_frames is not None and frames >= self.next_frames

    def save(self, counters: Counters, parts: dict[str, Any], replay_buffer=None) -> Path:
        """Writes a checkpoint of ``parts`` at ``counters.frames``, prunes old ones, returns its path."""
        state = {
            "algorithm": self.algorithm,
            "config": self.config,
            "counters": asdict(counters),
            "state_dicts": {name: part.state_dict() for name, part in parts.items() if part is not None},
            "rng": get_rng_state(),
            "replay_buffer": (stored_part(replay_buffer.state_dict())
                              if self.save_buffer and replay_buffer is not None else None),
            "extra": {"logger": logger_state(self.logger)},
            "runtime": self.runtime.state_dict() if self.runtime is not None else None,
        }
        path = save_checkpoint(state, self.directory / f"ckpt_{counters.frames:010d}.pt")
        self._schedule_after(counters.frames)
        self._prune()
        return path

    def _prune(self) -> None:
        found = sorted(child for child in self.directory.iterdir() if _NAME.match(child.name))
        for old in found[: max(len(found) - self.keep, 0)]:
            old.unlink(missing_ok=True)
        for stale in self.directory.glob(".ckpt_*.pt.tmp"):  # left by a run killed mid-write
            stale.unlink(missing_ok=True)

    def restore(self, path: str | os.PathLike, parts: dict[str, Any], replay_buffer=None) -> tuple[Counters, dict]:
        """Loads the checkpoint at ``path`` into ``parts`` (and the replay buffer, if it was saved).

        Call it after every part is built (building draws random numbers): the RNG states are
        restored last.

        Returns:
            The saved counters and the checkpoint's ``extra`` dict, with ``buffer_restored``
            (whether the replay buffer was loaded) added.
        """
        state = load_checkpoint(path)
        if state["algorithm"] != self.algorithm:
            raise ValueError(f"resume: {str(path)!r} is a {state['algorithm']} run, not {self.algorithm}")
        saved = state["state_dicts"]
        expected = {name for name, part in parts.items() if part is not None}
        if set(saved) != expected:
            raise ValueError(
                f"resume: the checkpoint holds {sorted(saved)} but this run has {sorted(expected)} "
                "(was least.enabled changed?)"
            )
        for name in expected:
            parts[name].load_state_dict(saved[name])
        buffer_restored = state["replay_buffer"] is not None and replay_buffer is not None
        if buffer_restored:
            buffer_state = dict(state["replay_buffer"])
            # An empty LazyTensorStorage adopts the loaded tensors as they are (here: on the CPU).
            device = getattr(replay_buffer.storage, "device", None)
            buffer_state = full_capacity(buffer_state, replay_buffer.storage.max_size)
            if device is not None:
                buffer_state["_storage"] = _tensors_to(buffer_state["_storage"], device)
            replay_buffer.load_state_dict(buffer_state)
        set_rng_state(state["rng"])
        counters = Counters(**state["counters"])
        self._schedule_after(counters.frames)
        self._resumed = {"runtime": state.get("runtime"), "rng": state["rng"], "state_dicts": saved}
        return counters, {**state["extra"], "buffer_restored": buffer_restored}

    def attach_runtime(self, runtime, parts: dict[str, Any]) -> bool:
        """Saves ``runtime`` (a :class:`~torchrl_least.training.env_state.RuntimeState`) from now on; on a
        resume, restores it first.

        Call it once the collector is built: building it resets the envs and calls the policy
        once, which drew random numbers, cleared LEAST's episodes in progress and counted a
        frame in the noise module; every part and the RNG states are restored again with the
        envs' state.

        Returns:
            Whether the run continues the checkpoint's episodes (``False``: a fresh run, or envs
            whose state is not saved, which start new episodes).
        """
        self.runtime = runtime
        resumed, self._resumed = self._resumed, None
        if resumed is None:
            return False
        if not runtime.load_state_dict(resumed["runtime"]):
            return False
        for name, state in resumed["state_dicts"].items():
            parts[name].load_state_dict(state)
        set_rng_state(resumed["rng"])
        return True
