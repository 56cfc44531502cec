"""Deterministic evaluation: returns, the mazes' scores and end positions, and the shadow rule's judgement.

:func:`evaluate` plays full episodes with the deterministic actor; on the mazes it appends each
episode's final ``(x, y)`` to ``<log_dir>/eval_positions.csv`` (:data:`EVAL_POSITIONS_FILE`), and
with a shadow view of the training LEAST it tells whether the rule flags the episodes that end poorly.
"""

from __future__ import annotations

import csv
import os
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_least import LEAST, LEAST_KEYS
from torchrl_least.training.presets import ENV_PRESETS

__all__ = [
    "EVAL_POSITIONS_FILE",
    "append_eval_positions",
    "evaluate",
    "first_would_stop_step",
    "play_episode",
    "shadow_metrics",
]

EVAL_POSITIONS_FILE = "eval_positions.csv"
"""``<log_dir>/`` file of the mazes' final evaluation positions: a ``frames,episode,x,y`` row per episode."""


def first_would_stop_step(rollout: TensorDictBase) -> int | None:
    """The first step of a one-episode rollout where a shadow LEAST said stop: -1 if none, ``None`` without one."""
    would_stop = rollout.get(("next", *LEAST_KEYS.would_stop), None)
    if would_stop is None:
        return None
    flagged = torch.nonzero(would_stop.reshape(-1))
    return int(flagged[0]) if len(flagged) else -1


def shadow_metrics(returns, first_would_stop, prefix: str = "eval/") -> dict[str, float]:
    """What a shadow view says of a set of episodes: would-cut share, returns of would-cut vs kept.

    Args:
        returns: ``(n,)`` the episodes' full returns.
        first_would_stop: ``(n,)`` the step of each episode's first would-stop, -1 where none.
        prefix: the metrics' group.

    Examples:
        >>> out = shadow_metrics(np.array([1.0, 5.0, 3.0]), np.array([4, -1, 2]))
        >>> out["eval/would_cut_fraction"], out["eval/would_cut_return"], out["eval/kept_return"]
        (0.6666666666666666, 2.0, 5.0)
    """
    returns, first = np.asarray(returns, dtype=np.float64), np.asarray(first_would_stop)
    if returns.shape != first.shape or returns.ndim != 1 or returns.size == 0:
        raise ValueError(f"returns and first_would_stop must be equal non-empty 1-D, got {returns.shape}, {first.shape}")
    cut = first >= 0
    metrics = {f"{prefix}would_cut_fraction": float(cut.mean())}
    if cut.any():
        metrics[f"{prefix}would_cut_return"] = float(returns[cut].mean())
        metrics[f"{prefix}would_cut_step"] = float(np.sort(first[cut])[(cut.sum() - 1) // 2])
    if (~cut).any():
        metrics[f"{prefix}kept_return"] = float(returns[~cut].mean())
    return metrics


@torch.no_grad()
def play_episode(env: EnvBase, actor, max_steps: int, shadow: LEAST | None = None) -> TensorDictBase:
    """One full episode with the deterministic actor, judged by ``shadow`` (a shadow LEAST) when given.

    The judgement runs under the same deterministic exploration as the episode, so the value hook
    sees the actions the evaluated policy would take.
    """
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(max_steps, actor, auto_cast_to_device=True, break_when_any_done=True)
        if shadow is not None:
            rollout.set(("next", *LEAST_KEYS.would_stop), shadow.judge(rollout))
    return rollout


@torch.no_grad()
def evaluate(
    env: EnvBase,
    actor,
    episodes: int,
    max_steps: int,
    env_name: str,
    log_dir: str | os.PathLike | None = None,
    frames: int | None = None,
    shadow: LEAST | None = None,
) -> dict[str, float]:
    """Plays ``episodes`` full episodes with the deterministic actor; returns ``eval/...`` metrics.

    Each episode runs until done (termination or the env's time limit). With ``shadow``, a
    shadow view of the training LEAST (:meth:`~torchrl_least.LEAST.shadow_view`, which never
    cuts), each finished episode is judged with the training rule and reflection sets
    (:meth:`~torchrl_least.LEAST.judge`, in one batched pass), and so is an episode whose env
    carries a shadow transform (its ``("least", "would_stop")``): the metrics then tell whether
    the rule flags the episodes that end poorly: ``eval/would_cut_fraction`` (the share of the
    episodes LEAST would have cut), ``eval/would_cut_return`` and ``eval/kept_return`` (the
    mean full return of those it would have cut and of the others; absent when none) and
    ``eval/would_cut_step`` (the median step of the first would-stop). On the mazes the
    paper's normalized score (0-100) of the final position, the success rate and the final
    shortest-path distance to the goal (``eval/final_distance``, in cells) are added, and with
    ``log_dir`` each episode's final ``(x, y)`` is appended to ``<log_dir>/eval_positions.csv``
    (the report's final-position heatmaps).

    Args:
        env: the evaluation env (built fresh, never with a cutting LEAST), unbatched.
        actor: the policy without exploration noise.
        episodes: how many episodes to average.
        max_steps: rollout cap (the env's time limit).
        env_name: the task, to know whether it is a maze.
        log_dir: the run folder to append the mazes' final positions to; ``None``: not saved.
        frames: the training frames of this evaluation (the positions file's first column).
        shadow: the LEAST transform (a shadow view of the training one) that judges the episodes.
    """
    if log_dir is not None and frames is None:
        raise ValueError("frames must be given with log_dir: it is the positions file's first column")
    start = time.perf_counter()
    returns, lengths, finals = [], [], []
    successes, first_would_stop = [], []
    maze = ENV_PRESETS.get(env_name)
    for _ in range(episodes):
        rollout = play_episode(env, actor, max_steps, shadow)
        returns.append(rollout["next", "reward"].sum())
        lengths.append(rollout.shape[-1])
        first = first_would_stop_step(rollout)
        if first is not None:
            first_would_stop.append(first)
        if maze is not None and maze.kind == "pointmaze":
            from torchrl_least.envs import POSITION_KEY, SUCCESS_KEY

            finals.append(rollout["next", POSITION_KEY][-1].cpu())
            successes.append(rollout["next", SUCCESS_KEY].any())
    metrics = {
        "eval/episode_return": float(torch.stack(returns).mean()),
        "eval/episode_length": sum(lengths) / len(lengths),
        "eval/time": time.perf_counter() - start,
    }
    if first_would_stop:
        metrics.update(shadow_metrics(torch.stack(returns).cpu().numpy(), np.array(first_would_stop)))
    if finals:
        from torchrl_least.envs import maze_distance, normalized_score

        positions = torch.stack(finals)
        distances = maze_distance(positions, maze.env_id)
        metrics["eval/normalized_score"] = float(normalized_score(distances, maze.env_id).mean())
        metrics["eval/success"] = float(torch.stack(successes).float().mean())
        metrics["eval/final_distance"] = float(distances.mean())
        if log_dir is not None:
            append_eval_positions(Path(log_dir) / EVAL_POSITIONS_FILE, frames, positions)
    return metrics


def append_eval_positions(path: str | os.PathLike, frames: int, positions) -> Path:
    """Appends one evaluation's final positions to ``path`` as ``frames,episode,x,y`` rows.

    Rows already there at ``frames`` or later are dropped first: they were written by a run
    killed after its last checkpoint, whose evaluations the resumed run plays again.

    Args:
        path: the CSV file (created with a header if missing).
        frames: the training frames of the evaluation.
        positions: ``(episodes, 2)`` final ``(x, y)`` (tensor or array).
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions must have shape (episodes, 2), got {positions.shape}")
    path = Path(path)
    header = ["frames", "episode", "x", "y"]
    rows = []
    if path.exists():
        with open(path, newline="") as file:
            rows = [row for row in csv.reader(file) if row and row[0] != header[0] and int(row[0]) < frames]
    rows += [[str(frames), str(episode), repr(float(x)), repr(float(y))] for episode, (x, y) in enumerate(positions)]
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        writer.writerows(rows)
    os.replace(tmp, path)
    return path
