"""The critic's fraction of active units (FAU), the paper's plasticity metric, for every recipe's loss.

Below both ``training`` and ``drqv2``: :func:`critic_fau` reads TorchRL's TD3 / SAC / REDQ losses
and DrQ-v2's (whose pixels it encodes first) by what they hold, importing neither.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = [
    "FAU_ACTIVATIONS",
    "FAU_SAMPLES",
    "critic_fau",
    "fraction_active_units",
]

FAU_SAMPLES = 256
"""Replay transitions :func:`critic_fau` runs the critic on."""


FAU_ACTIVATIONS = (nn.ReLU, nn.LeakyReLU, nn.ELU)
"""Activations whose output is positive exactly where the unit's input is: the units FAU counts."""


@torch.no_grad()
def fraction_active_units(
    module: nn.Module,
    inputs,
    *,
    scope: nn.Module | None = None,
    activation_types: tuple[type[nn.Module], ...] = (nn.ReLU,),
) -> float:
    """The fraction of active units (FAU): hidden units with a positive activation, pooled.

    Why: the paper (Appendix "Measurement", after Ma et al., 2023) tracks a network's plasticity
    by ψ = Σₙ 1(aₙ(x) > 0) / N; a falling FAU means units that no longer respond to any input.
    One forward of ``module`` on ``inputs`` with a forward hook on every ``activation_types``
    module inside ``scope``; the count is pooled over the batch and all those layers.

    Args:
        module: the network to run.
        inputs: its input: a tensordict (a TensorDict module), a tensor, or a tuple of tensors.
        scope: the sub-module whose activations are counted (default: ``module``), e.g. one
            head of a twin critic.
        activation_types: the activation modules whose outputs are the units.

    Returns:
        A float in ``[0, 1]``.

    Examples:
        >>> net = nn.Sequential(nn.Linear(1, 2), nn.ReLU(), nn.Linear(2, 1))
        >>> with torch.no_grad():
        ...     _ = net[0].weight.copy_(torch.tensor([[1.0], [-1.0]])), net[0].bias.zero_()
        >>> fraction_active_units(net, torch.tensor([[1.0], [2.0]]))  # unit 1 on, unit 2 off
        0.5
    """
    scope = module if scope is None else scope
    layers = [layer for layer in scope.modules() if isinstance(layer, activation_types)]
    if not layers:
        names = [cls.__name__ for cls in activation_types]
        raise ValueError(f"scope has no activation module of type {names}: FAU counts their outputs")
    counts: list[tuple[torch.Tensor, int]] = []

    def count(_module, _inputs, output):
        counts.append(((output > 0).sum(), output.numel()))

    handles = [layer.register_forward_hook(count) for layer in layers]
    try:
        module(*inputs) if isinstance(inputs, tuple) else module(inputs)
    finally:
        for handle in handles:
            handle.remove()
    total = sum(numel for _, numel in counts)
    if total == 0:
        raise ValueError("module ran none of the activation modules in scope on these inputs")
    return float(torch.stack([active for active, _ in counts]).sum()) / total


@torch.no_grad()
def critic_fau(loss_module, replay_buffer, max_samples: int = FAU_SAMPLES) -> dict[str, float]:
    """``{"train/critic_fau": ψ}``: the FAU of the first critic of ``loss_module`` on replay transitions.

    The first critic of the ensemble runs with its live parameters in eval mode (no dropout)
    on up to ``max_samples`` transitions of a replay sample drawn with a forked RNG, so the
    training's random stream is the same with and without this diagnostic. Its units are the
    outputs of its ReLU-like activations (:data:`FAU_ACTIVATIONS`, positive = active); a critic
    with none (``network.activation=tanh``) gives ``{}``. DrQ-v2 (a loss with an ``encoder``):
    the pixels are encoded first (no augmentation) and the units are those of Q1, the first of
    its twin heads.

    Args:
        loss_module: a TorchRL TD3 / SAC / REDQ loss or the DrQ-v2 loss.
        replay_buffer: anything with a ``sample()`` returning a batch of transitions.
        max_samples: the batch is cut to this many transitions.
    """
    critic = loss_module.qvalue_network
    scope = getattr(getattr(critic, "module", None), "q1", critic)  # DrQ-v2's twin critic: Q1 only
    if not any(isinstance(layer, FAU_ACTIVATIONS) for layer in scope.modules()):
        return {}
    params = loss_module.qvalue_network_params
    if params.batch_dims:
        params = params[0]  # the ensemble's parameters are stacked along a first dimension
    # The sample's random draws (CPU, or the GPU of a CUDA storage) must not shift the training's stream.
    cuda = list(range(torch.cuda.device_count())) if torch.cuda.is_initialized() else []
    with torch.random.fork_rng(devices=cuda):
        batch = replay_buffer.sample()
    batch = batch.reshape(-1)[:max_samples].to(params.device)
    encoder = getattr(loss_module, "encoder", None)
    if encoder is not None:
        batch = encoder(batch)
    training = critic.training
    critic.eval()
    try:
        with params.to_module(critic):
            fau = fraction_active_units(
                critic, batch.select(*critic.in_keys), scope=scope, activation_types=FAU_ACTIVATIONS
            )
    finally:
        critic.train(training)
    return {"train/critic_fau": fau}
