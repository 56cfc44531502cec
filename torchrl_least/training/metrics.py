"""What a recipe logs: per-batch training and LEAST metrics, deterministic evaluation, and diagnostics.

:class:`BatchMetrics` accumulates tensors only (sums and counts, no ``.item()``, no boolean
indexing), so the training loop never waits on the device; :meth:`BatchMetrics.compute` turns the
window into numbers once every ``logger.log_every`` batches.

The report (``python -m torchrl_least.report``) also reads what the diagnostics here write into
the run folder: the critic's fraction of active units (:func:`critic_fau`, logged as
``train/critic_fau`` at each evaluation), the mazes' final evaluation positions
(:data:`EVAL_POSITIONS_FILE`, written by :func:`evaluate`) and the Q̂ / TD-error snapshots of the
last collected transitions (:class:`ReplaySnapshot`).
"""

from __future__ import annotations

import csv
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.record.loggers import Logger

from torchrl_least import LEAST, LEAST_KEYS
from torchrl_least.training.presets import ENV_PRESETS

__all__ = [
    "EVAL_POSITIONS_FILE",
    "FAU_ACTIVATIONS",
    "SNAPSHOT_CAPACITY",
    "SNAPSHOT_GLOB",
    "BatchMetrics",
    "LossMeter",
    "ReplaySnapshot",
    "Throughput",
    "append_eval_positions",
    "critic_fau",
    "evaluate",
    "first_would_stop_step",
    "fraction_active_units",
    "shadow_metrics",
    "histogram_median",
    "least_counters",
    "log_metrics",
    "make_replay_snapshot",
    "next_multiple",
    "snapshot_path",
]

EVAL_POSITIONS_FILE = "eval_positions.csv"
"""``<log_dir>/`` file of the mazes' final evaluation positions: a ``frames,episode,x,y`` row per episode."""

SNAPSHOT_CAPACITY = 100_000
"""Transitions a :class:`ReplaySnapshot` keeps (at most the replay buffer's size)."""

FAU_SAMPLES = 256
"""Replay transitions :func:`critic_fau` runs the critic on."""

FAU_ACTIVATIONS = (nn.ReLU, nn.LeakyReLU, nn.ELU)
"""Activations whose output is positive exactly where the unit's input is: the units FAU counts."""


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
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout = env.rollout(max_steps, actor, auto_cast_to_device=True, break_when_any_done=True)
            returns.append(rollout["next", "reward"].sum())
            lengths.append(rollout.shape[-1])
            if shadow is not None:
                rollout.set(("next", *LEAST_KEYS.would_stop), shadow.judge(rollout))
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


# -- critic diagnostics -------------------------------------------------------------------------
@torch.no_grad()
def fraction_active_units(
    module: nn.Module,
    inputs,
    *,
    scope: nn.Module | None = None,
    activation_types: tuple[type[nn.Module], ...] = (nn.ReLU,),
) -> float:
    """The fraction of active units (FAU): hidden units with a positive activation, pooled.

    Why: the paper (Appendix "Measurement", after Ma et al., 2023) tracks a network's plasticity
    by ψ = Σₙ 1(aₙ(x) > 0) / N; a falling FAU means units that no longer respond to any input.
    One forward of ``module`` on ``inputs`` with a forward hook on every ``activation_types``
    module inside ``scope``; the count is pooled over the batch and all those layers.

    Args:
        module: the network to run.
        inputs: its input: a tensordict (a TensorDict module), a tensor, or a tuple of tensors.
        scope: the sub-module whose activations are counted (default: ``module``), e.g. one
            head of a twin critic.
        activation_types: the activation modules whose outputs are the units.

    Returns:
        A float in ``[0, 1]``.

    Examples:
        >>> net = nn.Sequential(nn.Linear(1, 2), nn.ReLU(), nn.Linear(2, 1))
        >>> with torch.no_grad():
        ...     _ = net[0].weight.copy_(torch.tensor([[1.0], [-1.0]])), net[0].bias.zero_()
        >>> fraction_active_units(net, torch.tensor([[1.0], [2.0]]))  # unit 1 on, unit 2 off
        0.5
    """
    scope = module if scope is None else scope
    layers = [layer for layer in scope.modules() if isinstance(layer, activation_types)]
    if not layers:
        names = [cls.__name__ for cls in activation_types]
        raise ValueError(f"scope has no activation module of type {names}: FAU counts their outputs")
    counts: list[tuple[torch.Tensor, int]] = []

    def count(_module, _inputs, output):
        counts.append(((output > 0).sum(), output.numel()))

    handles = [layer.register_forward_hook(count) for layer in layers]
    try:
        module(*inputs) if isinstance(inputs, tuple) else module(inputs)
    finally:
        for handle in handles:
            handle.remove()
    total = sum(numel for _, numel in counts)
    if total == 0:
        raise ValueError("module ran none of the activation modules in scope on these inputs")
    return float(torch.stack([active for active, _ in counts]).sum()) / total


@torch.no_grad()
def critic_fau(loss_module, replay_buffer, max_samples: int = FAU_SAMPLES) -> dict[str, float]:
    """``{"train/critic_fau": ψ}``: the FAU of the first critic of ``loss_module`` on replay transitions.

    The first critic of the ensemble runs with its live parameters in eval mode (no dropout)
    on up to ``max_samples`` transitions of a replay sample drawn with a forked RNG, so the
    training's random stream is the same with and without this diagnostic. Its units are the
    outputs of its ReLU-like activations (:data:`FAU_ACTIVATIONS`, positive = active); a critic
    with none (``network.activation=tanh``) gives ``{}``. DrQ-v2 (a loss with an ``encoder``):
    the pixels are encoded first (no augmentation) and the units are those of Q1, the first of
    its twin heads.

    Args:
        loss_module: a TorchRL TD3 / SAC / REDQ loss or the DrQ-v2 loss.
        replay_buffer: anything with a ``sample()`` returning a batch of transitions.
        max_samples: the batch is cut to this many transitions.
    """
    critic = loss_module.qvalue_network
    scope = getattr(getattr(critic, "module", None), "q1", critic)  # DrQ-v2's twin critic: Q1 only
    if not any(isinstance(layer, FAU_ACTIVATIONS) for layer in scope.modules()):
        return {}
    params = loss_module.qvalue_network_params
    if params.batch_dims:
        params = params[0]  # the ensemble's parameters are stacked along a first dimension
    # The sample's random draws (CPU, or the GPU of a CUDA storage) must not shift the training's stream.
    cuda = list(range(torch.cuda.device_count())) if torch.cuda.is_initialized() else []
    with torch.random.fork_rng(devices=cuda):
        batch = replay_buffer.sample()
    batch = batch.reshape(-1)[:max_samples].to(params.device)
    encoder = getattr(loss_module, "encoder", None)
    if encoder is not None:
        batch = encoder(batch)
    training = critic.training
    critic.eval()
    try:
        with params.to_module(critic):
            fau = fraction_active_units(
                critic, batch.select(*critic.in_keys), scope=scope, activation_types=FAU_ACTIVATIONS
            )
    finally:
        critic.train(training)
    return {"train/critic_fau": fau}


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


def make_replay_snapshot(cfg, least: LEAST | None, loss_module, frames_done: int = 0) -> ReplaySnapshot:
    """The run's :class:`ReplaySnapshot` for ``cfg.logger.snapshot_frames`` (nothing pending if empty).

    With LEAST the batches carry Q̂ and G; without it (vanilla) a value hook on ``loss_module``
    computes them, built only when a snapshot is asked for.
    """
    frames = list(cfg.logger.get("snapshot_frames") or [])
    hook = None
    if least is None and frames:
        hook = _value_hook(loss_module, cfg.least.get("q_reduction", "min"))
    capacity = min(SNAPSHOT_CAPACITY, int(cfg.replay_buffer.size))
    return ReplaySnapshot(cfg.logger.log_dir, frames, capacity=capacity, value_hook=hook, frames_done=frames_done)


def _value_hook(loss_module, reduction: str):
    """LEAST's value hook on a recipe's loss: TorchRL's TD3 / SAC / REDQ losses, or DrQ-v2's."""
    from torchrl_least.drqv2.loss import DrQv2Loss

    if isinstance(loss_module, DrQv2Loss):
        from torchrl_least.drqv2.hook import make_drqv2_value_hook

        return make_drqv2_value_hook(loss_module)
    from torchrl_least import LEASTValueHook

    return LEASTValueHook.from_loss(loss_module, reduction=reduction)
