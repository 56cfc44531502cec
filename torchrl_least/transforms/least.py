"""The LEAST transform: cut an episode when Q̂ falls below the adaptive per-step threshold."""

from __future__ import annotations

import math
import warnings
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_least.functional import (
    loss_ratio_weight,
    stop_decision,
    stop_threshold,
)
from torchrl_least.keys import LEAST_KEYS
from torchrl_least.reflection_set import ReflectionSet, _check_positive_int

__all__ = ["LEAST"]

_STATISTICS = ("median", "mean")


class LEAST(Transform):
    """Learn to stop (ICML 2025): truncate an episode whose Q̂ falls below an adaptive threshold.

    At every step the transform gets Q̂_i and G_i of the transition — from ``value_hook``
    (a :class:`~torchrl_least.LEASTValueHook`) or, with ``value_hook=None``, from the
    ``("least", "q")`` / ``("least", "td_error")`` entries an earlier transform wrote in the
    step's output — and, once active, cuts the episodes where ``Q̂_i < τ_i`` (Eq. 2 of
    the paper, see :func:`~torchrl_least.functional.stop_threshold`). The decision is
    vectorised over the env batch; partial resets are supported.

    A cut sets ``truncated`` and ``done``, never ``terminated``: the cut state is not
    absorbing, so value estimators must keep bootstrapping from it.

    Every finished episode (terminated, time-limit truncated or cut) is pushed into the
    :class:`~torchrl_least.ReflectionSet`. LEAST is *active* once it has seen
    ``start_frames`` frames and stored at least ``init_episodes`` episodes; before that
    nothing is cut but everything is recorded. Every ``entropy_every`` frames the active
    set grows or shrinks by ``resize_step`` episodes with the entropy rule of §3.2.3.
    β, the fraction of the last ``noise_window`` episodes cut before step
    ``early_step``, is written as ``("least", "stop_rate")`` at every step and reset for
    :class:`~torchrl_least.AdaptiveGaussianNoise` to read.

    The env must count steps: put a :class:`~torchrl.envs.StepCounter` before LEAST.

    Keys written in the step output (all declared in the observation spec):
    ``("least", "q")``, ``("least", "td_error")``, ``("least", "threshold")`` (NaN where
    inactive), ``("least", "stopped")``, ``("least", "stop_rate")``.

    A step with a non-finite Q̂ or G never cuts: it is counted in :attr:`num_nonfinite`,
    a warning is issued once, and both values are stored as NaN (ignored by the statistics).

    Args:
        value_hook: module writing ``("least", "q")`` and ``("least", "td_error")`` from a
            transition (root observation and action, ``("next", ...)`` reward,
            observation, terminated); ``None`` reads those keys from the step output.
        max_episode_steps: ``L``, the longest episode (the ``StepCounter``'s ``max_steps``).
        start_frames: frames (env steps summed over the batch) before LEAST may cut.
        init_episodes: ``K``, the initial (and smallest) active reflection-set size.
        max_episodes: capacity of the reflection sets (largest active size).
        omega_scale: the paper's "scale of loss ratio ω" (default 0.5).
        statistic: ``"median"`` (paper) or ``"mean"`` (ablation) for ε and the G center.
        use_td_weight: ``False`` gives the Q-only rule of Eq. 1 (τ = ε).
        clip_threshold: clip τ to the column's ``[min, max]`` of ``B_Q`` (Appendix B).
        entropy_gamma: γ of the entropy rule; ``None`` disables resizing.
        entropy_every: frames between two entropy measurements.
        resize_step: ``h``, episodes added or removed by one entropy decision.
        entropy_baseline: H̄; ``None`` takes the first entropy measured once active.
        entropy_bins: bins of the histogram whose entropy is measured.
        noise_window: ``m``, the episodes β is computed over.
        early_step: ``e``, a cut before this step counts as early for β.
        step_count_key, done_key, truncated_key, terminated_key: env keys.

    Examples:
        >>> from torchrl.envs import Compose, GymEnv, StepCounter, TransformedEnv
        >>> from torchrl_least import LEAST
        >>> env = TransformedEnv(
        ...     GymEnv("Pendulum-v1"),
        ...     Compose(StepCounter(200), LEAST(None, max_episode_steps=200, init_episodes=5)),
        ... )
        >>> sorted(env.observation_spec["least"].keys())
        ['q', 'stop_rate', 'stopped', 'td_error', 'threshold']
    """

    invertible = False

    def __init__(
        self,
        value_hook: TensorDictModuleBase | None,
        *,
        max_episode_steps: int,
        start_frames: int = 0,
        init_episodes: int = 150,
        max_episodes: int | None = None,
        omega_scale: float = 0.5,
        statistic: str = "median",
        use_td_weight: bool = True,
        clip_threshold: bool = True,
        entropy_gamma: float | None = 0.05,
        entropy_every: int = 1000,
        resize_step: int = 10,
        entropy_baseline: float | None = None,
        entropy_bins: int = 32,
        noise_window: int = 50,
        early_step: int = 500,
        step_count_key: NestedKey = "step_count",
        done_key: NestedKey = "done",
        truncated_key: NestedKey = "truncated",
        terminated_key: NestedKey = "terminated",
    ) -> None:
        super().__init__()
        if value_hook is not None:
            if not callable(value_hook):
                raise ValueError(f"value_hook must be a tensordict module or None, got {type(value_hook)}")
            missing = {LEAST_KEYS.q, LEAST_KEYS.td_error} - set(getattr(value_hook, "out_keys", ()))
            if missing:
                raise ValueError(
                    f"value_hook must write {LEAST_KEYS.q} and {LEAST_KEYS.td_error}; its out_keys "
                    f"{getattr(value_hook, 'out_keys', None)} miss {sorted(missing)}"
                )
        _check_positive_int("max_episode_steps", max_episode_steps)
        _check_positive_int("init_episodes", init_episodes)
        if max_episodes is None:
            max_episodes = init_episodes if entropy_gamma is None else 2 * init_episodes
        _check_positive_int("max_episodes", max_episodes)
        if init_episodes > max_episodes:
            raise ValueError(
                f"init_episodes must be <= max_episodes, got init_episodes={init_episodes} "
                f"and max_episodes={max_episodes}"
            )
        if isinstance(start_frames, bool) or not isinstance(start_frames, int) or start_frames < 0:
            raise ValueError(f"start_frames must be a non-negative int, got {start_frames!r}")
        if not isinstance(omega_scale, (int, float)) or not math.isfinite(omega_scale) or omega_scale <= 0:
            raise ValueError(f"omega_scale must be a finite float > 0, got {omega_scale!r}")
        if statistic not in _STATISTICS:
            raise ValueError(f"statistic must be one of {_STATISTICS}, got {statistic!r}")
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

        self.value_hook = value_hook
        self.max_episode_steps = max_episode_steps
        self.start_frames = start_frames
        self.omega_scale = float(omega_scale)
        self.statistic = statistic
        self.use_td_weight = bool(use_td_weight)
        self.clip_threshold = bool(clip_threshold)
        self.entropy_gamma = entropy_gamma
        self.entropy_every = entropy_every
        self.entropy_bins = entropy_bins
        self.noise_window = noise_window
        self.early_step = early_step
        self.step_count_key = step_count_key
        self.done_key = done_key
        self.truncated_key = truncated_key
        self.terminated_key = terminated_key

        self.reflection_set = ReflectionSet(
            max_episodes=max_episodes,
            max_episode_steps=max_episode_steps,
            init_episodes=init_episodes,
            resize_step=resize_step,
        )
        # In-progress episodes, (2, num_envs, L): row 0 Q̂, row 1 G. Sized at the first reset.
        self.register_buffer("episode_traces", torch.full((2, 0, max_episode_steps), math.nan))
        # Whether each of the last `noise_window` episodes was cut before `early_step`.
        self.register_buffer("early_cut_window", torch.zeros(noise_window, dtype=torch.bool))

        # Counters: plain ints (cheap in the hot path), saved through get_extra_state.
        self.frames_seen = 0
        self.episodes_seen = 0
        self.num_cuts = 0
        self.frames_saved = 0
        self.num_nonfinite = 0
        self.entropy_baseline = entropy_baseline
        self.last_entropy = math.nan
        self.next_entropy_frame = entropy_every
        self.window_filled = 0
        self.window_index = 0
        self._warned_nonfinite = False
        self._stop_rate_cache: Tensor | None = None

    # -- public state ------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        """Whether LEAST may cut now (``start_frames`` seen, ``init_episodes`` stored)."""
        return (
            self.frames_seen >= self.start_frames
            and self.reflection_set.num_stored >= self.reflection_set.init_episodes
        )

    @property
    def stop_rate(self) -> float:
        """β: fraction of the last ``noise_window`` finished episodes cut before ``early_step``."""
        if self.window_filled == 0:
            return 0.0
        return self.early_cut_window[: self.window_filled].float().mean().item()

    def get_extra_state(self) -> dict[str, Any]:
        return {
            name: getattr(self, name)
            for name in (
                "frames_seen", "episodes_seen", "num_cuts", "frames_saved", "num_nonfinite",
                "entropy_baseline", "last_entropy", "next_entropy_frame", "window_filled",
                "window_index",
            )
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        for name, value in state.items():
            setattr(self, name, value)
        self._stop_rate_cache = None

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # The in-progress traces are sized by the env batch, unknown at construction.
        traces = state_dict.get(prefix + "episode_traces")
        if traces is not None and traces.shape != self.episode_traces.shape:
            self.episode_traces = torch.empty_like(traces, device=self.episode_traces.device)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # -- specs ---------------------------------------------------------------------------------
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.step_count_key not in observation_spec.keys(True, True):
            raise ValueError(
                f"LEAST needs the intra-episode step, but the env has no {self.step_count_key!r} "
                f"entry: put StepCounter(max_steps={self.max_episode_steps}) before LEAST."
            )
        shape = (*observation_spec.shape, 1)
        device = observation_spec.device
        float_spec = Unbounded(shape=shape, dtype=torch.float32, device=device)
        observation_spec[LEAST_KEYS.q[0]] = Composite(
            {
                LEAST_KEYS.q[1]: float_spec,
                LEAST_KEYS.td_error[1]: float_spec.clone(),
                LEAST_KEYS.threshold[1]: float_spec.clone(),
                LEAST_KEYS.stopped[1]: Categorical(2, shape=shape, dtype=torch.bool, device=device),
                LEAST_KEYS.stop_rate[1]: Bounded(0.0, 1.0, shape=shape, dtype=torch.float32, device=device),
            },
            shape=observation_spec.shape,
            device=device,
        )
        return observation_spec

    def transform_done_spec(self, done_spec: Composite) -> Composite:
        for key in (self.done_key, self.truncated_key):
            if key not in done_spec.keys(True, True):
                raise ValueError(
                    f"LEAST cuts by setting {self.truncated_key!r} and {self.done_key!r}, but the env's "
                    f"done spec has no {key!r}: put StepCounter(max_steps={self.max_episode_steps}) before LEAST."
                )
        return done_spec

    # -- env hooks -----------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if self.step_count_key not in tensordict_reset.keys(True, True):
            raise ValueError(
                f"LEAST needs {self.step_count_key!r} in the env output: put "
                f"StepCounter(max_steps={self.max_episode_steps}) before LEAST."
            )
        batch_shape = tensordict_reset.batch_size
        num_envs = batch_shape.numel()
        if self.episode_traces.shape[1] != num_envs:
            self.episode_traces = torch.full(
                (2, num_envs, self.max_episode_steps), math.nan, device=self.episode_traces.device
            )
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            self.episode_traces.fill_(math.nan)
        else:
            # An episode that ends with done was stored at its last step; what remains is
            # an unfinished episode the caller abandoned, so it is dropped.
            self.episode_traces[:, reset.reshape(num_envs).to(self.episode_traces.device)] = math.nan
        nan = torch.full((*batch_shape, 1), math.nan, device=tensordict_reset.device)
        self._write_outputs(
            tensordict_reset, q=nan, td_error=nan, threshold=nan,
            stopped=torch.zeros(nan.shape, dtype=torch.bool, device=nan.device),
        )
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        batch_shape = next_tensordict.batch_size
        num_envs = batch_shape.numel()
        out_device = next_tensordict.device
        if self.value_hook is not None:
            transition = tensordict.exclude("next")
            transition.set("next", next_tensordict)
            transition = self.value_hook(transition)
            q, td_error = transition[LEAST_KEYS.q], transition[LEAST_KEYS.td_error]
        else:
            try:
                q, td_error = next_tensordict[LEAST_KEYS.q], next_tensordict[LEAST_KEYS.td_error]
            except KeyError as err:
                raise KeyError(
                    f"LEAST has no value_hook, so it reads {LEAST_KEYS.q} and {LEAST_KEYS.td_error} "
                    "from the step output, and they are missing: pass value_hook=LEASTValueHook(...) "
                    "or add a transform that writes them before LEAST."
                ) from err
        device = self.episode_traces.device
        values = torch.stack([q.reshape(num_envs), td_error.reshape(num_envs)]).to(device, torch.float32)
        # A step whose Q̂ or G is not finite carries no information: both are dropped
        # (stored as NaN, ignored by the statistics), and a NaN Q̂ never cuts.
        nonfinite = ~torch.isfinite(values).all(0)
        if nonfinite.any():
            self._count_nonfinite(int(nonfinite.sum()))
            values = values.masked_fill(nonfinite, math.nan)
        step = next_tensordict[self.step_count_key].reshape(num_envs).to(device) - 1
        if int(step.max()) >= self.max_episode_steps:
            raise ValueError(
                f"an episode reached step {int(step.max()) + 1} but max_episode_steps="
                f"{self.max_episode_steps}: set StepCounter(max_steps={self.max_episode_steps}) "
                "or raise max_episode_steps."
            )
        if self.episode_traces.shape[1] != num_envs:
            raise RuntimeError("LEAST saw a step before any reset: reset the env first.")
        env_index = torch.arange(num_envs, device=device)
        self.episode_traces[:, env_index, step] = values

        if self.active:
            threshold = self._threshold(step, values[0], values[1])
            stopped = stop_decision(values[0], threshold)
        else:
            threshold = torch.full((num_envs,), math.nan, device=device)
            stopped = torch.zeros(num_envs, dtype=torch.bool, device=device)

        done = next_tensordict[self.done_key].reshape(num_envs).to(device)
        if stopped.any():
            stopped_out = stopped.view(*batch_shape, 1).to(out_device)
            for key in (self.truncated_key, self.done_key):
                next_tensordict.set(key, next_tensordict[key] | stopped_out)
            num_cut = int(stopped.sum())
            self.num_cuts += num_cut
            self.frames_saved += int((self.max_episode_steps - 1 - step[stopped]).sum())
            done = done | stopped
        if done.any():
            self._store_finished(done, step, stopped)

        self.frames_seen += num_envs
        if self.entropy_gamma is not None and self.frames_seen >= self.next_entropy_frame:
            self._update_active_size()
            self.next_entropy_frame = (self.frames_seen // self.entropy_every + 1) * self.entropy_every

        shape = (*batch_shape, 1)
        self._write_outputs(
            next_tensordict,
            q=values[0].view(shape),
            td_error=values[1].view(shape),
            threshold=threshold.view(shape),
            stopped=stopped.view(shape),
        )
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "LEAST decides inside an env step; use it in a TransformedEnv, not on stored data."
        )

    # -- internals -----------------------------------------------------------------------------
    def _threshold(self, step: Tensor, q: Tensor, td_error: Tensor) -> Tensor:
        stats = self.reflection_set.statistics(step, self.statistic)
        omega = (
            loss_ratio_weight(stats.td_error_center, td_error, self.omega_scale)
            if self.use_td_weight
            else None
        )
        if self.clip_threshold:
            return stop_threshold(stats.q_center, omega, stats.q_min, stats.q_max)
        return stop_threshold(stats.q_center, omega)

    def _store_finished(self, done: Tensor, step: Tensor, stopped: Tensor) -> None:
        finished = done.nonzero().squeeze(-1)
        traces = self.episode_traces[:, finished]
        self.reflection_set.push(traces[0], traces[1], step[finished] + 1)
        self.episode_traces[:, finished] = math.nan
        early = (stopped & (step < self.early_step))[finished]
        num_finished = early.numel()
        self.episodes_seen += num_finished
        slots = (self.window_index + torch.arange(num_finished, device=early.device)) % self.noise_window
        if num_finished > self.noise_window:
            slots, early = slots[-self.noise_window :], early[-self.noise_window :]
        self.early_cut_window[slots] = early
        self.window_index = (self.window_index + num_finished) % self.noise_window
        self.window_filled = min(self.window_filled + num_finished, self.noise_window)
        self._stop_rate_cache = None

    def _update_active_size(self) -> None:
        if not self.active:
            return
        entropy = float(self.reflection_set.entropy(self.entropy_bins))
        self.last_entropy = entropy
        if self.entropy_baseline is None:
            self.entropy_baseline = entropy
            return
        if entropy > (1 + self.entropy_gamma) * self.entropy_baseline:
            self.reflection_set.resize(self.reflection_set.resize_step)
        elif entropy < self.entropy_baseline / (1 + self.entropy_gamma):
            self.reflection_set.resize(-self.reflection_set.resize_step)

    def _count_nonfinite(self, count: int) -> None:
        self.num_nonfinite += count
        if not self._warned_nonfinite:
            self._warned_nonfinite = True
            warnings.warn(
                f"LEAST got a non-finite Q̂ or TD error ({count} env(s) this step); such steps "
                "never cut and are stored as NaN. The running count is LEAST.num_nonfinite.",
                RuntimeWarning,
                stacklevel=2,
            )

    def _stop_rate_tensor(self) -> Tensor:
        cache = getattr(self, "_stop_rate_cache", None)
        if cache is None:
            cache = torch.tensor(self.stop_rate, dtype=torch.float32)
            self._stop_rate_cache = cache
        return cache

    def _write_outputs(
        self, tensordict: TensorDictBase, *, q: Tensor, td_error: Tensor, threshold: Tensor, stopped: Tensor
    ) -> None:
        device = tensordict.device
        shape = q.shape
        stop_rate = self._stop_rate_tensor().to(device).expand(shape)
        tensordict.set(LEAST_KEYS.q, q.to(device))
        tensordict.set(LEAST_KEYS.td_error, td_error.to(device))
        tensordict.set(LEAST_KEYS.threshold, threshold.to(device))
        tensordict.set(LEAST_KEYS.stopped, stopped.to(device))
        tensordict.set(LEAST_KEYS.stop_rate, stop_rate)

    def __repr__(self) -> str:
        rs = self.reflection_set
        return (
            f"{type(self).__name__}(max_episode_steps={self.max_episode_steps}, "
            f"start_frames={self.start_frames}, active={self.active}, stored={rs.num_stored}, "
            f"active_size={rs.active_size}/{rs.max_episodes}, cuts={self.num_cuts}, "
            f"stop_rate={self.stop_rate:.3f})"
        )
