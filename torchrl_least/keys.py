"""Every tensordict key LEAST reads or writes, in one place."""

from __future__ import annotations

from dataclasses import dataclass

from tensordict.utils import NestedKey

__all__ = ["LeastKeys", "LEAST_KEYS"]


@dataclass(frozen=True)
class LeastKeys:
    """The keys LEAST adds to a tensordict, all nested under ``"least"``.

    Attributes:
        q: Q̂(s, a) of the transition, reduced over the critics (float, ``(*batch, 1)``).
        td_error: G, the magnitude of the transition's TD error (float, ``(*batch, 1)``).
        threshold: the stop threshold τ used at this step, NaN where LEAST is inactive.
        stopped: ``True`` where LEAST cut the episode at this step (bool, ``(*batch, 1)``).
        would_stop: shadow mode only: ``True`` where the rule says stop at this step; the
            episode is not cut (bool, ``(*batch, 1)``).
        stop_rate: β, the fraction of recent episodes cut early; an observation, also
            written at reset, so the exploration module can read it.
        sigma: the exploration noise std used for the action (written by
            :class:`~torchrl_least.AdaptiveGaussianNoise`).
    """

    q: NestedKey = ("least", "q")
    td_error: NestedKey = ("least", "td_error")
    threshold: NestedKey = ("least", "threshold")
    stopped: NestedKey = ("least", "stopped")
    would_stop: NestedKey = ("least", "would_stop")
    stop_rate: NestedKey = ("least", "stop_rate")
    sigma: NestedKey = ("least", "sigma")


LEAST_KEYS = LeastKeys()
