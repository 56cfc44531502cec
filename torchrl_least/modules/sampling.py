"""TanhNormalSampler: a SAC actor's random action at an env step, without building its distribution."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from tensordict.nn.probabilistic import InteractionType, interaction_type
from torch import nn

__all__ = ["TanhNormalSampler"]

# the TanhNormal arguments whose draw this module reproduces (tanh_loc=True squashes the loc first)
_SUPPORTED_KWARGS = {"low", "high", "tanh_loc", "safe_tanh"}


class TanhNormalSampler(TensorDictModuleBase):
    """Draws a TorchRL ``ProbabilisticActor``'s ``TanhNormal`` action as the actor does, in less Python.

    At every env step the actor builds a ``TanhNormal`` to draw one action (argument checks,
    a ``Normal``, an ``Independent``, the transformed distribution), which at batch 1 costs more
    Python than its 256-256 network costs arithmetic (``benchmarks/policy_draw.py``). This module
    runs the actor's own network, the draw of ``Normal.rsample`` (a standard normal ε of the
    loc's shape, ``loc + ε·scale``) and the distribution's own tanh (and affine) transforms, so
    the action, the ``loc`` and ``scale`` it writes, and the random stream after it are the
    actor's, bit for bit. Under any other
    interaction type (evaluation's deterministic mode) or with gradients enabled, it calls the
    actor itself. It holds the actor as a submodule and no state of its own.

    Covers the actor of SAC's and REDQ's recipes (TorchRL's SOTA form):
    ``ProbabilisticActor(TensorDictModule(nn.Sequential(net, NormalParamExtractor)), in_keys=["loc",
    "scale"], distribution_class=TanhNormal)``, drawing at random by default, without log-prob;
    anything else is refused with the reason.

    Args:
        actor: the ``ProbabilisticActor``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import NormalParamExtractor, TensorDictModule
        >>> from torchrl.modules import MLP, ProbabilisticActor, TanhNormal
        >>> net = torch.nn.Sequential(MLP(out_features=4, num_cells=[8]), NormalParamExtractor())
        >>> actor = ProbabilisticActor(TensorDictModule(net, ["observation"], ["loc", "scale"]),
        ...                            in_keys=["loc", "scale"], distribution_class=TanhNormal)
        >>> sampler = TanhNormalSampler(actor)
        >>> td = TensorDict(observation=torch.randn(1, 3), batch_size=[1])
        >>> with torch.no_grad():
        ...     _ = torch.manual_seed(0); by_actor = actor(td.clone())["action"]
        ...     _ = torch.manual_seed(0); by_sampler = sampler(td.clone())["action"]
        >>> torch.equal(by_actor, by_sampler)
        True
    """

    def __init__(self, actor: TensorDictModuleBase) -> None:
        super().__init__()
        self.actor = actor
        self._body, head = _parts(actor)
        self._head = head
        self._loc_key, self._scale_key = self._body.out_keys
        self._action_key = head.out_keys[0]
        self.in_keys = list(actor.in_keys)
        self.out_keys = list(actor.out_keys)
        self._transforms: tuple[tuple, list] | None = None  # (device, dtype) they were built for, the transforms

    def _transforms_for(self, tensordict: TensorDictBase, loc: torch.Tensor) -> list:
        """The transforms of the actor's own distribution, built once per device and dtype of ``loc``."""
        where = (loc.device, loc.dtype)
        if self._transforms is None or self._transforms[0] != where:
            self._transforms = (where, list(self.actor.get_dist(tensordict).transforms))
        return self._transforms[1]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        current = interaction_type()
        if (current or self._head.default_interaction_type) is not InteractionType.RANDOM or torch.is_grad_enabled():
            return self.actor(tensordict)
        loc, scale = self._body.module(*(tensordict[key] for key in self._body.in_keys))
        tensordict.set(self._loc_key, loc)
        tensordict.set(self._scale_key, scale)
        transforms = self._transforms_for(tensordict, loc)
        # Normal.rsample's draw: a standard normal of the broadcast shape, then loc + ε·scale
        noise = torch.empty(torch.broadcast_shapes(loc.shape, scale.shape), dtype=loc.dtype, device=loc.device)
        action = loc + noise.normal_() * scale
        for transform in transforms:
            action = transform(action)
        tensordict.set(self._action_key, action)
        return tensordict


def _parts(actor: nn.Module) -> tuple[TensorDictModule, nn.Module]:
    """``(network module, distribution head)`` of ``actor``, or a ValueError saying what does not fit."""
    from torchrl.modules import ProbabilisticActor, TanhNormal

    if type(actor) is not ProbabilisticActor or len(actor.module) != 2:
        raise ValueError(f"TanhNormalSampler needs a ProbabilisticActor of a network module and a head, got "
                         f"{type(actor).__name__}")
    body, head = actor.module
    if head.distribution_class is not TanhNormal:
        raise ValueError(f"TanhNormalSampler draws a TanhNormal, the actor's distribution is "
                         f"{head.distribution_class.__name__}")
    unsupported = set(head.distribution_kwargs) - _SUPPORTED_KWARGS
    if unsupported or head.distribution_kwargs.get("tanh_loc", False):
        raise ValueError("TanhNormalSampler reproduces TanhNormal(low, high, tanh_loc=False, safe_tanh), got "
                         f"distribution_kwargs {sorted(head.distribution_kwargs)} with tanh_loc="
                         f"{head.distribution_kwargs.get('tanh_loc', False)}")
    if getattr(head, "return_log_prob", False) or getattr(head, "num_samples", None) is not None:
        raise ValueError("TanhNormalSampler draws one action without its log-prob; the actor returns its "
                         "log-prob or several samples")
    if getattr(head, "safe", False):
        raise ValueError("TanhNormalSampler does not project onto the spec; the actor is built with safe=True")
    if not isinstance(head.in_keys, list) or list(head.in_keys) != ["loc", "scale"]:
        raise ValueError(f"TanhNormalSampler needs the distribution's in_keys ['loc', 'scale'], got {head.in_keys}")
    if not (type(body) is TensorDictModule and isinstance(body.module, nn.Sequential)
            and isinstance(body.module[-1], NormalParamExtractor) and list(body.out_keys) == ["loc", "scale"]):
        raise ValueError("TanhNormalSampler needs the network as TensorDictModule(nn.Sequential(..., "
                         "NormalParamExtractor), out_keys=['loc', 'scale'])")
    if len(head.out_keys) != 1:
        raise ValueError(f"TanhNormalSampler writes one action key, the actor's head writes {head.out_keys}")
    return body, head
