"""One row per finished training episode: where and when it ended, and whether LEAST cut it.

``<log_dir>/train_episodes.csv`` holds a ``frames,env,length,return,cut,terminated,x,y`` row per
training episode that ended (by termination, time limit or a LEAST cut), in the order they ended.
``frames`` is the run's frame count at the end of the batch the episode ended in, ``length`` its
number of steps, ``cut`` 1 where LEAST stopped it, ``x, y`` the position at its last step for
tasks that expose one (the mazes' ``position``; empty otherwise). A cut episode's ``x, y`` is
where LEAST cut it, so the report can draw the cuts on the maze beside the end positions of the
episodes it kept: whether the cuts fall in the dead ends, and how early.

Resumable: a run resumed from a checkpoint at ``N`` frames drops the rows after ``N`` (the
interrupted run logged episodes the resumed run plays again); a fresh start removes the file.
Both happen at the first collected batch, so a start that fails before it changes nothing.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase

from torchrl_least import LEAST_KEYS

__all__ = ["TRAIN_EPISODES_FILE", "TRAIN_EPISODES_HEADER", "TrainingEpisodeLog", "read_train_episodes"]

TRAIN_EPISODES_FILE = "train_episodes.csv"
"""``<log_dir>/`` file of the finished training episodes (module docstring)."""

TRAIN_EPISODES_HEADER = ("frames", "env", "length", "return", "cut", "terminated", "x", "y")

POSITION_KEY = "position"  # the mazes' (x, y); kept here so that this module imports no env package


class TrainingEpisodeLog:
    """Appends the finished training episodes of each collected batch to ``train_episodes.csv``.

    Reads only the batch (no sync beyond the one copy of the finished episodes' few values), so it
    changes no training number. ``log_dir=None`` makes it a no-op.

    Args:
        log_dir: the run folder, or ``None``.
        frames_done: the frames of the checkpoint a resumed run starts from (rows after them are
            dropped); ``0`` for a fresh run (the file is removed).

    Example:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> folder = tempfile.mkdtemp()
        >>> log = TrainingEpisodeLog(folder)
        >>> done = torch.tensor([[False], [True]])
        >>> batch = TensorDict({"next": {"done": done, "terminated": torch.zeros(2, 1, dtype=torch.bool),
        ...     "step_count": torch.tensor([[1], [2]]), "episode_reward": torch.tensor([[-1.0], [-2.0]])}}, [2])
        >>> log.update(batch, frames=2)
        1
        >>> read_train_episodes(folder)["length"].tolist()
        [2]
    """

    def __init__(self, log_dir: str | os.PathLike | None, frames_done: int = 0) -> None:
        if frames_done < 0:
            raise ValueError(f"frames_done must be >= 0, got {frames_done}")
        self.path = None if log_dir is None else Path(log_dir) / TRAIN_EPISODES_FILE
        self.frames_done = int(frames_done)
        self._prepared = False  # the file is trimmed at the first update, once the run has started

    def _prepare(self) -> None:
        self._prepared = True
        if not self.path.exists():
            return
        if self.frames_done == 0:
            self.path.unlink()
            return
        with open(self.path, newline="") as file:
            rows = [row for row in csv.reader(file) if row and row[0] != "frames" and int(row[0]) <= self.frames_done]
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "w", newline="") as file:
            writer = csv.writer(file)
            writer.writerow(TRAIN_EPISODES_HEADER)
            writer.writerows(rows)
        os.replace(tmp, self.path)

    def update(self, batch: TensorDictBase, frames: int) -> int:
        """Appends the batch's finished episodes; returns how many there were.

        Args:
            batch: a collector batch, ``(time,)`` or ``(envs, time)``.
            frames: the run's frames at the end of this batch.
        """
        if self.path is None:
            return 0
        if not self._prepared:
            self._prepare()
        next_td = batch["next"]
        done = next_td["done"]
        # (envs, time) -> time-major, so rows come in the order the episodes ended
        time_major = (lambda t: t.transpose(0, 1)) if batch.ndim == 2 else (lambda t: t)
        done = time_major(done.reshape(*batch.shape))
        index = done.nonzero()
        if index.shape[0] == 0:
            return 0
        env = index[:, 1] if batch.ndim == 2 else torch.zeros(index.shape[0], dtype=torch.long)

        def gather(value: torch.Tensor) -> np.ndarray:
            value = time_major(value.reshape(*batch.shape, -1))
            return value[done].cpu().numpy()

        length = gather(next_td["step_count"])[:, 0]
        returns = gather(next_td["episode_reward"])[:, 0]
        terminated = gather(next_td["terminated"])[:, 0]
        keys = next_td.keys(True)
        cut = gather(next_td[LEAST_KEYS.stopped])[:, 0] if LEAST_KEYS.stopped in keys else np.zeros_like(terminated)
        position = gather(next_td[POSITION_KEY]) if POSITION_KEY in keys else None
        write_header = not self.path.exists()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", newline="") as file:
            writer = csv.writer(file)
            if write_header:
                writer.writerow(TRAIN_EPISODES_HEADER)
            for row in range(index.shape[0]):
                x, y = ("", "") if position is None else (repr(float(position[row, 0])), repr(float(position[row, 1])))
                writer.writerow([frames, int(env[row]), int(length[row]), repr(float(returns[row])),
                                 int(bool(cut[row])), int(bool(terminated[row])), x, y])
        return int(index.shape[0])


def read_train_episodes(run_dir: str | os.PathLike) -> dict[str, np.ndarray] | None:
    """The columns of a run's ``train_episodes.csv`` as arrays (``x, y`` NaN where absent); ``None`` if none."""
    path = Path(run_dir) / TRAIN_EPISODES_FILE
    if not path.exists():
        return None
    with open(path, newline="") as file:
        rows = [row for row in csv.reader(file) if row and row[0] != "frames"]
    columns = list(zip(*rows)) if rows else [()] * len(TRAIN_EPISODES_HEADER)
    out: dict[str, np.ndarray] = {}
    for name, values in zip(TRAIN_EPISODES_HEADER, columns):
        if name in ("x", "y", "return"):
            out[name] = np.array([float(v) if v != "" else np.nan for v in values], dtype=np.float64)
        elif name in ("cut", "terminated"):
            out[name] = np.array([int(v) for v in values], dtype=bool)
        else:
            out[name] = np.array([int(v) for v in values], dtype=np.int64)
    return out
