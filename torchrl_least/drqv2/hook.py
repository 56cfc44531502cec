"""LEAST's value hook for DrQ-v2: encode the pixels, then :class:`~torchrl_least.LEASTValueHook` on the encodings."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_least.drqv2.loss import DrQv2Loss
from torchrl_least.drqv2.networks import ACTION_KEY, ENCODING_KEY, PIXELS_KEY
from torchrl_least.keys import LEAST_KEYS
from torchrl_least.modules import LEASTValueHook

__all__ = ["EncodedValueHook", "make_drqv2_value_hook"]


class EncodedValueHook(TensorDictModuleBase):
    """Q̂ and G of a pixel transition: encodes ``s`` and ``s'`` in one call, then runs ``value_hook``.

    With DrQ-v2's modules (:func:`make_drqv2_value_hook`) this gives, for the transition
    ``(s, a, r, s', terminated)`` seen by the env at every step:

    - ``Q̂ = min(Q1, Q2)(enc(s), a)``, the online encoder and critics;
    - ``G = |r + γ (1 − terminated) · min(Q̄1, Q̄2)(enc(s'), μ(enc(s'))) − Q̂|``, with the target
      critics, the online encoder (DrQ-v2 has no target encoder) and the actor's deterministic
      mean μ (no exploration or target noise).

    G is a 1-step TD error at the per-step γ, although DrQ-v2 learns from 3-step returns: the env
    sees one transition at a time, and LEAST compares G across episodes at the same step, where
    the choice only scales it. The pixels are not augmented (the agent acts on un-shifted frames).

    The encodings are written into a private tensordict, never into the env's output: a
    39200-float encoding per step would otherwise travel with every collected frame.

    Args:
        encoder: ``pixels → encoding`` (the loss' live encoder).
        value_hook: a :class:`~torchrl_least.LEASTValueHook` over the encodings.
        pixels_key, encoding_key, action_key, reward_key, terminated_key: tensordict keys.
    """

    def __init__(
        self,
        encoder: TensorDictModule,
        value_hook: LEASTValueHook,
        *,
        pixels_key: NestedKey = PIXELS_KEY,
        encoding_key: NestedKey = ENCODING_KEY,
        action_key: NestedKey = ACTION_KEY,
        reward_key: NestedKey = "reward",
        terminated_key: NestedKey = "terminated",
    ) -> None:
        super().__init__()
        # Plain attributes: the networks belong to the loss and stay out of this module's state_dict.
        self.__dict__["_encoder"] = encoder
        self.__dict__["_value_hook"] = value_hook
        self.pixels_key = pixels_key
        self.encoding_key = encoding_key
        self.action_key = action_key
        self.reward_key = reward_key
        self.terminated_key = terminated_key
        self.in_keys = [pixels_key, action_key, ("next", pixels_key), ("next", reward_key), ("next", terminated_key)]
        self.out_keys = [LEAST_KEYS.q, LEAST_KEYS.td_error]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        device = next(self._encoder.parameters()).device
        batch_size = tensordict.batch_size
        pixels = torch.stack([tensordict[self.pixels_key], tensordict["next", self.pixels_key]]).to(device)
        encoding, next_encoding = self._encoder(TensorDict({self.pixels_key: pixels}, batch_size=[2, *batch_size]))[
            self.encoding_key
        ].unbind(0)
        encoded = TensorDict(
            {
                self.encoding_key: encoding,
                # The env's transforms have already cast the action back to the base env's dtype
                # (DMC: float64) when LEAST sees the step: cast it to the networks'.
                self.action_key: tensordict[self.action_key].to(device, encoding.dtype),
                "next": {
                    self.encoding_key: next_encoding,
                    self.reward_key: tensordict["next", self.reward_key],
                    self.terminated_key: tensordict["next", self.terminated_key],
                },
            },
            batch_size=batch_size,
        ).to(device)
        encoded = self._value_hook(encoded)
        for key in self.out_keys:
            tensordict.set(key, encoded[key].to(tensordict.device))
        return tensordict

    def __repr__(self) -> str:
        return f"{type(self).__name__}(value_hook={self._value_hook!r})"


def make_drqv2_value_hook(loss: DrQv2Loss) -> EncodedValueHook:
    """LEAST's hook on a :class:`~torchrl_least.drqv2.DrQv2Loss`: its live encoder, critics, target critics and actor.

    The generic :class:`~torchrl_least.LEASTValueHook` runs on the encodings with the twin critic
    module, whose ``state_action_value`` output is already ``min(Q1, Q2)`` (so its reduction over
    a critic dimension of size one is a no-op), the target critics' parameters for the bootstrap
    and the online actor's own parameters for μ.
    """
    keys = loss.tensor_keys
    hook = LEASTValueHook(
        loss.actor_network,
        loss.qvalue_network,
        critic_params=loss.qvalue_network_params,
        target_critic_params=loss.target_qvalue_network_params,
        actor_params=None,  # μ: the online actor (DrQ-v2 has no target actor)
        gamma=loss.gamma,
        reduction="min",
        action_key=keys.action,
        critic_value_key=keys.value,
        reward_key=keys.reward,
        terminated_key=keys.terminated,
    )
    return EncodedValueHook(
        loss.encoder,
        hook,
        pixels_key=keys.pixels,
        encoding_key=keys.encoding,
        action_key=keys.action,
        reward_key=keys.reward,
        terminated_key=keys.terminated,
    )
