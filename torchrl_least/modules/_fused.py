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

__all__ = ["fused_mlp_forward", "fused_actor_forward"]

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


def fused_mlp_forward(
    module: nn.Module, prefix: tuple[str, ...] = ()
) -> Callable[[TensorDictBase, TensorDictBase], Tensor] | None:
    """A function ``(inputs, params) -> (num_nets, *batch, out)`` equal to ``module`` under each params slice.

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


def _chain_forward(network: nn.Module, prefix: tuple[str, ...], in_keys: list):
    """The fused forward of ``network`` (parameters under ``prefix``) on ``in_keys``, or None."""
    layers = _chain(network, prefix)
    if not layers or not isinstance(layers[0][1], nn.Linear):
        return None
    first_weight = (*layers[0][0], "weight")
    # the activations' own forward: the same function without nn.Module's call machinery
    steps = [(key, None) if isinstance(layer, nn.Linear) else (key, layer.forward) for key, layer in layers]
    leaves_cache: dict[int, tuple[Tensor, list]] = {}

    def leaves(params: TensorDictBase) -> list:
        """``[(weight, bias) | activation]`` per layer, from ``params``.

        The lookups are cached per params tensordict (they cost more than the arithmetic at
        batch 1). Optimisers and target updates write in place, so cached tensors stay live;
        a tensordict whose first weight is no longer the cached one is looked up again.
        """
        first = params[first_weight]
        cached = leaves_cache.get(id(params))
        if cached is not None and cached[0] is first:
            return cached[1]
        plan = [
            (params[(*key, "weight")], params.get((*key, "bias"))) if activation is None else activation
            for key, activation in steps
        ]
        if first.grad_fn is not None:
            # computed parameters (REDQ's concatenated ensemble): new every call, and caching them
            # would keep their autograd graph alive
            return plan
        if len(leaves_cache) >= 8:  # transient tensordicts (detached views) come and go
            leaves_cache.clear()
        leaves_cache[id(params)] = (first, plan)
        return plan

    def forward(inputs: TensorDictBase, params: TensorDictBase, per_net: bool = False) -> Tensor:
        plan = leaves(params)
        stacked = params.batch_dims == 1
        # The env's inverse transforms may hand back a float64 action: compute in the weights' dtype.
        dtype = plan[0][0].dtype
        x = torch.cat([inputs[key].to(dtype) for key in in_keys], dim=-1)
        num_nets = params.batch_size[0] if stacked else 1
        if per_net:  # inputs already stacked per network: input i goes through network i
            if x.shape[0] != num_nets:
                raise ValueError(f"per_net inputs have {x.shape[0]} stacks for {num_nets} networks")
            batch_shape = x.shape[1:-1]
            x = x.reshape(num_nets, -1, x.shape[-1])
        else:
            batch_shape = x.shape[:-1]
            x = x.reshape(1, -1, x.shape[-1]).expand(num_nets, -1, -1)
        for step in plan:
            if type(step) is tuple:
                weight, bias = step
                if not stacked:
                    weight = weight.unsqueeze(0)
                    bias = None if bias is None else bias.unsqueeze(0)
                x = torch.bmm(x, weight.transpose(-1, -2)) if bias is None else torch.baddbmm(
                    bias.unsqueeze(1), x, weight.transpose(-1, -2)
                )
            else:
                x = step(x)
        if x.dtype != dtype:  # under bf16 autocast: the matmuls ran in bf16, what follows is fp32
            x = x.to(dtype)
        return x.reshape(num_nets, *batch_shape, x.shape[-1])

    return forward


def fused_actor_forward(actor: nn.Module) -> Callable[[TensorDictBase, TensorDictBase], Tensor] | None:
    """The deterministic action of ``actor`` under given parameters, fused, or None.

    Covers the two actors TorchRL's TD3 and SAC recipes build:

    - ``TensorDictSequential(TensorDictModule(MLP), TanhModule)`` (TD3): the MLP, then
      ``TanhModule``'s squashing into its bounds;
    - ``ProbabilisticActor(TensorDictModule(Sequential(MLP, NormalParamExtractor)))`` with a
      ``TanhNormal(tanh_loc=False)`` (SAC, REDQ): the deterministic sample, the loc squashed
      into ``[low, high]``.

    The result is ``(1, *batch, action_dim)`` like :func:`fused_mlp_forward`'s.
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
        # the bounds are buffers of TanhModule, so they are read from params like the weights
        low_key, high_key = ("module", "1", f"{name}_low"), ("module", "1", f"{name}_high")

        def td3_forward(inputs: TensorDictBase, params: TensorDictBase) -> Tensor:
            low, high = params[low_key], params[high_key]
            if params.batch_dims:
                low, high = low.unsqueeze(-2), high.unsqueeze(-2)
            feature = mlp(inputs, params).tanh()
            if squash.clamp:
                eps = torch.finfo(feature.dtype).resolution
                feature = feature.clamp(-1 + eps, 1 - eps)
            if squash.non_trivial:
                feature = low + (high - low) * (feature + 1) / 2
            return feature

        return td3_forward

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

        def sac_forward(inputs: TensorDictBase, params: TensorDictBase) -> Tensor:
            loc = mlp(inputs, params).chunk(2, dim=-1)[0]
            return low.to(loc) + (high.to(loc) - low.to(loc)) * (loc.tanh() + 1) / 2

        return sac_forward

    return None
