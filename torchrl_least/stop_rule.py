"""LEAST's rule and its state on plain arrays: what the ``LEAST`` transform decides, without TorchRL.

:class:`StopRule` holds what the rule needs between steps (the reflection sets, the episodes in
progress, the noise window behind β, the cut-step histogram and the counters) and takes each
decision of ``docs/design.md`` §3 on NumPy arrays of the env batch: :meth:`StopRule.record` a
step's Q̂ and G, :meth:`StopRule.decide` whether to stop, :meth:`StopRule.finish` the episodes that
ended, :meth:`StopRule.advance` the frame count and the entropy resize. The transform
(:class:`~torchrl_least.LEAST`) wires it into an env step (keys, specs, resets, outputs) and
registers its tensors as buffers, so its ``state_dict`` is the transform's.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import torch
from torch import Tensor

from torchrl_least.functional import CLIP_MODES, STATISTICS, check_omega_band, rule_threshold, stop_decision
from torchrl_least.reflection_set import ReflectionSet, _check_positive_int

__all__ = ["LEASTCounters", "StopRule"]


@dataclasses.dataclass
class LEASTCounters:
    """The rule's scalar state: plain ints and floats, cheap to update every step.

    Saved by ``LEAST.state_dict()`` (through ``get_extra_state``).
    """

    frames_seen: int = 0
    episodes_seen: int = 0
    num_cuts: int = 0
    frames_to_time_limit: int = 0  # an upper bound on the frames cuts saved: L − 1 − i per cut
    num_would_cut: int = 0  # shadow mode: finished episodes the rule would have cut
    num_nonfinite: int = 0
    entropy_baseline: float | None = None
    last_entropy: float = math.nan
    next_entropy_frame: int = 0
    window_filled: int = 0  # how many of the noise window's slots hold an episode
    window_index: int = 0  # the slot the next finished episode goes into


class StopRule:
    """The state and decisions of LEAST on arrays (``docs/design.md`` §3); the arguments are ``LEAST``'s.

    Examples:
        >>> import numpy as np
        >>> rule = StopRule(max_episode_steps=4, init_episodes=1, entropy_gamma=None, early_step=2)
        >>> rule.allocate(1)
        >>> for step in range(4):  # one episode of four steps: Q̂ 1, G 1 at every step
        ...     finite = rule.record(np.array([step]), np.ones((2, 1), np.float32))
        >>> rule.finish(np.array([True]), np.array([3]), np.array([False]))
        >>> rule.active, rule.threshold(np.array([0]), np.array([0.1]), np.array([1.0])).round(2)
        (True, array([0.5]))
    """

    def __init__(
        self, *, max_episode_steps: int, start_frames: int = 0, init_episodes: int = 150,
        max_episodes: int | None = None, omega_scale: float = 0.5, statistic: str = "median",
        use_td_weight: bool = True, clip: str = "band", omega_band=(0.25, 0.75), entropy_gamma: float | None = 0.05,
        entropy_every: int = 1000, resize_step: int = 10, entropy_baseline: float | None = None,
        entropy_bins: int = 32, noise_window: int = 50, early_step: int = 500, shadow: bool = False,
        shadow_drives_noise: bool = False,
    ) -> None:
        _check_positive_int("max_episode_steps", max_episode_steps)
        _check_positive_int("init_episodes", init_episodes)
        if max_episodes is None:
            max_episodes = init_episodes if entropy_gamma is None else 2 * init_episodes
        _check_positive_int("max_episodes", max_episodes)
        if init_episodes > max_episodes:
            raise ValueError(f"init_episodes must be <= max_episodes, got init_episodes={init_episodes} "
                             f"and max_episodes={max_episodes}")
        if isinstance(start_frames, bool) or not isinstance(start_frames, int) or start_frames < 0:
            raise ValueError(f"start_frames must be a non-negative int, got {start_frames!r}")
        if not isinstance(omega_scale, (int, float)) or not math.isfinite(omega_scale) or omega_scale <= 0:
            raise ValueError(f"omega_scale must be a finite float > 0, got {omega_scale!r}")
        if statistic not in STATISTICS:
            raise ValueError(f"statistic must be one of {STATISTICS}, got {statistic!r}")
        if clip not in CLIP_MODES:
            raise ValueError(f"clip must be one of {CLIP_MODES}, got {clip!r}")
        if not isinstance(shadow, bool):
            raise ValueError(f"shadow must be a bool, got {shadow!r}")
        if not isinstance(shadow_drives_noise, bool) or (shadow_drives_noise and not shadow):
            raise ValueError(f"shadow_drives_noise must be a bool, True only with shadow=True, got "
                             f"shadow_drives_noise={shadow_drives_noise!r} and shadow={shadow!r}")
        if entropy_gamma is not None and (not math.isfinite(entropy_gamma) or entropy_gamma < 0):
            raise ValueError(f"entropy_gamma must be a float >= 0 or None, got {entropy_gamma!r}")
        _check_positive_int("entropy_every", entropy_every)
        _check_positive_int("resize_step", resize_step)
        if entropy_baseline is not None and (not math.isfinite(entropy_baseline) or entropy_baseline < 0):
            raise ValueError(f"entropy_baseline must be a float >= 0 or None, got {entropy_baseline!r}")
        if isinstance(entropy_bins, bool) or not isinstance(entropy_bins, int) or entropy_bins < 2:
            raise ValueError(f"entropy_bins must be an int >= 2, got {entropy_bins!r}")
        _check_positive_int("noise_window", noise_window)
        _check_positive_int("early_step", early_step)
        self.max_episode_steps, self.start_frames = max_episode_steps, start_frames
        self.omega_scale, self.statistic, self.use_td_weight = float(omega_scale), statistic, bool(use_td_weight)
        self.clip, self.omega_band, self.shadow = clip, check_omega_band(omega_band), shadow
        self.shadow_drives_noise = shadow_drives_noise
        self.entropy_gamma, self.entropy_every, self.entropy_bins = entropy_gamma, entropy_every, entropy_bins
        self.noise_window, self.early_step = noise_window, early_step
        self.source: StopRule | None = None  # the rule a shadow view judges with (its sets, its activity)
        self.reflection_set = ReflectionSet(max_episodes=max_episodes, max_episode_steps=max_episode_steps,
                                            init_episodes=init_episodes, resize_step=resize_step)
        # Whether each of the last `noise_window` episodes was cut before `early_step`.
        self.early_cut_window = torch.zeros(noise_window, dtype=torch.bool)
        # The step of each cut (shadow: each episode's first would-stop step), a histogram over [0, L).
        self.stop_step_counts = torch.zeros(max_episode_steps, dtype=torch.long)
        self.counters = LEASTCounters(entropy_baseline=entropy_baseline, next_entropy_frame=entropy_every)
        self.set_episodes(torch.full((2, 0, max_episode_steps), math.nan))
        self.warned_nonfinite = False
        self.stop_rate_cache: float | None = None
        self.active_latch = False

    # -- state ---------------------------------------------------------------------------------
    def allocate(self, num_envs: int) -> None:
        """Fresh in-progress episodes for ``num_envs`` envs."""
        self.set_episodes(torch.full((2, num_envs, self.max_episode_steps), math.nan))

    def set_episodes(self, traces: Tensor, return_sums: Tensor | None = None, first_stop: Tensor | None = None) -> None:
        """Adopts the in-progress state: ``traces`` ``(2, num_envs, L)`` (rows Q̂, G), each episode's
        return so far and the step the rule first said stop (-1: not yet); zeros / -1 when omitted."""
        num_envs = traces.shape[1]
        self.episode_traces = traces
        self.episode_return_sums = torch.zeros(num_envs, dtype=torch.float64) if return_sums is None else return_sums
        self.episode_first_stop = torch.full((num_envs,), -1, dtype=torch.long) if first_stop is None else first_stop
        # the hot path reads and writes them through NumPy views
        self.traces, self.return_sums = self.episode_traces.numpy(), self.episode_return_sums.numpy()
        self.first_stop, self.env_index = self.episode_first_stop.numpy(), np.arange(num_envs)

    def __getstate__(self) -> dict:
        # NumPy views pickle as copies: rebuild them from the tensors instead
        return {k: v for k, v in self.__dict__.items() if k not in ("traces", "return_sums", "first_stop", "env_index")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.set_episodes(self.episode_traces, self.episode_return_sums, self.episode_first_stop)

    @property
    def num_envs(self) -> int:
        return self.traces.shape[1]

    @property
    def active(self) -> bool:
        """Whether the rule may cut now (``start_frames`` seen, ``init_episodes`` stored); a view follows its source."""
        if self.source is not None:
            return self.source.active
        return (self.counters.frames_seen >= self.start_frames
                and self.reflection_set.num_stored >= self.reflection_set.init_episodes)

    @property
    def stop_rate(self) -> float:
        """β: fraction of the last ``noise_window`` finished episodes cut before ``early_step``."""
        if self.counters.window_filled == 0:
            return 0.0
        return self.early_cut_window[: self.counters.window_filled].float().mean().item()

    def stop_rate_value(self) -> float:
        """:attr:`stop_rate`, cached until an episode ends."""
        if self.stop_rate_cache is None:
            self.stop_rate_cache = self.stop_rate
        return self.stop_rate_cache

    # -- one step --------------------------------------------------------------------------------
    def clear(self, envs) -> None:
        """Drops the episodes in progress of ``envs`` (an index, mask or slice)."""
        self.traces[:, envs] = math.nan
        self.return_sums[envs] = 0.0
        self.first_stop[envs] = -1

    def record(self, step: np.ndarray, values: np.ndarray, reward: np.ndarray | None = None) -> bool:
        """Stores a step's Q̂ and G (``values[:2]``, non-finite pairs set to NaN in place) and its reward.

        Returns whether every value was finite. ``reward=None``: the returns become unknown (NaN).
        """
        finite = np.isfinite(values[:2])
        all_finite = bool(finite.all())
        if not all_finite:
            # A step whose Q̂ or G is not finite carries no information: both are dropped (stored
            # as NaN, ignored by the statistics), and a NaN Q̂ never cuts.
            nonfinite = ~finite.all(0)
            self.count_nonfinite(int(nonfinite.sum()))
            values[:2, nonfinite] = math.nan
        try:
            self.traces[:, self.env_index, step] = values[:2]
        except IndexError:
            raise ValueError(
                f"an episode reached step {int(step.max()) + 1} but max_episode_steps={self.max_episode_steps}: "
                f"set StepCounter(max_steps={self.max_episode_steps}) or raise max_episode_steps."
            ) from None
        if reward is None:
            self.return_sums[:] = math.nan
        else:
            np.add(self.return_sums, reward, out=self.return_sums)
        return all_finite

    def decide(self, step: np.ndarray, values: np.ndarray, going_on: np.ndarray) -> np.ndarray:
        """Whether the rule says stop per env (Q̂ < τ); writes τ into ``values[2]`` (NaN while inactive).

        ``going_on`` marks the envs whose episode would continue after this step: only those can
        be stopped. An episode that terminates or reaches its time limit here ended by itself, so
        it is never a cut (nor a would-cut), whatever Q̂ is; its τ is still written.
        """
        if not (self.active_latch or self.active):
            values[2] = math.nan
            return np.zeros(self.num_envs, dtype=bool)
        if self.source is None:
            self.active_latch = True  # once active, always active; a view follows its source
        values[2] = self.threshold(step, values[0], values[1])
        decision = (values[0] < values[2]) & going_on  # Q̂ is finite or NaN here, and NaN never cuts
        if decision.any():
            self.first_stop[:] = np.where(decision & (self.first_stop < 0), step, self.first_stop)
        return decision

    def count_cuts(self, stopped: np.ndarray, step: np.ndarray) -> None:
        self.counters.num_cuts += int(stopped.sum())
        self.counters.frames_to_time_limit += int((self.max_episode_steps - 1 - step[stopped]).sum())

    def finish(self, finished: np.ndarray, step: np.ndarray, stopped: np.ndarray) -> None:
        """Pushes the episodes that ended this step and records whether each was cut early (β's window)."""
        envs = np.flatnonzero(finished)
        first_stop = self.first_stop[envs]
        flagged = first_stop[first_stop >= 0]
        if flagged.size:
            np.add.at(self.stop_step_counts.numpy(), flagged, 1)
            if self.shadow:
                self.counters.num_would_cut += int(flagged.size)
        if self.source is None:  # a shadow view never writes into the sets it shares
            traces = self.traces
            self.reflection_set.push(traces[0, envs], traces[1, envs], step[envs] + 1, self.return_sums[envs])
        self.clear(envs)
        if self.shadow_drives_noise:  # a would-cut counts for β as the cut it would have been
            early = (first_stop >= 0) & (first_stop < self.early_step)
        else:
            early = stopped[envs] & (step[envs] < self.early_step)
        counters, num_finished = self.counters, early.size
        counters.episodes_seen += num_finished
        slots = (counters.window_index + np.arange(num_finished)) % self.noise_window
        if num_finished > self.noise_window:
            slots, early = slots[-self.noise_window :], early[-self.noise_window :]
        self.early_cut_window.numpy()[slots] = early
        counters.window_index = (counters.window_index + num_finished) % self.noise_window
        counters.window_filled = min(counters.window_filled + num_finished, self.noise_window)
        self.stop_rate_cache = None

    def advance(self, num_envs: int) -> None:
        """Counts the step's frames and, every ``entropy_every`` frames, applies the entropy resize."""
        counters = self.counters
        counters.frames_seen += num_envs
        if self.entropy_gamma is not None and self.source is None and counters.frames_seen >= counters.next_entropy_frame:
            self.update_active_size()
            counters.next_entropy_frame = (counters.frames_seen // self.entropy_every + 1) * self.entropy_every

    # -- the maths -------------------------------------------------------------------------------
    def threshold(self, step: np.ndarray, q: np.ndarray, td_error: np.ndarray) -> np.ndarray:
        """τ per env from the reflection sets' statistics at ``step`` (``docs/design.md`` §3)."""
        q_center, q_min, q_max, td_error_center = self.reflection_set.statistics_table(step, self.statistic)
        return rule_threshold(q_center, q_min, q_max, td_error_center, td_error, omega_scale=self.omega_scale,
                              use_td_weight=self.use_td_weight, clip=self.clip, omega_band=self.omega_band)

    def judge(self, step: np.ndarray, values: np.ndarray, going_on: np.ndarray | None = None) -> np.ndarray:
        """The decisions for recorded ``(step, [Q̂, G])`` pairs with the sets as they are; changes nothing.

        ``going_on`` (default: every transition) marks the transitions after which the episode
        went on by itself; as in :meth:`decide`, no other transition is ever a stop.
        """
        if not (self.active and len(step)):
            return np.zeros(len(step), dtype=bool)
        if step.min() < 0 or step.max() >= self.max_episode_steps:
            raise ValueError(f"rollout has steps outside [1, {self.max_episode_steps}] in its next step count")
        decision = stop_decision(values[0], self.threshold(step, values[0], values[1]))
        return decision if going_on is None else decision & going_on

    def update_active_size(self) -> None:
        """The entropy rule (§3.2.3): grow the active set when B_Q's entropy rose past the baseline, shrink it when it fell."""
        if not self.active:
            return
        entropy = self.reflection_set.entropy(self.entropy_bins)
        self.counters.last_entropy = entropy
        if self.counters.entropy_baseline is None:
            self.counters.entropy_baseline = entropy
            return
        if entropy > (1 + self.entropy_gamma) * self.counters.entropy_baseline:
            self.reflection_set.resize(self.reflection_set.resize_step)
        elif entropy < self.counters.entropy_baseline / (1 + self.entropy_gamma):
            self.reflection_set.resize(-self.reflection_set.resize_step)

    def count_nonfinite(self, count: int) -> None:
        self.counters.num_nonfinite += count
        if not self.warned_nonfinite:
            self.warned_nonfinite = True
            warnings.warn(
                f"LEAST got a non-finite Q̂ or TD error ({count} env(s) this step); such steps never cut and are "
                "stored as NaN. The running count is LEAST.num_nonfinite.", RuntimeWarning, stacklevel=3,
            )
