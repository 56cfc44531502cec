"""Fused deterministic actions of the TD3 and SAC actors, on top of :mod:`._fused`'s MLP forward.

The value hook needs the actor's deterministic action at the next observation on every env step
(and the fused losses on every update); TorchRL's actors end in a squashing module or a TanhNormal
that the plain MLP forward does not cover. These wrappers add that last step, read from the same
live parameters, so both actors of the recipes stay on the fused path.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn

from torchrl_least.modules._fused import _chain_forward, _FusedMLP, fused_mlp_forward

__all__ = ["fused_actor_forward"]


def fused_actor_forward(actor: nn.Module) -> _FusedMLP | _FusedTanhActor | _FusedTanhNormalLoc | None:
    """The deterministic action of ``actor`` under given parameters, fused, or None.

    Covers the two actors TorchRL's TD3 and SAC recipes build:

    - ``TensorDictSequential(TensorDictModule(MLP), TanhModule)`` (TD3): the MLP, then
      ``TanhModule``'s squashing into its bounds;
    - ``ProbabilisticActor(TensorDictModule(Sequential(MLP, NormalParamExtractor)))`` with a
      ``TanhNormal(tanh_loc=False)`` (SAC, REDQ): the deterministic sample, the loc squashed
      into ``[low, high]``.

    The result is ``(1, *batch, action_dim)`` like :func:`fused_mlp_forward`'s. Like it, the
    returned object also has the no-grad fast path ``prepare(params)`` / ``run(inputs, prepared)``.
    """
    from tensordict.nn import NormalParamExtractor, TensorDictSequential
    from torchrl.modules import ProbabilisticActor, TanhModule, TanhNormal

    plain = fused_mlp_forward(actor)
    if plain is not None:
        return plain
    if type(actor) is TensorDictSequential and len(actor.module) == 2 and isinstance(actor.module[1], TanhModule):
        body, squash = actor.module
        mlp = fused_mlp_forward(body, ("module", "0"))
        if mlp is None or len(squash.in_keys) != 1 or list(body.out_keys) != list(squash.in_keys):
            return None
        out_key = squash.out_keys[0]
        name = out_key if isinstance(out_key, str) else "_".join(out_key)
        low_key, high_key = ("module", "1", f"{name}_low"), ("module", "1", f"{name}_high")
        return _FusedTanhActor(mlp, low_key, high_key, squash.clamp, squash.non_trivial)

    if type(actor) is ProbabilisticActor and len(actor.module) == 2:
        body, head = actor.module
        if head.distribution_class is not TanhNormal or head.distribution_kwargs.get("tanh_loc", False):
            return None
        if not (type(body) is TensorDictModule and isinstance(body.module, nn.Sequential)
                and len(body.module) == 2 and isinstance(body.module[1], NormalParamExtractor)):
            return None
        mlp = _chain_forward(body.module[0], ("module", "0", "module", "0"), list(body.in_keys))
        if mlp is None:
            return None
        low = torch.as_tensor(head.distribution_kwargs.get("low", -1.0))
        high = torch.as_tensor(head.distribution_kwargs.get("high", 1.0))
        return _FusedTanhNormalLoc(mlp, low, high)

    return None


class _FusedTanhActor:
    """TD3's ``TensorDictSequential(MLP module, TanhModule)``: the MLP, then squashing into the bounds."""

    def __init__(self, mlp: _FusedMLP, low_key: tuple, high_key: tuple, clamp: bool, non_trivial: bool) -> None:
        self.mlp, self.in_keys = mlp, mlp.in_keys
        # the bounds are buffers of TanhModule, so they are read from params like the weights
        self._low_key, self._high_key = low_key, high_key
        self._clamp, self._non_trivial = clamp, non_trivial

    def _bounds(self, params: TensorDictBase) -> tuple[Tensor, Tensor]:
        low, high = params[self._low_key], params[self._high_key]
        if params.batch_dims:
            low, high = low.unsqueeze(-2), high.unsqueeze(-2)
        return low, high

    def _squash(self, feature: Tensor, low: Tensor, high: Tensor) -> Tensor:
        feature = feature.tanh()
        if self._clamp:
            eps = torch.finfo(feature.dtype).resolution
            feature = feature.clamp(-1 + eps, 1 - eps)
        if self._non_trivial:
            feature = low + (high - low) * (feature + 1) / 2
        return feature

    def __call__(self, inputs: TensorDictBase, params: TensorDictBase) -> Tensor:
        return self._squash(self.mlp(inputs, params), *self._bounds(params))

    def prepare(self, params: TensorDictBase) -> tuple:
        return self.mlp.prepare(params), *self._bounds(params)

    def run(self, inputs: Mapping[NestedKey, Tensor], prepared: tuple) -> Tensor:
        mlp, low, high = prepared
        return self._squash(self.mlp.run(inputs, mlp), low, high)


class _FusedTanhNormalLoc:
    """SAC's deterministic action: the TanhNormal's loc squashed into ``[low, high]``."""

    def __init__(self, mlp: _FusedMLP, low: Tensor, high: Tensor) -> None:
        self.mlp, self.in_keys = mlp, mlp.in_keys
        self._low, self._high = low, high

    def _squash(self, features: Tensor) -> Tensor:
        loc = features.chunk(2, dim=-1)[0]
        low, high = self._low.to(loc), self._high.to(loc)
        return low + (high - low) * (loc.tanh() + 1) / 2

    def __call__(self, inputs: TensorDictBase, params: TensorDictBase) -> Tensor:
        return self._squash(self.mlp(inputs, params))

    def prepare(self, params: TensorDictBase) -> tuple:
        return self.mlp.prepare(params)

    def run(self, inputs: Mapping[NestedKey, Tensor], prepared: tuple) -> Tensor:
        return self._squash(self.mlp.run(inputs, prepared))
