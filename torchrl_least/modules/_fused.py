"""A fused forward for stacks of plain MLPs, so the value hook stays cheap at env batch sizes.

TorchRL losses evaluate their critic ensemble with ``vmap`` over stacked parameters,
which costs ~0.4 ms of Python per call at batch 1 — more than the networks' arithmetic.
For the common case (a ``TensorDictModule`` whose network is a chain of ``nn.Linear``
and parameter-free activations, like TorchRL's ``MLP``), the same numbers come from one
``baddbmm`` per layer over all critics at once. The weights are looked up in the live
parameter tensordict at every call, so optimiser and target updates are always seen.
Anything else falls back to ``vmap``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.modules import MLP

__all__ = ["fused_mlp_forward"]

_ELEMENTWISE = (nn.ReLU, nn.Tanh, nn.ELU, nn.LeakyReLU, nn.SiLU, nn.GELU, nn.Sigmoid, nn.Identity,
                nn.Softplus, nn.Mish)


def _chain(module: nn.Module, prefix: tuple[str, ...]) -> list[tuple[tuple[str, ...], nn.Module]] | None:
    """``module`` flattened into (key, layer) pairs of Linear/elementwise layers, or None."""
    if isinstance(module, nn.Linear):
        return [(prefix, module)]
    if isinstance(module, _ELEMENTWISE):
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


def fused_mlp_forward(module: nn.Module) -> Callable[[TensorDictBase, TensorDictBase], Tensor] | None:
    """A function ``(inputs, params) -> (num_nets, *batch, out)`` equal to ``module`` under each params slice.

    ``params`` are stacked along a leading dimension (or unstacked for one network).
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
    layers = _chain(module.module, ("module",))
    if not layers or not isinstance(layers[0][1], nn.Linear):
        return None
    # nn.Sequential takes one input; torchrl's MLP concatenates several.
    if len(module.in_keys) > 1 and not isinstance(module.module, MLP):
        return None
    in_keys = list(module.in_keys)

    def forward(inputs: TensorDictBase, params: TensorDictBase) -> Tensor:
        # The env's inverse transforms may hand back a float64 action: compute in the weights' dtype.
        dtype = params[(*layers[0][0], "weight")].dtype
        x = torch.cat([inputs[key].to(dtype) for key in in_keys], dim=-1) if len(in_keys) > 1 else inputs[in_keys[0]].to(dtype)
        batch_shape = x.shape[:-1]
        x = x.reshape(1, -1, x.shape[-1])
        stacked = params.batch_dims == 1
        num_nets = params.batch_size[0] if stacked else 1
        x = x.expand(num_nets, -1, -1)
        for key, layer in layers:
            if isinstance(layer, nn.Linear):
                weight, bias = params[(*key, "weight")], params.get((*key, "bias"))
                if not stacked:
                    weight = weight.unsqueeze(0)
                    bias = None if bias is None else bias.unsqueeze(0)
                x = torch.bmm(x, weight.transpose(-1, -2)) if bias is None else torch.baddbmm(
                    bias.unsqueeze(1), x, weight.transpose(-1, -2)
                )
            else:
                x = layer(x)
        return x.reshape(num_nets, *batch_shape, x.shape[-1])

    return forward
