"""A fused forward for stacks of plain MLPs, so the value hook stays cheap at env batch sizes.

TorchRL losses evaluate their critic ensemble with ``vmap`` over stacked parameters,
which costs ~0.4 ms of Python per call at batch 1 — more than the networks' arithmetic.
For the common case (a ``TensorDictModule`` whose network is a chain of ``nn.Linear``,
parameter-free activations, ``nn.Dropout`` and ``nn.LayerNorm``, like TorchRL's ``MLP`` and
DroQ's critics), the same numbers come from one ``baddbmm`` per layer over all critics at once.
Dropout draws one mask over all critics, as ``vmap(randomness="different")`` does, and follows
the layer's own ``training`` flag. The weights are the live parameter
tensordict's own tensors (views of them on the value hook's no-grad path), so optimiser and
target updates are always seen.
Anything else falls back to ``vmap``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torch.nn import functional as F
from torchrl.modules import MLP

__all__ = ["fused_mlp_forward"]

_ELEMENTWISE = (nn.ReLU, nn.Tanh, nn.ELU, nn.LeakyReLU, nn.SiLU, nn.GELU, nn.Sigmoid, nn.Identity,
                nn.Softplus, nn.Mish, nn.Dropout)


class _Norm(NamedTuple):
    """A layer norm step: the affine weight and bias (``None`` without them), its shape and eps."""

    weight: Tensor | None
    bias: Tensor | None
    shape: tuple[int, ...]
    eps: float

    def map(self, fn) -> _Norm:
        """The same step with ``fn`` applied to its tensors."""
        return self._replace(weight=None if self.weight is None else fn(self.weight),
                             bias=None if self.bias is None else fn(self.bias))


def _chain(module: nn.Module, prefix: tuple[str, ...]) -> list[tuple[tuple[str, ...], nn.Module]] | None:
    """``module`` flattened into (key, layer) pairs of Linear/elementwise layers, or None."""
    if isinstance(module, nn.Linear):
        return [(prefix, module)]
    if isinstance(module, _ELEMENTWISE):
        return [(prefix, module)]
    if type(module) is nn.LayerNorm and len(module.normalized_shape) == 1:
        return [(prefix, module)]
    if type(module) in (nn.Sequential, MLP):
        layers = []
        for name, child in module.named_children():
            sub = _chain(child, (*prefix, name))
            if sub is None:
                return None
            layers.extend(sub)
        return layers
    return None


def fused_mlp_forward(module: nn.Module, prefix: tuple[str, ...] = ()) -> _FusedMLP | None:
    """A callable ``(inputs, params) -> (num_nets, *batch, out)`` equal to ``module`` under each params slice.

    With ``per_net=True`` the inputs carry a leading network dimension and slice ``i`` goes
    through network ``i``.

    ``params`` are stacked along a leading dimension (or unstacked for one network); ``prefix``
    is where ``module``'s parameters sit in them (``()`` when ``params`` are its own).
    Returns ``None`` when ``module`` is not a ``TensorDictModule`` over a plain MLP with
    one output, in which case callers should use ``vmap``.
    """
    # ValueOperator, Actor and SafeModule are TensorDictModules that keep its forward.
    if (
        not isinstance(module, TensorDictModule)
        or type(module).forward is not TensorDictModule.forward
        or len(module.out_keys) != 1
    ):
        return None
    # nn.Sequential takes one input; torchrl's MLP concatenates several.
    if len(module.in_keys) > 1 and not isinstance(module.module, MLP):
        return None
    return _chain_forward(module.module, (*prefix, "module"), list(module.in_keys))


def _chain_forward(network: nn.Module, prefix: tuple[str, ...], in_keys: list) -> _FusedMLP | None:
    """The fused forward of ``network`` (parameters under ``prefix``) on ``in_keys``, or None."""
    layers = _chain(network, prefix)
    if not layers or not isinstance(layers[0][1], nn.Linear):
        return None
    return _FusedMLP(layers, in_keys)


class _FusedMLP:
    """``(inputs, params[, per_net]) -> (num_nets, *batch, out)``: a chain of Linear layers and activations.

    Calling it looks the weights up in ``params`` (cached, see :meth:`leaves`) and works with
    autograd. :meth:`prepare` and :meth:`run` are the no-grad fast path of the value hook: the
    per-layer views (transposed weights, unsqueezed biases) are made once per parameter
    tensordict, so a batch-1 forward is the arithmetic and little else. Both give the same
    numbers: the same operations on the same tensors.
    """

    def __init__(self, layers: list[tuple[tuple[str, ...], nn.Module]], in_keys: list) -> None:
        self.in_keys = in_keys
        self._first_weight = (*layers[0][0], "weight")
        # the activations' own forward: the same function without nn.Module's call machinery (a
        # Dropout's reads its live training flag); a layer norm is a step with parameters
        self._steps = [(key, None) if isinstance(layer, nn.Linear)
                       else (key, layer) if isinstance(layer, nn.LayerNorm) else (key, layer.forward)
                       for key, layer in layers]
        self._leaves_cache: dict[int, tuple[Tensor, list]] = {}
        self._prepared_cache: dict[int, tuple[Tensor, list, tuple[int, list]]] = {}

    def leaves(self, params: TensorDictBase) -> list:
        """``[(weight, bias) | activation]`` per layer, from ``params``.

        The lookups are cached per params tensordict (they cost more than the arithmetic at
        batch 1). Optimisers and target updates write in place, so cached tensors stay live;
        a tensordict whose first weight is no longer the cached one is looked up again.
        """
        first = params[self._first_weight]
        cached = self._leaves_cache.get(id(params))
        if cached is not None and cached[0] is first:
            return cached[1]
        plan = [
            (params[(*key, "weight")], params.get((*key, "bias"))) if activation is None
            else _Norm(params.get((*key, "weight")), params.get((*key, "bias")), tuple(activation.normalized_shape),
                       activation.eps) if isinstance(activation, nn.LayerNorm)
            else activation
            for key, activation in self._steps
        ]
        if first.grad_fn is not None:
            # computed parameters (REDQ's concatenated ensemble): new every call, and caching them
            # would keep their autograd graph alive
            return plan
        if len(self._leaves_cache) >= 8:  # transient tensordicts (detached views) come and go
            self._leaves_cache.clear()
        self._leaves_cache[id(params)] = (first, plan)
        return plan

    def __call__(
        self, inputs: TensorDictBase, params: TensorDictBase, per_net: bool = False, *,
        detach: bool = False, first: int | None = None,
    ) -> Tensor:
        """Run the chain; ``detach`` uses the weights without their gradient, ``first`` only the first networks.

        ``detach=True, first=1`` gives what ``params.detach()[0]`` would, without building two
        tensordicts (~0.1–0.2 ms at every TD3 actor step): the same tensors, viewed.
        """
        plan = self.leaves(params)
        stacked = params.batch_dims == 1
        num_nets = params.batch_size[0] if stacked else 1
        if first is not None:
            if not stacked or not 1 <= first <= num_nets:
                raise ValueError(f"first={first} needs parameters stacked along at least {first} networks")
            num_nets = first
        if detach or first is not None:
            plan = [
                tuple(None if t is None else _view(t, detach, first) for t in step) if type(step) is tuple
                else step.map(lambda t: _view(t, detach, first)) if type(step) is _Norm else step
                for step in plan
            ]
        # The env's inverse transforms may hand back a float64 action: compute in the weights' dtype.
        dtype = plan[0][0].dtype
        x = torch.cat([inputs[key].to(dtype) for key in self.in_keys], dim=-1)
        if per_net:  # inputs already stacked per network: input i goes through network i
            if x.shape[0] != num_nets:
                raise ValueError(f"per_net inputs have {x.shape[0]} stacks for {num_nets} networks")
            batch_shape = x.shape[1:-1]
            x = x.reshape(num_nets, -1, x.shape[-1])
        else:
            batch_shape = x.shape[:-1]
            x = x.reshape(1, -1, x.shape[-1]).expand(num_nets, -1, -1)
        x = _apply_layers(x, _layer_views(plan, stacked))
        if x.dtype != dtype:  # under bf16 autocast: the matmuls ran in bf16, what follows is fp32
            x = x.to(dtype)
        return x.reshape(num_nets, *batch_shape, x.shape[-1])

    def prepare(self, params: TensorDictBase) -> tuple[int, torch.dtype, list]:
        """``(num_nets, dtype, layers)`` for :meth:`run`, cached per params tensordict.

        ``layers`` holds, per Linear, the bias as ``(num_nets, 1, out)`` and the weight as
        ``(num_nets, in, out)``: views, made without autograd, so in-place optimiser and target
        updates show through them. A tensordict whose first weight is another tensor, or any of
        whose weights and biases has moved storage (``.to()``, ``.data =`` on any layer), is
        prepared again (``load_state_dict`` copies in place and moves none). Only for use without grad.
        """
        first = params[self._first_weight]
        cached = self._prepared_cache.get(id(params))
        if cached is not None and cached[0] is first and all(t.data_ptr() == p for t, p in cached[1]):
            return cached[2]
        stacked = params.batch_dims == 1
        plan = self.leaves(params)
        with torch.no_grad():
            layers = _layer_views(plan, stacked)
        prepared = (params.batch_size[0] if stacked else 1, first.dtype, layers)
        if first.grad_fn is None:
            if len(self._prepared_cache) >= 8:
                self._prepared_cache.clear()
            tensors = [t for step in plan if type(step) in (tuple, _Norm) for t in step[:2] if t is not None]
            self._prepared_cache[id(params)] = (first, [(t, t.data_ptr()) for t in tensors], prepared)
        return prepared

    def run(self, inputs: Mapping[NestedKey, Tensor], prepared: tuple[int, torch.dtype, list]) -> Tensor:
        """``(num_nets, *batch, out)`` from ``inputs`` (a tensordict or a dict of its ``in_keys``) with prepared layers."""
        num_nets, dtype, layers = prepared
        x = torch.cat([inputs[key].to(dtype) for key in self.in_keys], dim=-1)
        batch_shape = x.shape[:-1]
        x = _apply_layers(x.reshape(1, -1, x.shape[-1]).expand(num_nets, -1, -1), layers)
        if x.dtype != dtype:
            x = x.to(dtype)
        return x.reshape(num_nets, *batch_shape, x.shape[-1])


def _layer_views(plan: list, stacked: bool) -> list:
    """Per Linear ``(bias as (N, 1, out) or None, weight as (N, in, out))``, views of ``plan``'s tensors."""
    layers = []
    for step in plan:
        if type(step) is tuple:
            weight, bias = step
            if not stacked:
                weight = weight.unsqueeze(0)
                bias = None if bias is None else bias.unsqueeze(0)
            layers.append((None if bias is None else bias.unsqueeze(1), weight.transpose(-1, -2)))
        elif type(step) is _Norm:  # weight and bias as (N, 1, features), to broadcast over the batch
            layers.append(step.map(lambda t: (t if stacked else t.unsqueeze(0)).unsqueeze(1)))
        else:
            layers.append(step)
    return layers


def _apply_layers(x: Tensor, layers: list) -> Tensor:
    """``x`` (``(N, B, in)``) through ``layers`` from :func:`_layer_views`: one (b)addbmm per Linear."""
    for step in layers:
        if type(step) is tuple:
            bias, weight_t = step
            x = torch.bmm(x, weight_t) if bias is None else torch.baddbmm(bias, x, weight_t)
        elif type(step) is _Norm:
            x = F.layer_norm(x, step.shape, eps=step.eps)
            x = x if step.weight is None else x * step.weight
            x = x if step.bias is None else x + step.bias
        else:
            x = step(x)
    return x


def _view(tensor: Tensor, detach: bool, first: int | None) -> Tensor:
    tensor = tensor.detach() if detach else tensor
    return tensor if first is None else tensor[:first]
