"""DrQ-v2's exploration-std schedule, a pure function of the step."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["LinearSchedule"]


@dataclass(frozen=True)
class LinearSchedule:
    """``linear(init, final, duration)`` of DrQ-v2 (``utils.schedule``): linear from ``init`` to ``final``, then flat.

    DrQ-v2 evaluates it at its ``global_step``, which counts *agent* steps (one per action, i.e.
    ``frames / action_repeat``): with action repeat 2, ``linear(1.0, 0.1, 500000)`` reaches 0.1 at
    1M frames. The schedule is recomputed from the step wherever it is needed (acting, the critic
    target, the actor loss), never stepped.

    Args:
        init: the value at step 0.
        final: the value from ``duration`` on.
        duration: steps of the linear part.
        offset: steps taken before the caller's count starts, added to the step. The exploration
            noise counts only the actions it noised, and the random warm-up never calls it, so it
            gets ``offset = warm-up steps`` to see DrQ-v2's global step.

    Examples:
        >>> schedule = LinearSchedule(1.0, 0.1, 500_000)
        >>> schedule(0), round(schedule(250_000), 6), schedule(10**7)
        (1.0, 0.55, 0.1)
        >>> LinearSchedule(1.0, 0.1, 500_000, offset=250_000)(0) == schedule(250_000)
        True
    """

    init: float = 1.0
    final: float = 0.1
    duration: int = 500_000
    offset: int = 0

    def __post_init__(self) -> None:
        for name in ("init", "final"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite float, got {value!r}")
        for name, minimum in (("duration", 1), ("offset", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")

    def __call__(self, step: int) -> float:
        mix = min(max((step + self.offset) / self.duration, 0.0), 1.0)
        return (1.0 - mix) * self.init + mix * self.final
