"""Q̂ and TD error of the last collected transitions, saved at chosen frames (the report's replay quadrants).

A :class:`ReplaySnapshot` writes ``<log_dir>/least_snapshot_<frames>.npz`` (:data:`SNAPSHOT_GLOB`).
With LEAST the batches carry Q̂ and G; a vanilla run computes them with a value hook on its loss.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase

from torchrl_least import LEAST, LEAST_KEYS

__all__ = [
    "SNAPSHOT_CAPACITY",
    "SNAPSHOT_GLOB",
    "ReplaySnapshot",
    "make_replay_snapshot",
    "snapshot_path",
]

SNAPSHOT_CAPACITY = 100_000
"""Transitions a :class:`ReplaySnapshot` keeps (at most the replay buffer's size)."""


SNAPSHOT_GLOB = "least_snapshot_*.npz"
"""The files :class:`ReplaySnapshot` writes into a run folder (see :func:`snapshot_path`)."""


def snapshot_path(log_dir: str | os.PathLike, frames: int) -> Path:
    """``<log_dir>/least_snapshot_<frames>.npz``, the file :class:`ReplaySnapshot` writes at ``frames``."""
    return Path(log_dir) / f"least_snapshot_{int(frames)}.npz"


class ReplaySnapshot:
    """The LEAST Q̂ and TD error of the last collected transitions, saved at chosen frames.

    Why: the paper's replay-buffer figure splits what the buffer holds into quadrants of Q̂ and
    TD error (at 2×10⁵ steps). The replay buffer does not store LEAST's diagnostics, so this
    keeps, in a CPU ring, the ``("next", "least", "q")`` and ``("next", "least", "td_error")`` of
    the last ``capacity`` collected transitions, and at each frame of ``frames`` writes
    ``<log_dir>/least_snapshot_<frame>.npz`` (arrays ``q``, ``td_error`` oldest first, and
    ``frames``, the frames actually collected). Interpretation: the diagnostics of the last N
    collected transitions, i.e. what a buffer of N transitions holds, each computed with the
    critic at collection time (not re-evaluated with the critic of the snapshot's frame).

    A vanilla run has no LEAST transform: ``value_hook`` (a
    :class:`~torchrl_least.LEASTValueHook` on the loss) computes the same two numbers on each
    collected batch, with the critic the batch was collected with. Only batches collected while
    a snapshot is still to come are kept. A resumed run starts with an empty ring (a snapshot
    soon after the resume holds fewer transitions) and skips the frames it has passed.

    Args:
        log_dir: the run folder.
        frames: the frames to save a snapshot at (the first batch reaching each).
        capacity: transitions kept.
        value_hook: computes ``("least", "q")`` / ``("least", "td_error")`` on a batch that
            lacks them (vanilla runs); ``None`` requires them in the batch.
        frames_done: the run's frames so far (a resumed run): earlier frames are skipped.
    """

    def __init__(
        self,
        log_dir: str | os.PathLike,
        frames: Sequence[int],
        capacity: int = SNAPSHOT_CAPACITY,
        value_hook=None,
        frames_done: int = 0,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be an int >= 1, got {capacity!r}")
        if any(int(frame) < 0 for frame in frames):
            raise ValueError(f"frames must be non-negative ints, got {list(frames)!r}")
        self.log_dir = Path(log_dir)
        self.value_hook = value_hook
        self.pending = sorted({int(frame) for frame in frames if int(frame) >= frames_done})
        if frames_done > 0:  # a resume keeps the interrupted run's snapshots (a fresh start moves them aside)
            self.pending = [frame for frame in self.pending if not snapshot_path(log_dir, frame).exists()]
        self._values = np.full((2, capacity), np.nan, dtype=np.float32)
        self._next = 0
        self._size = 0

    @property
    def capacity(self) -> int:
        return self._values.shape[1]

    def __len__(self) -> int:
        return self._size

    def _diagnostics(self, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        next_td = batch["next"]
        if LEAST_KEYS.q in next_td.keys(include_nested=True):
            return next_td[LEAST_KEYS.q], next_td[LEAST_KEYS.td_error]
        if self.value_hook is None:
            raise KeyError(
                f"the batch has no ('next', *{LEAST_KEYS.q}) (a run without LEAST): pass a value_hook to compute it"
            )
        transitions = self.value_hook(batch.reshape(-1).select(*self.value_hook.in_keys))
        return transitions[LEAST_KEYS.q], transitions[LEAST_KEYS.td_error]

    def _push(self, values: np.ndarray) -> None:
        capacity = self.capacity
        values = values[:, -capacity:]
        count = values.shape[1]
        index = (self._next + np.arange(count)) % capacity
        self._values[:, index] = values
        self._next = (self._next + count) % capacity
        self._size = min(self._size + count, capacity)

    def ordered(self) -> tuple[np.ndarray, np.ndarray]:
        """``(q, td_error)`` of the kept transitions, oldest first."""
        start = (self._next - self._size) % self.capacity
        index = (start + np.arange(self._size)) % self.capacity
        return self._values[0, index], self._values[1, index]

    def update(self, batch: TensorDictBase, frames: int) -> Path | None:
        """Keeps one collected batch; writes the snapshots due at ``frames``; returns the last written."""
        if not self.pending:
            return None
        q, td_error = self._diagnostics(batch)
        values = torch.stack([q.reshape(-1), td_error.reshape(-1)]).float().cpu().numpy()
        self._push(values)
        written = None
        while self.pending and frames >= self.pending[0]:
            written = self._save(self.pending.pop(0), frames)
        return written

    def _save(self, requested: int, frames: int) -> Path:
        q, td_error = self.ordered()
        path = snapshot_path(self.log_dir, requested)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as file:
            np.savez(file, q=q, td_error=td_error, frames=np.int64(frames), requested_frames=np.int64(requested))
        os.replace(tmp, path)
        return path


def make_replay_snapshot(
    cfg, least: LEAST | None, loss_module, frames_done: int = 0, make_hook: Callable | None = None
) -> ReplaySnapshot:
    """The run's :class:`ReplaySnapshot` for ``cfg.logger.snapshot_frames`` (nothing pending if empty).

    With LEAST the batches carry Q̂ and G; without it (vanilla) a value hook on ``loss_module``
    computes them, built only when a snapshot is asked for: ``make_hook(loss_module)`` (DrQ-v2
    passes its encoded hook), by default :meth:`LEASTValueHook.from_loss` with the config's
    ``least.q_reduction`` (TorchRL's TD3 / SAC / REDQ losses).
    """
    frames = list(cfg.logger.get("snapshot_frames") or [])
    hook = None
    if least is None and frames:
        if make_hook is None:
            from torchrl_least import LEASTValueHook

            hook = LEASTValueHook.from_loss(loss_module, reduction=cfg.least.get("q_reduction", "min"))
        else:
            hook = make_hook(loss_module)
    capacity = min(SNAPSHOT_CAPACITY, int(cfg.replay_buffer.size))
    return ReplaySnapshot(cfg.logger.log_dir, frames, capacity=capacity, value_hook=hook, frames_done=frames_done)
