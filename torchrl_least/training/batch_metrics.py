"""Per-batch training and LEAST metrics, loss and throughput meters, and logging them.

:class:`BatchMetrics` accumulates tensors only (sums and counts, no ``.item()``, no boolean
indexing), so the training loop never waits on the device; :meth:`BatchMetrics.compute` turns the
window into numbers once every ``logger.log_every`` batches.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.record.loggers import Logger

from torchrl_least import LEAST, LEAST_KEYS

__all__ = [
    "BatchMetrics",
    "LossMeter",
    "Throughput",
    "histogram_median",
    "least_counters",
    "log_metrics",
    "next_multiple",
]

class BatchMetrics:
    """Training metrics of the collected batches since the last :meth:`compute`.

    Logged names (all over the window of batches):

    - ``train/episode_return``, ``train/episode_length``: mean over the episodes that ended
      (by termination, time limit or a LEAST cut); ``train/episodes``: how many ended.
    - ``train/sigma``: mean exploration σ of the policy-driven batches (written by the noise).
    - with LEAST: ``least/cuts`` (cuts per batch), ``least/cut_fraction`` (the share of the
      window's finished training episodes that LEAST cut), ``least/median_cut_step`` (the
      median intra-episode step of the window's cuts, 0-based), ``least/threshold`` (mean stop
      threshold τ over the steps where LEAST was active), ``least/stop_rate`` (β now),
      ``least/num_cuts``, ``least/frames_to_time_limit`` (frames from each cut to its time
      limit, summed: an *upper bound* on what the cuts saved, since a cut episode may have
      terminated sooner), ``least/episodes``, ``least/active``, ``least/active_size``
      (episodes in the active reflection set), ``least/entropy`` (its last H),
      ``least/num_nonfinite``. Frames per training episode are ``train/episode_length``.

    Args:
        least: the run's LEAST transform, ``None`` for a vanilla run.
    """

    def __init__(self, least: LEAST | None = None) -> None:
        self.least = least
        self._reset()

    def _reset(self) -> None:
        self.sums: dict[str, torch.Tensor] = {}
        self.batches = 0
        self.policy_batches = 0

    def state_dict(self) -> dict:
        """The window so far (a checkpoint mid-window resumes it: the next log is the same)."""
        return {"sums": {k: v.clone() for k, v in self.sums.items()}, "batches": self.batches,
                "policy_batches": self.policy_batches}

    def load_state_dict(self, state: dict) -> None:
        self.sums = {k: v.clone() for k, v in state["sums"].items()}
        self.batches, self.policy_batches = state["batches"], state["policy_batches"]

    def _add(self, name: str, value: torch.Tensor) -> None:
        value = value.detach().float()
        self.sums[name] = self.sums[name] + value if name in self.sums else value

    def update(self, batch: TensorDictBase, random_actions: bool = False) -> None:
        """Accumulates one collector batch.

        Args:
            batch: the collector's batch (any batch shape).
            random_actions: the batch was collected with random actions (warm-up): its σ is not
                the policy's and is left out.
        """
        next_td = batch["next"]
        done = next_td["done"].float()
        self._add("episodes", done.sum())
        self._add("return_sum", (next_td["episode_reward"] * done).sum())
        self._add("length_sum", (next_td["step_count"].float() * done).sum())
        if not random_actions and LEAST_KEYS.sigma in batch.keys(True):
            self._add("sigma_sum", batch[LEAST_KEYS.sigma].float().mean())
            self.policy_batches += 1
        if self.least is not None:
            stopped = next_td[LEAST_KEYS.stopped]
            self._add("cuts", stopped.sum())
            # a histogram of the cut steps: the window's median without a sync or a mask
            self._add("cut_steps", torch.bincount(
                (next_td["step_count"] - 1).reshape(-1).clamp_(0, self.least.max_episode_steps - 1),
                weights=stopped.reshape(-1).float(), minlength=self.least.max_episode_steps,
            ))
            threshold = next_td[LEAST_KEYS.threshold]
            finite = torch.isfinite(threshold)
            self._add("threshold_sum", torch.where(finite, threshold, 0.0).sum())
            self._add("threshold_count", finite.sum())
        self.batches += 1

    def compute(self) -> dict[str, float]:
        """The window's metrics as Python floats (the one sync point), then a fresh window (``{}`` if empty)."""
        if self.batches == 0:
            return {}
        cut_steps = self.sums.pop("cut_steps", None)
        sums = {name: float(value) for name, value in self.sums.items()}
        metrics: dict[str, float] = {}
        episodes = sums.get("episodes", 0.0)
        if episodes > 0:
            metrics["train/episode_return"] = sums["return_sum"] / episodes
            metrics["train/episode_length"] = sums["length_sum"] / episodes
        metrics["train/episodes"] = episodes
        if self.policy_batches:
            metrics["train/sigma"] = sums["sigma_sum"] / self.policy_batches
        least = self.least
        if least is not None:
            metrics["least/cuts"] = sums.get("cuts", 0.0) / max(self.batches, 1)
            if episodes > 0:
                metrics["least/cut_fraction"] = sums.get("cuts", 0.0) / episodes
            if sums.get("cuts", 0.0) > 0:
                metrics["least/median_cut_step"] = float(histogram_median(cut_steps.numpy()))
            if sums.get("threshold_count", 0.0) > 0:
                metrics["least/threshold"] = sums["threshold_sum"] / sums["threshold_count"]
            metrics.update(least_counters(least))
        self._reset()
        return metrics


def histogram_median(counts) -> int:
    """The lower median of the values a histogram counts (``counts[i]`` of value ``i``).

    Examples:
        >>> histogram_median([0, 2, 1, 1])  # values 1, 1, 2, 3
        1
    """
    counts = np.asarray(counts, dtype=np.float64)
    total = counts.sum()
    if total <= 0:
        raise ValueError("counts must hold at least one value")
    return int(np.searchsorted(np.cumsum(counts), total / 2))


def least_counters(least: LEAST) -> dict[str, float]:
    """The transform's own counters, as logged (``least/...``)."""
    # The last entropy of B_Q is no public attribute; it is part of the saved scalar state.
    entropy = least.get_extra_state().get("last_entropy")
    counters = {
        "least/stop_rate": float(least.stop_rate),
        "least/num_cuts": float(least.num_cuts),
        "least/frames_to_time_limit": float(least.frames_to_time_limit),
        "least/episodes": float(least.episodes_seen),
        "least/active": float(least.active),
        "least/active_size": float(least.reflection_set.num_active),
        "least/num_nonfinite": float(least.num_nonfinite),
    }
    if least.shadow:  # noise only: the episodes the rule would have cut (none is)
        counters["least/num_would_cut"] = float(least.num_would_cut)
    if entropy is not None and math.isfinite(entropy):  # measured every least.entropy_every frames
        counters["least/entropy"] = float(entropy)
    return counters


class LossMeter:
    """Per-key mean of the loss tensordicts of a window of updates, without a sync per update.

    Keys may differ between updates (TD3's actor loss comes every ``policy_update_delay``
    updates): each key is averaged over the updates that had it. The sums are added in place
    into one tensor per key: keeping every update's scalars instead would grow with the window
    and, through the allocator's fragmentation, leave the process' memory growing too.
    """

    def __init__(self) -> None:
        self.sums: dict[str, torch.Tensor] = {}
        self.counts: dict[str, int] = {}

    def state_dict(self) -> dict:
        """The window so far (a checkpoint mid-window resumes it: the next log is the same)."""
        return {"sums": {k: v.clone() for k, v in self.sums.items()}, "counts": dict(self.counts)}

    def load_state_dict(self, state: dict) -> None:
        self.sums = {k: v.clone() for k, v in state["sums"].items()}
        self.counts = dict(state["counts"])

    def add(self, losses: TensorDictBase) -> None:
        """Adds one update's (detached) losses."""
        for key, value in losses.items():
            total = self.sums.get(key)
            if total is None:
                self.sums[key] = value.detach().to(torch.float64).clone()
                self.counts[key] = 1
            else:
                total.add_(value.detach())
                self.counts[key] += 1

    def compute(self, prefix: str = "train/") -> dict[str, float]:
        """Per-key mean over the window, as floats, then a fresh window (``{}`` if empty)."""
        means = {f"{prefix}{key}": float(total.mean()) / self.counts[key] for key, total in self.sums.items()}
        self.sums, self.counts = {}, {}
        return means


class Throughput:
    """Wall-clock frames/s of collection plus training, with evaluation and checkpoints left out.

    Call :meth:`mark` at phase boundaries: the time since the previous mark goes to the named
    phase (``None`` drops it). ``time/fps`` is the window's frames over its collect + train time;
    :meth:`summary` gives ``time/training_fps`` over the training phase (batches the policy
    collected and updates followed: the random warm-up excluded), the figure
    ``benchmarks/throughput.py`` reads.
    """

    def __init__(self) -> None:
        self._last = time.perf_counter()
        self._window = {"collect": 0.0, "train": 0.0, "frames": 0}
        self._training = {"seconds": 0.0, "frames": 0}
        self._batch_seconds = 0.0

    def mark(self, phase: str | None) -> None:
        """Charges the time since the last mark to ``phase`` (``"collect"``, ``"train"`` or ``None``)."""
        now = time.perf_counter()
        if phase is not None:
            self._window[phase] += now - self._last
            self._batch_seconds += now - self._last
        self._last = now

    def count(self, frames: int, training_phase: bool) -> None:
        """Closes one batch of ``frames`` frames; ``training_phase``: the policy collected it and updates followed."""
        self._window["frames"] += frames
        if training_phase:
            self._training["seconds"] += self._batch_seconds
            self._training["frames"] += frames
        self._batch_seconds = 0.0

    def compute(self) -> dict[str, float]:
        """The window's ``time/...`` metrics, then a fresh window."""
        window = self._window
        seconds = window["collect"] + window["train"]
        metrics = {"time/collect": window["collect"], "time/train": window["train"]}
        if seconds > 0:
            metrics["time/fps"] = window["frames"] / seconds
        self._window = {"collect": 0.0, "train": 0.0, "frames": 0}
        return metrics

    def summary(self) -> dict[str, float]:
        """``time/training_fps`` and ``time/training_frames`` over the whole (this process') run."""
        training = self._training
        metrics = {"time/training_frames": float(training["frames"])}
        if training["seconds"] > 0:
            metrics["time/training_fps"] = training["frames"] / training["seconds"]
        return metrics


def next_multiple(frames: int, every: int) -> int | None:
    """The first multiple of ``every`` after ``frames`` (``None`` if ``every`` is 0: never).

    Examples:
        >>> next_multiple(2500, 1000), next_multiple(3000, 1000), next_multiple(5, 0)
        (3000, 4000, None)
    """
    return (frames // every + 1) * every if every > 0 else None


def log_metrics(logger: Logger | None, metrics: dict[str, float], step: int, pbar=None) -> None:
    """Sends ``metrics`` to ``logger`` at ``step`` (frames) and shows the main ones on the tqdm bar."""
    if not metrics:
        return
    if logger is not None:
        logger.log_metrics(metrics, step=step)
    if pbar is not None:
        shown = {
            name.split("/", 1)[1]: f"{metrics[name]:.4g}"
            for name in ("train/episode_return", "eval/episode_return", "least/cuts", "least/stop_rate", "time/fps")
            if name in metrics
        }
        if shown:
            pbar.set_postfix(shown, refresh=False)
