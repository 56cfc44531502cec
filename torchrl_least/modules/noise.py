"""AdaptiveGaussianNoise: Gaussian exploration whose std rises when LEAST keeps cutting early."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_least.functional import adaptive_sigma
from torchrl_least.keys import LEAST_KEYS

__all__ = ["AdaptiveGaussianNoise"]


class AdaptiveGaussianNoise(TensorDictModuleBase):
    """Adds N(0, σ²) noise to the action with σ from Eq. noise of the paper.

    ``σ = clamp(σ̄ / (1 + exp(−β·temperature + offset)), σ*, σ̄)`` where β is read per
    env from ``stop_rate_key`` in the input tensordict (the
    :class:`~torchrl_least.LEAST` transform writes it as an observation); where the key
    is absent, σ = σ*. σ* is ``sigma_min``: a float (TD3's 0.1) or a schedule
    ``frames -> float`` (DrQ-v2's linear decay), evaluated at the number of frames this
    module has noised (a buffer, saved in ``state_dict``). No shared Python object links
    the module to the transform: the tensordict carries β.

    Like TorchRL's ``AdditiveGaussianModule``, it adds noise only under
    ``ExplorationType.RANDOM`` (or no exploration context), and clamps the action to
    ``spec``. The σ used is written to ``sigma_key``.

    Args:
        spec: the action spec (a ``Bounded`` spec, or a ``Composite`` holding ``action_key``).
        sigma_min: σ*, float or callable of frames.
        sigma_max: σ̄, the upper bound.
        temperature: τ of Eq. noise (default 10).
        offset: μ of Eq. noise (default 5).
        action_key, stop_rate_key, sigma_key: tensordict keys.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> noise = AdaptiveGaussianNoise(Bounded(-1.0, 1.0, shape=(2,)), sigma_min=0.1, sigma_max=0.3)
        >>> td = TensorDict(action=torch.zeros(3, 2), batch_size=[3])
        >>> td["least", "stop_rate"] = torch.tensor([[0.0], [0.5], [1.0]])
        >>> noise(td)["least", "sigma"].squeeze(-1)
        tensor([0.1000, 0.1500, 0.2980])
    """

    def __init__(
        self,
        spec: TensorSpec,
        *,
        sigma_min: float | Callable[[int], float] = 0.1,
        sigma_max: float = 0.3,
        temperature: float = 10.0,
        offset: float = 5.0,
        action_key: NestedKey = "action",
        stop_rate_key: NestedKey = LEAST_KEYS.stop_rate,
        sigma_key: NestedKey = LEAST_KEYS.sigma,
    ) -> None:
        super().__init__()
        if isinstance(spec, Composite):
            spec = spec[action_key]
        if not isinstance(spec, Bounded):
            raise ValueError(f"spec must be a Bounded action spec, got {type(spec).__name__}")
        if not isinstance(sigma_max, (int, float)) or not math.isfinite(sigma_max) or sigma_max <= 0:
            raise ValueError(f"sigma_max must be a finite float > 0, got {sigma_max!r}")
        first_sigma_min = sigma_min(0) if callable(sigma_min) else sigma_min
        if not isinstance(first_sigma_min, (int, float)) or not math.isfinite(first_sigma_min) or first_sigma_min < 0:
            raise ValueError(f"sigma_min must be a float >= 0 (or a schedule returning one), got {first_sigma_min!r}")
        if sigma_max < first_sigma_min:
            raise ValueError(
                f"sigma_max must be >= sigma_min, got sigma_max={sigma_max} and sigma_min={first_sigma_min}"
            )
        for name, value in (("temperature", temperature), ("offset", offset)):
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite float, got {value!r}")
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature!r}")
        self.spec = spec
        self.sigma_min = sigma_min
        self.sigma_max = float(sigma_max)
        self.temperature = float(temperature)
        self.offset = float(offset)
        self.action_key = action_key
        self.stop_rate_key = stop_rate_key
        self.sigma_key = sigma_key
        self.in_keys = [action_key, stop_rate_key]
        self.out_keys = [action_key, sigma_key]
        self.register_buffer("frames", torch.zeros((), dtype=torch.long))

    def current_sigma_min(self) -> float:
        """σ* at the current frame count."""
        if callable(self.sigma_min):
            return float(self.sigma_min(int(self.frames)))
        return float(self.sigma_min)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict[self.action_key]
        sigma_min = self.current_sigma_min()
        if sigma_min > self.sigma_max:
            raise ValueError(f"the sigma_min schedule gave {sigma_min} > sigma_max={self.sigma_max}")
        stop_rate = tensordict.get(self.stop_rate_key, None)
        batch_shape = action.shape[:-1]
        if stop_rate is None:
            sigma = torch.full((*batch_shape, 1), sigma_min, dtype=action.dtype, device=action.device)
        else:
            sigma = adaptive_sigma(stop_rate, sigma_min, self.sigma_max, self.temperature, self.offset)
            sigma = sigma.to(action.device, action.dtype).reshape(*batch_shape, 1)
        mode = exploration_type()
        if mode is ExplorationType.RANDOM or mode is None:
            action = action + torch.randn_like(action) * sigma
            # what spec.project does to an action outside the box, without its per-call checks
            space = self.spec.space
            action = torch.clamp(action, space.low.to(action.device), space.high.to(action.device))
            tensordict.set(self.action_key, action)
            self.frames += batch_shape.numel()
        tensordict.set(self.sigma_key, sigma)
        return tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(sigma_min={self.sigma_min}, sigma_max={self.sigma_max}, "
            f"temperature={self.temperature}, offset={self.offset})"
        )
