"""What the LEAST transform keeps between steps and writes at each, apart from its step logic.

:class:`LEASTBase` holds a :class:`~torchrl_least.stop_rule.StopRule` and registers its tensors as
the transform's buffers (``episode_traces``, ``episode_return_sums``, ``episode_first_stop``,
``early_cut_window``, ``stop_step_counts``, the ``reflection_set`` submodule, the counters as extra
state), so a checkpoint of the transform is a checkpoint of the rule; it exposes the rule's options
and counters read-only and writes the step's outputs under ``"least"``. The step itself (keys,
specs, ``_step`` / ``_reset``, the shadow view) is :class:`~torchrl_least.LEAST`'s.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.envs.transforms import Transform

from torchrl_least.keys import LEAST_KEYS
from torchrl_least.stop_rule import LEASTCounters, StopRule

__all__ = ["LEASTBase"]

# The rule's options, read through the transform (``least.clip``, ``least.early_step``, ...).
_RULE_OPTIONS = frozenset({
    "max_episode_steps", "start_frames", "omega_scale", "statistic", "use_td_weight", "clip", "omega_band",
    "shadow", "shadow_drives_noise", "entropy_gamma", "entropy_every", "entropy_bins", "noise_window", "early_step", "counters",
})



class LEASTBase(Transform):
    """A transform over a :class:`StopRule`: its buffers, checkpoint state, read-only state and outputs."""

    def _adopt_rule(self, rule: StopRule) -> None:
        """Makes ``rule``'s tensors this transform's buffers (in the checkpoint layout of every version)."""
        self.rule = rule
        self.reflection_set = rule.reflection_set
        self._register_episodes()
        self.register_buffer("early_cut_window", rule.early_cut_window)
        self.register_buffer("stop_step_counts", rule.stop_step_counts)

    def __getattr__(self, name: str) -> Any:
        rule = self.__dict__.get("rule")
        if rule is not None and name in _RULE_OPTIONS:
            return getattr(rule, name)
        return super().__getattr__(name)

    # -- public state ------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        """Whether LEAST may cut now (``start_frames`` seen, ``init_episodes`` stored; a view: its source's)."""
        return self.rule.active

    frames_seen = property(lambda self: self.rule.counters.frames_seen, doc="Env steps seen (summed over the batch).")
    num_cuts = property(lambda self: self.rule.counters.num_cuts, doc="Episodes LEAST cut.")
    frames_to_time_limit = property(
        lambda self: self.rule.counters.frames_to_time_limit,
        doc="Env steps from each cut to the episode's time limit, summed: an upper bound on the frames cuts "
            "saved (a cut episode might have terminated long before its limit).")
    num_would_cut = property(lambda self: self.rule.counters.num_would_cut,
                             doc="Shadow mode: finished episodes in which the rule said stop at least once.")
    episodes_seen = property(lambda self: self.rule.counters.episodes_seen,
                             doc="Finished episodes pushed into the reflection sets.")
    num_nonfinite = property(lambda self: self.rule.counters.num_nonfinite,
                             doc="Steps whose Q̂ or G was not finite (never cut, stored as NaN).")
    entropy_baseline = property(lambda self: self.rule.counters.entropy_baseline,
                                doc="H̄ of the entropy rule (``None`` until first measured).")
    stop_rate = property(lambda self: self.rule.stop_rate,
                         doc="β: fraction of the last ``noise_window`` finished episodes cut before ``early_step``.")
    is_shadow_view = property(lambda self: self._source is not None,
                              doc="Whether this transform judges with another one's reflection sets (:meth:`shadow_view`).")

    def clone(self) -> LEASTBase:
        """A deep copy with its own rule, reflection sets and episodes; only the value hook is shared.

        TorchRL's ``Transform.clone`` is shallow, and it is what a ``TransformedEnv`` built on
        another ``TransformedEnv`` does to the inner transforms: the live copy and the user's
        handle would share the rule but not the buffers it re-registers, and disagree. The live
        copy is the one in ``env.transform``. A shadow view's clone is a new view of its source.
        """
        if self._source is not None:
            return self._source.shadow_view()
        memo = {id(self.value_hook): self.value_hook}  # the loss's live networks, never copied
        for name in ("_container", "_parent"):
            if self.__dict__.get(name) is not None:
                memo[id(self.__dict__[name])] = None
        return copy.deepcopy(self, memo)

    # -- checkpoint state ----------------------------------------------------------------------
    def get_extra_state(self) -> dict[str, Any]:
        return dataclasses.asdict(self.rule.counters)

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self.rule.counters = LEASTCounters(**state)
        self.rule.stop_rate_cache = None
        self.rule.active_latch = False

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # The in-progress traces are sized by the env batch, unknown at construction.
        traces = state_dict.get(prefix + "episode_traces")
        if traces is not None and traces.shape != self.episode_traces.shape:
            self.rule.set_episodes(torch.empty_like(traces, device="cpu"))
            self._register_episodes()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._adopt_buffers()  # load_state_dict(..., assign=True) replaces the buffers' tensors

    def _adopt_buffers(self) -> None:
        """Points the rule (and its NumPy views) at this transform's buffers, as they are now."""
        self.rule.set_episodes(self.episode_traces, self.episode_return_sums, self.episode_first_stop)
        self.rule.early_cut_window, self.rule.stop_step_counts = self.early_cut_window, self.stop_step_counts

    def _register_episodes(self) -> None:
        """The rule's in-progress episodes as buffers (``episode_traces``: rows Q̂, G; returns; first stops)."""
        self.register_buffer("episode_traces", self.rule.episode_traces)
        self.register_buffer("episode_return_sums", self.rule.episode_return_sums)
        self.register_buffer("episode_first_stop", self.rule.episode_first_stop)

    def _apply(self, fn, recurse=True):
        # The statistics stay on the CPU (see ReflectionSet); outputs follow the env's device.
        if fn(torch.zeros(())).device.type != "cpu":
            return self
        super()._apply(fn, recurse)
        self._adopt_buffers()
        return self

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
            LEAST_KEYS.stop_rate[1]: torch.from_numpy(np.full(shape, self.rule.stop_rate_value(), dtype=np.float32)),
        }
        if not keep_values:
            outputs[LEAST_KEYS.q[1]] = torch.from_numpy(values[0].reshape(shape))
            outputs[LEAST_KEYS.td_error[1]] = torch.from_numpy(values[1].reshape(shape))
        if self.rule.shadow:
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


def _numpy(tensor: Tensor) -> np.ndarray:
    """A NumPy view of a tensor (a copy only when it is not on the CPU)."""
    if tensor.device.type == "cpu" and not tensor.requires_grad:
        return tensor.numpy()
    return tensor.detach().cpu().numpy()
