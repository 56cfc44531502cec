"""DrQ-v2's networks (official ``drqv2.py``): convolutional encoder, actor and twin critics, as TensorDict modules.

The encoder maps stacked uint8 frames to a flat representation; the actor and the critic each have
their own trunk ``Linear(repr_dim, feature_dim) → LayerNorm → Tanh`` on that representation. The
critic's two Q heads share its trunk (as in DrQ-v2), so the twin critics are one module whose
output holds both values, not two stacked copies.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import Tensor, nn

__all__ = [
    "ACTION_KEY",
    "ENCODING_KEY",
    "PIXELS_KEY",
    "TWIN_VALUE_KEY",
    "VALUE_KEY",
    "Actor",
    "Critic",
    "Encoder",
    "encoder_output_size",
    "make_drqv2_modules",
    "weight_init",
]

PIXELS_KEY = "pixels"
"""The stacked frames, uint8 ``(frame_stack · 3, H, W)``."""
ENCODING_KEY = "encoding"
"""The encoder's output, float ``(repr_dim,)``."""
ACTION_KEY = "action"
VALUE_KEY = "state_action_value"
"""``min(Q1, Q2)``, ``(*batch, 1)``: the clipped double-Q value the actor, the target and LEAST use."""
TWIN_VALUE_KEY = "twin_state_action_value"
"""``(Q1, Q2)``, ``(*batch, 2)``: what the critic loss regresses."""

NUM_FILTERS = 32


def weight_init(module: nn.Module) -> None:
    """DrQ-v2's initialisation: orthogonal weights (gain √2 for convolutions), zero biases."""
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight.data)
        if module.bias is not None:
            module.bias.data.fill_(0.0)
    elif isinstance(module, (nn.Conv2d, nn.ConvTranspose2d)):
        nn.init.orthogonal_(module.weight.data, nn.init.calculate_gain("relu"))
        if module.bias is not None:
            module.bias.data.fill_(0.0)


def encoder_output_size(image_size: int) -> int:
    """Side of the encoder's feature map for a square ``image_size`` input (35 for 84)."""
    side = (image_size - 3) // 2 + 1 - 3 * 2
    if side < 1:
        raise ValueError(f"image_size must be >= 17 for DrQ-v2's four 3x3 convolutions, got {image_size}")
    return side


class Encoder(nn.Module):
    """Four 3×3 convolutions of 32 channels (the first with stride 2), ReLU after each, flattened.

    Input pixels (uint8 or float in ``[0, 255]``) are scaled to ``x / 255 − 0.5``. Any leading
    batch dimensions are accepted (an unbatched env gives none).

    Args:
        in_channels: stacked channels (9 for 3 RGB frames).
        image_size: side of the square input, to compute :attr:`repr_dim`.
    """

    def __init__(self, in_channels: int, image_size: int = 84, device: torch.device | None = None) -> None:
        super().__init__()
        self.repr_dim = NUM_FILTERS * encoder_output_size(image_size) ** 2
        self.convnet = nn.Sequential(
            nn.Conv2d(in_channels, NUM_FILTERS, 3, stride=2),
            nn.ReLU(),
            nn.Conv2d(NUM_FILTERS, NUM_FILTERS, 3, stride=1),
            nn.ReLU(),
            nn.Conv2d(NUM_FILTERS, NUM_FILTERS, 3, stride=1),
            nn.ReLU(),
            nn.Conv2d(NUM_FILTERS, NUM_FILTERS, 3, stride=1),
            nn.ReLU(),
        )
        self.apply(weight_init)
        self.to(device)

    def forward(self, pixels: Tensor) -> Tensor:
        batch = pixels.shape[:-3]
        x = pixels.reshape(-1, *pixels.shape[-3:]).float() / 255.0 - 0.5
        return self.convnet(x).reshape(*batch, -1)


def _trunk(repr_dim: int, feature_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(repr_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())


def _head(in_features: int, hidden_dim: int, out_features: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(in_features, hidden_dim),
        nn.ReLU(inplace=True),
        nn.Linear(hidden_dim, hidden_dim),
        nn.ReLU(inplace=True),
        nn.Linear(hidden_dim, out_features),
    )


class Actor(nn.Module):
    """Trunk, then an MLP with two hidden layers of ``hidden_dim``, squashed by tanh: the mean action.

    DrQ-v2's actor returns a truncated normal around this mean with the scheduled std; here the
    module is deterministic and the noise is added by the exploration module (acting) or by
    :func:`~torchrl_least.drqv2.loss.sample_clipped_action` (losses).
    """

    def __init__(
        self, repr_dim: int, action_dim: int, feature_dim: int = 50, hidden_dim: int = 1024,
        device: torch.device | None = None,
    ) -> None:
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)
        self.policy = _head(feature_dim, hidden_dim, action_dim)
        self.apply(weight_init)
        self.to(device)

    def forward(self, encoding: Tensor) -> Tensor:
        return torch.tanh(self.policy(self.trunk(encoding)))


class Critic(nn.Module):
    """One trunk, two Q heads (MLPs with two hidden layers of ``hidden_dim``) on ``[trunk(h), a]``.

    Returns ``(min(Q1, Q2), (Q1, Q2))`` with shapes ``(*batch, 1)`` and ``(*batch, 2)``.
    """

    def __init__(
        self, repr_dim: int, action_dim: int, feature_dim: int = 50, hidden_dim: int = 1024,
        device: torch.device | None = None,
    ) -> None:
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)
        self.q1 = _head(feature_dim + action_dim, hidden_dim, 1)
        self.q2 = _head(feature_dim + action_dim, hidden_dim, 1)
        self.apply(weight_init)
        self.to(device)

    def forward(self, encoding: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        h_action = torch.cat([self.trunk(encoding), action], dim=-1)
        twin = torch.cat([self.q1(h_action), self.q2(h_action)], dim=-1)
        return twin.amin(-1, keepdim=True), twin


def make_drqv2_modules(
    in_channels: int,
    action_dim: int,
    *,
    image_size: int = 84,
    feature_dim: int = 50,
    hidden_dim: int = 1024,
    device: torch.device | str | None = None,
) -> tuple[TensorDictModule, TensorDictModule, TensorDictModule]:
    """DrQ-v2's encoder, actor and critic as TensorDict modules.

    - encoder: ``pixels → encoding``;
    - actor: ``encoding → action`` (the tanh mean);
    - critic: ``(encoding, action) → (state_action_value, twin_state_action_value)``.

    Examples:
        >>> encoder, actor, critic = make_drqv2_modules(9, 6)
        >>> encoder.module.repr_dim
        39200
    """
    device = None if device is None else torch.device(device)
    encoder = Encoder(in_channels, image_size, device=device)
    actor = Actor(encoder.repr_dim, action_dim, feature_dim, hidden_dim, device=device)
    critic = Critic(encoder.repr_dim, action_dim, feature_dim, hidden_dim, device=device)
    return (
        TensorDictModule(encoder, in_keys=[PIXELS_KEY], out_keys=[ENCODING_KEY]),
        TensorDictModule(actor, in_keys=[ENCODING_KEY], out_keys=[ACTION_KEY]),
        TensorDictModule(critic, in_keys=[ENCODING_KEY, ACTION_KEY], out_keys=[VALUE_KEY, TWIN_VALUE_KEY]),
    )
