"""The LEAST transform: cut an episode when Q̂ falls below the adaptive per-step threshold.

The rule and its state live in :class:`~torchrl_least.stop_rule.StopRule` (plain arrays, no
TorchRL); this file wires it into an env step: the keys and specs, ``_step`` / ``_reset``, the
shadow view and the checkpoint state. The design and why: ``docs/design.md``.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from torchrl_least.functional import DEFAULT_OMEGA_BAND
from torchrl_least.keys import LEAST_KEYS
from torchrl_least.stop_rule import StopRule
from torchrl_least.transforms.least_base import LEASTBase, _numpy

__all__ = ["LEAST"]


class LEAST(LEASTBase):
    """Learn to stop (ICML 2025): truncate an episode whose Q̂ falls below an adaptive threshold.

    At every step it gets Q̂_i and G_i of the transition (from ``value_hook``, a
    :class:`~torchrl_least.LEASTValueHook`, or with ``value_hook=None`` from the
    ``("least", "q")`` / ``("least", "td_error")`` entries an earlier transform wrote) and, once
    active (``start_frames`` seen, ``init_episodes`` stored), cuts the episodes where
    ``Q̂_i < τ_i`` where the episode would go on (a fall or the time limit is never a cut),
    vectorised over the env batch (``docs/design.md`` §3). A cut sets ``truncated`` and
    ``done``, never ``terminated``: the cut state is not absorbing. Every
    finished episode goes into the :class:`~torchrl_least.ReflectionSet`, whose active size follows
    the entropy rule; β (the share of the last ``noise_window`` episodes cut before ``early_step``)
    is written at every step and reset for :class:`~torchrl_least.AdaptiveGaussianNoise`. Put a
    :class:`~torchrl.envs.StepCounter` before LEAST.

    Keys (declared in the observation spec): ``("least", ...)`` ``q``, ``td_error``,
    ``threshold`` (NaN where inactive), ``stopped``, ``stop_rate``, and with ``shadow=True``
    ``would_stop``: the same decision, never cut. :meth:`shadow_view` judges with *this*
    transform's sets, read-only; :meth:`judge` replays the rule on a recorded rollout. A
    non-finite Q̂ or G never cuts (counted in :attr:`num_nonfinite`, warned once, stored as NaN).

    Args:
        value_hook: module writing ``("least", "q")`` and ``("least", "td_error")`` from a
            transition; ``None`` reads those keys from the step output.
        max_episode_steps: ``L``, the longest episode (the ``StepCounter``'s ``max_steps``).
        start_frames: frames (env steps summed over the batch) before LEAST may cut.
        init_episodes: ``K``, the initial (and smallest) active reflection-set size.
        max_episodes: capacity of the reflection sets (largest active size).
        omega_scale: the paper's "scale of loss ratio ω".
        statistic: ``"median"`` (paper) or ``"mean"`` (ablation) for ε and the G centre.
        use_td_weight: ``False`` gives the Q-only rule of Eq. 1 (τ = ε).
        clip: ``"band"`` (ω clipped to ``omega_band``), ``"column"`` (τ clipped to the step's
            ``[min, max]`` of ``B_Q``, the first version's rule) or ``"none"``.
        omega_band: ``(low, high)`` of the band, ``0 < low <= high``.
        entropy_gamma: γ of the entropy rule; ``None`` disables resizing.
        entropy_every, resize_step, entropy_baseline, entropy_bins: the entropy rule's period,
            step ``h``, baseline H̄ (``None``: the first measured once active) and histogram bins.
        noise_window: ``m``, the episodes β is computed over.
        early_step: ``e``, a cut before this step counts as early for β.
        shadow: decide but never cut; write ``("least", "would_stop")``.
        shadow_drives_noise: with ``shadow``, a would-cut counts for β as a cut: noise, no cuts.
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
        self, value_hook: TensorDictModuleBase | None, *, max_episode_steps: int, start_frames: int = 0,
        init_episodes: int = 150, max_episodes: int | None = None, omega_scale: float = 0.5,
        statistic: str = "median", use_td_weight: bool = True, clip: str = "band",
        omega_band: tuple[float, float] = DEFAULT_OMEGA_BAND, entropy_gamma: float | None = 0.05,
        entropy_every: int = 1000, resize_step: int = 10, entropy_baseline: float | None = None,
        entropy_bins: int = 32, noise_window: int = 50, early_step: int = 500, shadow: bool = False,
        shadow_drives_noise: bool = False, step_count_key: NestedKey = "step_count",
        done_key: NestedKey = "done", truncated_key: NestedKey = "truncated",
        terminated_key: NestedKey = "terminated", reward_key: NestedKey = "reward",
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
        self._adopt_rule(StopRule(
            max_episode_steps=max_episode_steps, start_frames=start_frames, init_episodes=init_episodes,
            max_episodes=max_episodes, omega_scale=omega_scale, statistic=statistic, use_td_weight=use_td_weight,
            clip=clip, omega_band=omega_band, entropy_gamma=entropy_gamma, entropy_every=entropy_every,
            resize_step=resize_step, entropy_baseline=entropy_baseline, entropy_bins=entropy_bins,
            noise_window=noise_window, early_step=early_step, shadow=shadow, shadow_drives_noise=shadow_drives_noise,
        ))
        self.value_hook = value_hook
        self.step_count_key, self.done_key, self.truncated_key = step_count_key, done_key, truncated_key
        self.terminated_key, self.reward_key = terminated_key, reward_key
        self._source: LEAST | None = None  # the transform a shadow view judges with

    def shadow_view(self) -> LEAST:
        """A shadow transform that judges with this transform's reflection sets, read-only.

        It takes this transform's rule and value hook, is active when this transform is, writes
        ``("least", "would_stop")`` without cutting, and never writes into or resizes the shared
        sets; its own counters describe the episodes it saw. Put it on the evaluation env, in the
        same process (it holds a plain reference to this transform).

        Examples:
            >>> train = LEAST(None, max_episode_steps=10, init_episodes=2)
            >>> view = train.shadow_view()
            >>> view.shadow, view.reflection_set is train.reflection_set
            (True, True)
        """
        if self._source is not None:
            raise ValueError("shadow_view() of a shadow view: take the view of the transform it judges with")
        rule = self.rule
        view = LEAST(
            self.value_hook, max_episode_steps=rule.max_episode_steps, start_frames=rule.start_frames,
            init_episodes=1, max_episodes=1, omega_scale=rule.omega_scale, statistic=rule.statistic,
            use_td_weight=rule.use_td_weight, clip=rule.clip, omega_band=rule.omega_band, entropy_gamma=None,
            noise_window=rule.noise_window, early_step=rule.early_step, shadow=True,
            step_count_key=self.step_count_key, done_key=self.done_key, truncated_key=self.truncated_key,
            terminated_key=self.terminated_key, reward_key=self.reward_key,
        )
        # Not a submodule: the view's state_dict and device moves leave the shared sets alone.
        del view.reflection_set
        object.__setattr__(view, "reflection_set", self.reflection_set)
        object.__setattr__(view, "_source", self)
        view.rule.reflection_set, view.rule.source = self.reflection_set, self.rule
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
        num_envs = tensordict_reset.batch_size.numel()
        if self.rule.num_envs != num_envs:
            self.rule.allocate(num_envs)
            self._register_episodes()
        reset = None if tensordict is None else tensordict.get("_reset", None)
        # An episode that ends with done was stored at its last step; what remains under a partial
        # reset is an unfinished episode the caller abandoned, so it is dropped.
        self.rule.clear(slice(None) if reset is None else _numpy(reset).reshape(num_envs))
        no = np.zeros(num_envs, dtype=bool)
        self._write_outputs(tensordict_reset, np.full((3, num_envs), np.nan, dtype=np.float32), no, no)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        # The hot path: a few dozen NumPy operations on num_envs numbers (benchmarks/least_overhead.py).
        num_envs, rule = next_tensordict.batch_size.numel(), self.rule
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
        if rule.num_envs != num_envs:
            raise RuntimeError("LEAST saw a step before any reset: reset the env first.")
        values = np.empty((3, num_envs), dtype=np.float32)  # rows: Q̂, G, τ (written below)
        values[0] = _numpy(q).reshape(num_envs)
        values[1] = _numpy(td_error).reshape(num_envs)
        step = _numpy(next_tensordict[self.step_count_key]).reshape(num_envs) - 1
        try:
            reward = _numpy(next_tensordict[self.reward_key]).reshape(num_envs)
        except KeyError:  # no reward at this key: the returns are unknown
            reward = None
        values_finite = rule.record(step, values, reward)
        ended = _numpy(next_tensordict[self.done_key]).reshape(num_envs)  # a fall, the time limit
        decision = rule.decide(step, values, ~ended)
        stopped = np.zeros(num_envs, dtype=bool) if rule.shadow else decision
        finished = ended | stopped
        if stopped.any():
            self._cut(next_tensordict, stopped, step)
        if finished.any():
            rule.finish(finished, step, stopped)
        rule.advance(num_envs)
        # With a hook, its fresh "least" entry (Q̂ and G in it) moves into the step output; Q̂
        # and G are rewritten only where they changed (NaN for non-finite) or are not float32.
        keep_values = (values_finite and q.dtype == td_error.dtype == torch.float32
                       and q.shape == td_error.shape == (*next_tensordict.batch_size, 1))
        self._write_outputs(next_tensordict, values, stopped, decision, least_td,
                            attach=self.value_hook is not None, keep_values=keep_values)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("LEAST decides inside an env step; use it in a TransformedEnv, not on stored data "
                           "(LEAST.judge(rollout) replays the rule on recorded transitions).")

    @torch.no_grad()
    def judge(self, rollout: TensorDictBase) -> Tensor:
        """The rule's decision at every transition of ``rollout``, all at once; changes nothing.

        ``rollout`` holds transitions as an env step gives them (any batch shape: an
        ``env.rollout(...)`` result), or with ``value_hook=None`` the ``("next", "least", "q")`` /
        ``("next", "least", "td_error")`` values. Each transition is judged with the reflection
        sets as they are now (a view: its source's), as a shadow step would, in one batched
        forward (a fraction of a shadow env's per-step cost); a ``("next", done)`` one never stops.

        Returns:
            a bool tensor of shape ``(*rollout.batch_size, 1)``: ``True`` where the rule says stop.
        """
        flat = rollout.reshape(-1)
        if self.value_hook is not None:
            transitions = self.value_hook(flat.copy())  # a shallow copy: the hook's keys stay out of rollout
            q, td_error = transitions[LEAST_KEYS.q], transitions[LEAST_KEYS.td_error]
        else:
            q, td_error = flat["next", *LEAST_KEYS.q], flat["next", *LEAST_KEYS.td_error]
        num = flat.batch_size.numel()
        values = np.stack([_numpy(q).reshape(num), _numpy(td_error).reshape(num)]).astype(np.float32)
        values[:, ~np.isfinite(values).all(0)] = np.nan
        decision = np.zeros(num, dtype=bool)
        if self.active and num:
            step = _numpy(flat["next", self.step_count_key]).reshape(num) - 1
            if step.min() < 0 or step.max() >= self.max_episode_steps:
                raise ValueError(
                    f"rollout has steps outside [1, {self.max_episode_steps}] in its next {self.step_count_key!r}"
                )
            done = flat.get(("next", self.done_key), None)  # where the episode ended by itself
            decision = self.rule.judge(step, values, None if done is None else ~_numpy(done).reshape(num))
        return torch.from_numpy(decision).reshape(*rollout.batch_size, 1)

    def _cut(self, next_tensordict: TensorDictBase, stopped: np.ndarray, step: np.ndarray) -> None:
        """Truncate (never terminate) the episodes LEAST stops."""
        stopped_out = torch.from_numpy(stopped).view(*next_tensordict.batch_size, 1).to(next_tensordict.device)
        for key in (self.truncated_key, self.done_key):
            next_tensordict.set(key, next_tensordict[key] | stopped_out)
        self.rule.count_cuts(stopped, step)

    def __repr__(self) -> str:
        rs = self.reflection_set
        mode = ", shadow view" if self._source is not None else ", shadow" if self.shadow else ""
        return (
            f"{type(self).__name__}(max_episode_steps={self.max_episode_steps}, clip={self.clip!r}{mode}, "
            f"start_frames={self.start_frames}, active={self.active}, stored={rs.num_stored}, "
            f"active_size={rs.active_size}/{rs.max_episodes}, cuts={self.num_cuts}, "
            f"stop_rate={self.stop_rate:.3f})"
        )

