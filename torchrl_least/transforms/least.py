"""The LEAST transform: cut an episode when Q̂ falls below the adaptive per-step threshold."""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_least.functional import (
    CLIP_MODES,
    DEFAULT_OMEGA_BAND,
    STATISTICS,
    check_omega_band,
    rule_threshold,
    stop_decision,
)
from torchrl_least.keys import LEAST_KEYS
from torchrl_least.reflection_set import ReflectionSet, _check_positive_int

__all__ = ["LEAST", "LEASTCounters"]


@dataclasses.dataclass
class LEASTCounters:
    """The transform's scalar state: plain ints and floats, cheap to update every step.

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


class LEAST(Transform):
    """Learn to stop (ICML 2025): truncate an episode whose Q̂ falls below an adaptive threshold.

    At every step the transform gets Q̂_i and G_i of the transition — from ``value_hook``
    (a :class:`~torchrl_least.LEASTValueHook`) or, with ``value_hook=None``, from the
    ``("least", "q")`` / ``("least", "td_error")`` entries an earlier transform wrote in the
    step's output — and, once active, cuts the episodes where ``Q̂_i < τ_i`` (Eq. 2 of
    the paper with ω clipped to ``omega_band``, DESIGN §3; see
    :func:`~torchrl_least.functional.rule_threshold`). The decision is vectorised over the
    env batch; partial resets are supported.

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

    Shadow mode (``shadow=True``, DESIGN §2) takes the same decision at every step but
    never cuts: it writes it as ``("least", "would_stop")`` (declared in the spec in this
    mode only), fills its reflection sets as usual and keeps β at 0, so a user can watch
    what LEAST would do on a task before letting it cut. :meth:`shadow_view` gives a shadow
    transform that judges with *this* transform's reflection sets, read-only, and
    :meth:`judge` replays the rule on a recorded rollout in one batched pass: the recipes
    judge every evaluation episode that way, to see whether the rule flags the episodes
    that end poorly. Each finished episode's return (the sum of ``reward_key``) is stored beside its
    length, and :attr:`stop_step_counts` counts the step of every cut (shadow: of every
    episode's first would-stop step).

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
        clip: how τ is bounded: ``"band"`` (default) clips ω to ``omega_band``, so τ lies
            in ``[low·ε, high·ε]`` (``[ε/low, ε/high]`` for ε < 0); ``"column"`` clips τ to
            the step's ``[min, max]`` of ``B_Q`` (the first version's rule); ``"none"``.
        omega_band: ``(low, high)`` of the band, ``0 < low <= high`` (Appendix B's 0.25 / 0.75).
        entropy_gamma: γ of the entropy rule; ``None`` disables resizing.
        entropy_every: frames between two entropy measurements.
        resize_step: ``h``, episodes added or removed by one entropy decision.
        entropy_baseline: H̄; ``None`` takes the first entropy measured once active.
        entropy_bins: bins of the histogram whose entropy is measured.
        noise_window: ``m``, the episodes β is computed over.
        early_step: ``e``, a cut before this step counts as early for β.
        shadow: decide but never cut; write ``("least", "would_stop")``.
        step_count_key, done_key, truncated_key, terminated_key, reward_key: env keys.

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
        clip: str = "band",
        omega_band: tuple[float, float] = DEFAULT_OMEGA_BAND,
        entropy_gamma: float | None = 0.05,
        entropy_every: int = 1000,
        resize_step: int = 10,
        entropy_baseline: float | None = None,
        entropy_bins: int = 32,
        noise_window: int = 50,
        early_step: int = 500,
        shadow: bool = False,
        step_count_key: NestedKey = "step_count",
        done_key: NestedKey = "done",
        truncated_key: NestedKey = "truncated",
        terminated_key: NestedKey = "terminated",
        reward_key: NestedKey = "reward",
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
        if statistic not in STATISTICS:
            raise ValueError(f"statistic must be one of {STATISTICS}, got {statistic!r}")
        if clip not in CLIP_MODES:
            raise ValueError(f"clip must be one of {CLIP_MODES}, got {clip!r}")
        omega_band = check_omega_band(omega_band)
        if not isinstance(shadow, bool):
            raise ValueError(f"shadow must be a bool, got {shadow!r}")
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
        self.clip = clip
        self.omega_band = omega_band
        self.shadow = shadow
        self.entropy_gamma = entropy_gamma
        self.entropy_every = entropy_every
        self.entropy_bins = entropy_bins
        self.noise_window = noise_window
        self.early_step = early_step
        self.step_count_key = step_count_key
        self.done_key = done_key
        self.truncated_key = truncated_key
        self.terminated_key = terminated_key
        self.reward_key = reward_key
        self._source: LEAST | None = None  # the transform a shadow view judges with

        self.reflection_set = ReflectionSet(
            max_episodes=max_episodes,
            max_episode_steps=max_episode_steps,
            init_episodes=init_episodes,
            resize_step=resize_step,
        )
        # In-progress episodes, sized at the first reset.
        self._set_traces(torch.full((2, 0, max_episode_steps), math.nan))
        # Whether each of the last `noise_window` episodes was cut before `early_step`.
        self.register_buffer("early_cut_window", torch.zeros(noise_window, dtype=torch.bool))
        # The step of each cut (shadow: each episode's first would-stop step), a histogram over [0, L).
        self.register_buffer("stop_step_counts", torch.zeros(max_episode_steps, dtype=torch.long))

        # Counters: plain ints (cheap in the hot path), saved through get_extra_state.
        self.counters = LEASTCounters(entropy_baseline=entropy_baseline, next_entropy_frame=entropy_every)
        self._warned_nonfinite = False
        self._stop_rate_cache: float | None = None
        self._active_latch = False

    # -- public state ------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        """Whether LEAST may cut now (``start_frames`` seen, ``init_episodes`` stored).

        A shadow view is active when the transform it judges with is.
        """
        if self._source is not None:
            return self._source.active
        return (
            self.counters.frames_seen >= self.start_frames
            and self.reflection_set.num_stored >= self.reflection_set.init_episodes
        )

    @property
    def frames_seen(self) -> int:
        """Env steps seen (summed over the batch)."""
        return self.counters.frames_seen

    @property
    def num_cuts(self) -> int:
        """Episodes LEAST cut."""
        return self.counters.num_cuts

    @property
    def frames_to_time_limit(self) -> int:
        """Env steps from each cut to the episode's time limit, summed: an upper bound on the frames cuts saved.

        An upper bound because a cut episode might have terminated long before its time
        limit (a Hopper falls within ~100 of L = 1000 steps).
        """
        return self.counters.frames_to_time_limit

    @property
    def num_would_cut(self) -> int:
        """Shadow mode: finished episodes in which the rule said stop at least once."""
        return self.counters.num_would_cut

    @property
    def is_shadow_view(self) -> bool:
        """Whether this transform judges with another one's reflection sets (:meth:`shadow_view`)."""
        return self._source is not None

    @property
    def episodes_seen(self) -> int:
        """Finished episodes pushed into the reflection sets."""
        return self.counters.episodes_seen

    @property
    def num_nonfinite(self) -> int:
        """Steps whose Q̂ or G was not finite (never cut, stored as NaN)."""
        return self.counters.num_nonfinite

    @property
    def entropy_baseline(self) -> float | None:
        """H̄ of the entropy rule (``None`` until first measured)."""
        return self.counters.entropy_baseline

    def _stop_rate_value(self) -> float:
        if self._stop_rate_cache is None:
            self._stop_rate_cache = self.stop_rate
        return self._stop_rate_cache

    @property
    def stop_rate(self) -> float:
        """β: fraction of the last ``noise_window`` finished episodes cut before ``early_step``."""
        if self.counters.window_filled == 0:
            return 0.0
        return self.early_cut_window[: self.counters.window_filled].float().mean().item()

    def get_extra_state(self) -> dict[str, Any]:
        return dataclasses.asdict(self.counters)

    def set_extra_state(self, state: dict[str, Any]) -> None:
        state = dict(state)
        if "frames_saved" in state:  # a checkpoint from before the counter said what it is
            state["frames_to_time_limit"] = state.pop("frames_saved")
        self.counters = LEASTCounters(**state)
        self._stop_rate_cache = None
        self._active_latch = False

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # The in-progress traces are sized by the env batch, unknown at construction.
        traces = state_dict.get(prefix + "episode_traces")
        if traces is not None and traces.shape != self.episode_traces.shape:
            self._set_traces(torch.empty_like(traces, device="cpu"))
        # Checkpoints from before returns and stop steps were kept.
        num_envs = self.episode_traces.shape[1]
        defaults = {
            "episode_return_sums": torch.zeros(num_envs, dtype=torch.float64),
            "episode_first_stop": torch.full((num_envs,), -1, dtype=torch.long),
            "stop_step_counts": torch.zeros(self.max_episode_steps, dtype=torch.long),
        }
        if prefix + "episode_traces" in state_dict:
            for name, default in defaults.items():
                state_dict.setdefault(prefix + name, default)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _set_traces(self, traces: Tensor) -> None:
        """(Re)allocate the in-progress episode state for ``traces.shape[1]`` envs.

        ``episode_traces`` ``(2, num_envs, L)``: row 0 Q̂, row 1 G; ``episode_return_sums``:
        each episode's return so far; ``episode_first_stop``: the step the rule first said
        stop (-1: not yet).
        """
        num_envs = traces.shape[1]
        self.register_buffer("episode_traces", traces)
        self.register_buffer("episode_return_sums", torch.zeros(num_envs, dtype=torch.float64))
        self.register_buffer("episode_first_stop", torch.full((num_envs,), -1, dtype=torch.long))
        self._bind_views()

    def _bind_views(self) -> None:
        # The hot path reads and writes the buffers through NumPy views.
        self._traces = self.episode_traces.numpy()
        self._return_sums = self.episode_return_sums.numpy()
        self._first_stop = self.episode_first_stop.numpy()
        self._env_index = np.arange(self._traces.shape[1])

    def shadow_view(self) -> LEAST:
        """A shadow transform that judges with this transform's reflection sets, read-only.

        The view takes this transform's rule (its options and its value hook), is active
        when this transform is, and writes ``("least", "would_stop")`` without ever
        cutting; it pushes nothing into the shared reflection sets and never resizes them.
        Put it on another env (the evaluation env) to see which of that env's episodes
        LEAST would cut now. Its own counters and :attr:`stop_step_counts` describe the
        episodes it saw. The view holds a plain reference to this transform: use it in the
        same process (not in a ``ParallelEnv`` worker).

        Examples:
            >>> train = LEAST(None, max_episode_steps=10, init_episodes=2)
            >>> view = train.shadow_view()
            >>> view.shadow, view.reflection_set is train.reflection_set
            (True, True)
        """
        if self._source is not None:
            raise ValueError("shadow_view() of a shadow view: take the view of the transform it judges with")
        rs = self.reflection_set
        view = LEAST(
            self.value_hook,
            max_episode_steps=self.max_episode_steps,
            start_frames=self.start_frames,
            init_episodes=1,
            max_episodes=1,
            omega_scale=self.omega_scale,
            statistic=self.statistic,
            use_td_weight=self.use_td_weight,
            clip=self.clip,
            omega_band=self.omega_band,
            entropy_gamma=None,
            noise_window=self.noise_window,
            early_step=self.early_step,
            shadow=True,
            step_count_key=self.step_count_key,
            done_key=self.done_key,
            truncated_key=self.truncated_key,
            terminated_key=self.terminated_key,
            reward_key=self.reward_key,
        )
        # Not a submodule: the view's state_dict and device moves leave the shared sets alone.
        del view.reflection_set
        object.__setattr__(view, "reflection_set", rs)
        object.__setattr__(view, "_source", self)
        return view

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
        if self.shadow:
            observation_spec[LEAST_KEYS.would_stop] = Categorical(2, shape=shape, dtype=torch.bool, device=device)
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
        if self._traces.shape[1] != num_envs:
            self._set_traces(torch.full((2, num_envs, self.max_episode_steps), math.nan))
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            envs = slice(None)
        else:
            # An episode that ends with done was stored at its last step; what remains is
            # an unfinished episode the caller abandoned, so it is dropped.
            envs = _numpy(reset).reshape(num_envs)
        self._clear_episodes(envs)
        no = np.zeros(num_envs, dtype=bool)
        self._write_outputs(tensordict_reset, np.full((3, num_envs), math.nan, dtype=np.float32), no, no)
        return tensordict_reset

    def _clear_episodes(self, envs) -> None:
        self._traces[:, envs] = math.nan
        self._return_sums[envs] = 0.0
        self._first_stop[envs] = -1

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        # The hot path of LEAST: a few dozen NumPy operations on num_envs numbers, written to
        # dispatch as few of them as it can (benchmarks/least_overhead.py times it).
        num_envs = next_tensordict.batch_size.numel()
        if self.value_hook is not None:
            # Without the root "least" (the previous step's outputs, shared with the caller's
            # tensordict), the hook writes into a fresh entry, which becomes this step's output.
            transition = tensordict.exclude("next", LEAST_KEYS.q[0])
            transition.set("next", next_tensordict)
            least_td = self.value_hook(transition)[LEAST_KEYS.q[0]]
        try:
            if self.value_hook is None:
                least_td = next_tensordict[LEAST_KEYS.q[0]]
            q, td_error = least_td[LEAST_KEYS.q[1]], least_td[LEAST_KEYS.td_error[1]]
        except KeyError as err:
            raise KeyError(
                f"LEAST has no value_hook, so it reads {LEAST_KEYS.q} and {LEAST_KEYS.td_error} "
                "from the step output, and they are missing: pass value_hook=LEASTValueHook(...) "
                "or add a transform that writes them before LEAST."
            ) from err
        traces = self._traces
        if traces.shape[1] != num_envs:
            raise RuntimeError("LEAST saw a step before any reset: reset the env first.")
        values = np.empty((3, num_envs), dtype=np.float32)  # rows: Q̂, G, τ (written below)
        values[0] = _numpy(q).reshape(num_envs)
        values[1] = _numpy(td_error).reshape(num_envs)
        finite = np.isfinite(values[:2])
        values_finite = bool(finite.all())
        if not values_finite:
            # A step whose Q̂ or G is not finite carries no information: both are dropped
            # (stored as NaN, ignored by the statistics), and a NaN Q̂ never cuts.
            nonfinite = ~finite.all(0)
            self._count_nonfinite(int(nonfinite.sum()))
            values[:2, nonfinite] = math.nan
        step = _numpy(next_tensordict[self.step_count_key]).reshape(num_envs) - 1
        try:
            traces[:, self._env_index, step] = values[:2]
        except IndexError:
            raise ValueError(
                f"an episode reached step {int(step.max()) + 1} but max_episode_steps="
                f"{self.max_episode_steps}: set StepCounter(max_steps={self.max_episode_steps}) "
                "or raise max_episode_steps."
            ) from None
        try:
            reward = next_tensordict[self.reward_key]
        except KeyError:  # no reward at this key: the returns are unknown
            self._return_sums[:] = math.nan
        else:
            np.add(self._return_sums, _numpy(reward).reshape(num_envs), out=self._return_sums)

        if self._active_latch or self.active:
            if not self._active_latch and self._source is None:
                # once active, always active (Module.__setattr__ is slow); a view follows its source
                self._active_latch = True
            values[2] = self._threshold(step, values[0], values[1])
            decision = values[0] < values[2]  # stop_decision: Q̂ is finite or NaN here, and NaN never cuts
            if decision.any():
                first_stop = self._first_stop
                first_stop[:] = np.where(decision & (first_stop < 0), step, first_stop)
        else:
            values[2] = math.nan
            decision = np.zeros(num_envs, dtype=bool)
        stopped = np.zeros(num_envs, dtype=bool) if self.shadow else decision

        finished = _numpy(next_tensordict[self.done_key]).reshape(num_envs) | stopped
        if finished.any():
            if stopped.any():
                self._cut(next_tensordict, stopped, step)
            self._store_finished(finished, step, stopped)

        counters = self.counters
        counters.frames_seen += num_envs
        if (
            self.entropy_gamma is not None
            and self._source is None
            and counters.frames_seen >= counters.next_entropy_frame
        ):
            self._update_active_size()
            counters.next_entropy_frame = (counters.frames_seen // self.entropy_every + 1) * self.entropy_every

        # With a hook, its fresh "least" entry (Q̂ and G in it) moves into the step output; Q̂
        # and G are rewritten only where they changed (NaN for non-finite) or are not float32.
        shape = (*next_tensordict.batch_size, 1)
        keep_values = values_finite and q.dtype == td_error.dtype == torch.float32 and q.shape == td_error.shape == shape
        self._write_outputs(
            next_tensordict, values, stopped, decision, least_td,
            attach=self.value_hook is not None, keep_values=keep_values,
        )
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "LEAST decides inside an env step; use it in a TransformedEnv, not on stored data "
            "(LEAST.judge(rollout) replays the rule on recorded transitions)."
        )

    @torch.no_grad()
    def judge(self, rollout: TensorDictBase) -> Tensor:
        """The rule's decision at every transition of ``rollout``, all at once; changes nothing.

        ``rollout`` holds transitions as an env step gives them (any batch shape: an
        ``env.rollout(...)`` result): root observation and action, ``("next", ...)`` reward,
        observation, terminated and step count; with ``value_hook=None``, the
        ``("next", "least", "q")`` / ``("next", "least", "td_error")`` values instead. Each
        transition is judged with the reflection sets as they are now (for a shadow view, its
        source's), exactly as a step of a shadow transform would judge it: nothing is pushed,
        counted or cut.

        Why: a shadow transform on an env pays the value hook's two small forwards at every
        step; judging a finished evaluation episode in one batched forward costs a fraction
        of that (``benchmarks/README.md``), and the decisions are the same, since the sets do
        not change while an evaluation runs.

        Returns:
            a bool tensor of shape ``(*rollout.batch_size, 1)``: ``True`` where the rule says stop.
        """
        shape = rollout.batch_size
        flat = rollout.reshape(-1)
        if self.value_hook is not None:
            transitions = self.value_hook(flat.copy())  # a shallow copy: the hook's keys stay out of rollout
            q, td_error = transitions[LEAST_KEYS.q], transitions[LEAST_KEYS.td_error]
        else:
            q, td_error = flat["next", *LEAST_KEYS.q], flat["next", *LEAST_KEYS.td_error]
        num = flat.batch_size.numel()
        values = np.stack([_numpy(q).reshape(num), _numpy(td_error).reshape(num)]).astype(np.float32)
        values[:, ~np.isfinite(values).all(0)] = math.nan
        decision = np.zeros(num, dtype=bool)
        if self.active and num:
            step = _numpy(flat["next", self.step_count_key]).reshape(num) - 1
            if step.min() < 0 or step.max() >= self.max_episode_steps:
                raise ValueError(
                    f"rollout has steps outside [1, {self.max_episode_steps}] in its next {self.step_count_key!r}"
                )
            decision = stop_decision(values[0], self._threshold(step, values[0], values[1]))
        return torch.from_numpy(decision).reshape(*shape, 1)

    def _apply(self, fn, recurse=True):
        # The statistics stay on the CPU (see ReflectionSet); outputs follow the env's device.
        if fn(torch.zeros(())).device.type != "cpu":
            return self
        super()._apply(fn, recurse)
        self._bind_views()
        return self

    # -- internals -----------------------------------------------------------------------------
    def _threshold(self, step: np.ndarray, q: np.ndarray, td_error: np.ndarray) -> np.ndarray:
        q_center, q_min, q_max, td_error_center = self.reflection_set.statistics_table(step, self.statistic)
        return rule_threshold(
            q_center, q_min, q_max, td_error_center, td_error,
            omega_scale=self.omega_scale, use_td_weight=self.use_td_weight, clip=self.clip,
            omega_band=self.omega_band,
        )

    def _cut(self, next_tensordict: TensorDictBase, stopped: np.ndarray, step: np.ndarray) -> None:
        """Truncate (never terminate) the episodes LEAST stops."""
        stopped_out = torch.from_numpy(stopped).view(*next_tensordict.batch_size, 1).to(next_tensordict.device)
        for key in (self.truncated_key, self.done_key):
            next_tensordict.set(key, next_tensordict[key] | stopped_out)
        self.counters.num_cuts += int(stopped.sum())
        self.counters.frames_to_time_limit += int((self.max_episode_steps - 1 - step[stopped]).sum())

    def _store_finished(self, finished: np.ndarray, step: np.ndarray, stopped: np.ndarray) -> None:
        """Push the episodes that ended this step and record whether each was cut early."""
        envs = np.flatnonzero(finished)
        traces = self._traces
        first_stop = self._first_stop[envs]
        flagged = first_stop[first_stop >= 0]
        if flagged.size:
            np.add.at(self.stop_step_counts.numpy(), flagged, 1)
            if self.shadow:
                self.counters.num_would_cut += int(flagged.size)
        if self._source is None:  # a shadow view never writes into the sets it shares
            self.reflection_set.push(traces[0, envs], traces[1, envs], step[envs] + 1, self._return_sums[envs])
        self._clear_episodes(envs)
        early = stopped[envs] & (step[envs] < self.early_step)
        num_finished = early.size
        self.counters.episodes_seen += num_finished
        slots = (self.counters.window_index + np.arange(num_finished)) % self.noise_window
        if num_finished > self.noise_window:
            slots, early = slots[-self.noise_window :], early[-self.noise_window :]
        self.early_cut_window.numpy()[slots] = early
        self.counters.window_index = (self.counters.window_index + num_finished) % self.noise_window
        self.counters.window_filled = min(self.counters.window_filled + num_finished, self.noise_window)
        self._stop_rate_cache = None

    def _update_active_size(self) -> None:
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

    def _count_nonfinite(self, count: int) -> None:
        self.counters.num_nonfinite += count
        if not self._warned_nonfinite:
            self._warned_nonfinite = True
            warnings.warn(
                f"LEAST got a non-finite Q̂ or TD error ({count} env(s) this step); such steps "
                "never cut and are stored as NaN. The running count is LEAST.num_nonfinite.",
                RuntimeWarning,
                stacklevel=2,
            )

    def _write_outputs(
        self,
        tensordict: TensorDictBase,
        values: np.ndarray,
        stopped: np.ndarray,
        would_stop: np.ndarray,
        least_td: TensorDictBase | None = None,
        *,
        attach: bool = False,
        keep_values: bool = False,
    ) -> None:
        """Write ``values`` (rows Q̂, G, τ), ``stopped``, β (and ``would_stop``) under ``"least"``.

        ``least_td`` is the ``"least"`` entry to write into (what other modules wrote there
        is kept): ``tensordict``'s own, or with ``attach`` one to set into it; ``None``
        looks it up. ``keep_values``: ``least_td`` already holds Q̂ and G as they should be
        written (float32, finite), so only τ and what follows are written.
        """
        batch_size = tensordict.batch_size
        shape = (*batch_size, 1)
        # Fresh tensors at every step: downstream code may write into the tensors it is given.
        outputs = {
            LEAST_KEYS.threshold[1]: torch.from_numpy(values[2].reshape(shape)),
            LEAST_KEYS.stopped[1]: torch.from_numpy(stopped.reshape(shape)),
            LEAST_KEYS.stop_rate[1]: torch.from_numpy(np.full(shape, self._stop_rate_value(), dtype=np.float32)),
        }
        if not keep_values:
            outputs[LEAST_KEYS.q[1]] = torch.from_numpy(values[0].reshape(shape))
            outputs[LEAST_KEYS.td_error[1]] = torch.from_numpy(values[1].reshape(shape))
        if self.shadow:
            outputs[LEAST_KEYS.would_stop[1]] = torch.from_numpy(would_stop.reshape(shape))
        device = tensordict.device
        if device is not None and device.type != "cpu":
            outputs = {key: value.to(device) for key, value in outputs.items()}
        if least_td is None:
            least_td = tensordict.get(LEAST_KEYS.q[0], None)
        if least_td is None:
            tensordict.set(LEAST_KEYS.q[0], TensorDict(outputs, batch_size=batch_size, device=device))
            return
        least_td.update(outputs)
        if attach:
            tensordict.set(LEAST_KEYS.q[0], least_td)

    def __repr__(self) -> str:
        rs = self.reflection_set
        mode = ", shadow view" if self._source is not None else ", shadow" if self.shadow else ""
        return (
            f"{type(self).__name__}(max_episode_steps={self.max_episode_steps}, clip={self.clip!r}{mode}, "
            f"start_frames={self.start_frames}, active={self.active}, stored={rs.num_stored}, "
            f"active_size={rs.active_size}/{rs.max_episodes}, cuts={self.counters.num_cuts}, "
            f"stop_rate={self.stop_rate:.3f})"
        )


def _numpy(tensor: Tensor) -> np.ndarray:
    """A NumPy view of a tensor (a copy only when it is not on the CPU)."""
    if tensor.device.type == "cpu" and not tensor.requires_grad:
        return tensor.numpy()
    return tensor.detach().cpu().numpy()
