"""DrQ-v2's DDPG-style loss as a TorchRL ``LossModule``: augmented encoding, n-step twin-critic target, actor loss."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import LossModule

from torchrl_least.drqv2.augmentation import RandomShiftsAug
from torchrl_least.drqv2.networks import ACTION_KEY, ENCODING_KEY, PIXELS_KEY, TWIN_VALUE_KEY, VALUE_KEY
from torchrl_least.drqv2.returns import bootstrap_discount

__all__ = ["DrQv2Loss", "sample_clipped_action"]


def sample_clipped_action(
    mean: Tensor, stddev: float, clip: float | None, low: float = -1.0, high: float = 1.0, eps: float = 1e-6
) -> Tensor:
    """``clamp(mean + clamp(σ·ε, −clip, clip))``: DrQ-v2's ``TruncatedNormal.sample(clip)``.

    The final clamp to ``[low + eps, high − eps]`` is straight-through: the gradient with respect
    to ``mean`` is the identity, as in DrQ-v2, so the actor loss still moves a saturated mean.
    """
    noise = torch.randn_like(mean) * stddev
    if clip is not None:
        noise = noise.clamp(-clip, clip)
    action = mean + noise
    clamped = action.clamp(low + eps, high - eps)
    return action - action.detach() + clamped.detach()


class DrQv2Loss(LossModule):
    """The DrQ-v2 update (Yarats et al., 2021) for TorchRL modules.

    Per sampled batch, as DrQ-v2's ``update``:

    1. :meth:`encode`: random-shift both observations (:class:`RandomShiftsAug`), encode the
       current one with gradients (the encoder learns from the critic loss only) and the next one
       without.
    2. :meth:`critic_loss`: ``Σ_i (Q_i(h, a) − y)²`` over the twin heads, averaged over the batch,
       with ``y = R + γ^m (1 − terminated) · min Q̄(h', a')``, ``R`` and ``m`` the n-step reward and
       steps of the batch (``("next", "reward")``, ``"steps_to_next_obs"``) and ``a'`` the actor's
       mean plus clipped noise of the scheduled std. Q̄ are the target critics (trunk included);
       DrQ-v2 has no target encoder or target actor.
    3. :meth:`actor_loss`: ``−min(Q1, Q2)(h, a)`` with ``a`` the actor's mean plus clipped noise,
       on the detached encoding and through detached critic parameters (only the actor learns).

    The recipe steps the encoder and critic optimisers after (2) and the actor's after (3), like
    DrQ-v2; :meth:`forward` computes both losses at once for a single backward. The target critic
    follows with TorchRL's ``SoftUpdate(loss, tau=0.01)``.

    Args:
        encoder: ``pixels → encoding`` (a plain submodule: saved, optimised by the caller).
        actor: ``encoding → action`` (the deterministic tanh mean).
        critic: ``(encoding, action) → (state_action_value, twin_state_action_value)``.
        gamma: the per-step discount.
        stddev_clip: clip of the target and actor-loss action noise (DrQ-v2: 0.3).
        augmentation: the image augmentation (default ``RandomShiftsAug(pad=4)``).
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads and writes.

        Attributes:
            pixels: stacked frames (root and ``"next"``).
            encoding: the encoder's output, written by :meth:`encode`.
            action: the action taken.
            value: ``min(Q1, Q2)``.
            twin_value: ``(Q1, Q2)``.
            reward: the n-step reward, under ``"next"``.
            terminated: under ``"next"``.
            steps_to_next_obs: the n of each n-step transition (absent: 1).
        """

        pixels: NestedKey = PIXELS_KEY
        encoding: NestedKey = ENCODING_KEY
        action: NestedKey = ACTION_KEY
        value: NestedKey = VALUE_KEY
        twin_value: NestedKey = TWIN_VALUE_KEY
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"
        steps_to_next_obs: NestedKey = "steps_to_next_obs"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    actor_network: TensorDictModule
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams  # unused: DrQ-v2 has no target actor
    qvalue_network: TensorDictModule
    qvalue_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams

    def __init__(
        self,
        encoder: TensorDictModule,
        actor: TensorDictModule,
        critic: TensorDictModule,
        *,
        gamma: float = 0.99,
        stddev_clip: float = 0.3,
        augmentation: torch.nn.Module | None = None,
    ) -> None:
        super().__init__()
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        if stddev_clip < 0:
            raise ValueError(f"stddev_clip must be >= 0, got {stddev_clip!r}")
        self.encoder = encoder
        self.convert_to_functional(actor, "actor_network")
        self.convert_to_functional(critic, "qvalue_network", create_target_params=True)
        self.augmentation = RandomShiftsAug(4) if augmentation is None else augmentation
        self.gamma = float(gamma)
        self.stddev_clip = float(stddev_clip)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator: the n-step target is computed here, from the batch

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return [keys.pixels, keys.action, ("next", keys.pixels), ("next", keys.reward), ("next", keys.terminated),
                keys.steps_to_next_obs]

    @property
    def out_keys(self) -> list[str]:
        return ["loss_critic", "loss_actor", "q", "target_q"]

    # -- pieces of the update -------------------------------------------------------------------
    def encode(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the augmented encodings of the observation (with grad) and the next one (without)."""
        keys = self.tensor_keys
        batch_size = tensordict.batch_size
        pixels = self.augmentation(tensordict[keys.pixels].float())
        encoding = self.encoder(TensorDict({keys.pixels: pixels}, batch_size=batch_size))[keys.encoding]
        with torch.no_grad():
            next_pixels = self.augmentation(tensordict["next", keys.pixels].float())
            next_encoding = self.encoder(TensorDict({keys.pixels: next_pixels}, batch_size=batch_size))[keys.encoding]
        tensordict.set(keys.encoding, encoding)
        tensordict.set(("next", keys.encoding), next_encoding)
        return tensordict

    def _steps(self, tensordict: TensorDictBase) -> Tensor:
        steps = tensordict.get(self.tensor_keys.steps_to_next_obs, None)
        if steps is None:
            return torch.ones_like(tensordict["next", self.tensor_keys.reward], dtype=torch.long)
        return steps

    def critic_loss(self, tensordict: TensorDictBase, stddev: float) -> tuple[Tensor, dict[str, Tensor]]:
        """The twin critics' squared error to the n-step target; needs :meth:`encode` first.

        Returns the loss and detached diagnostics (``q``, ``target_q``).
        """
        keys = self.tensor_keys
        batch_size = tensordict.batch_size
        with torch.no_grad():
            next_td = TensorDict({keys.encoding: tensordict["next", keys.encoding]}, batch_size=batch_size)
            mean = self.actor_network(next_td)[keys.action]
            next_td.set(keys.action, sample_clipped_action(mean, stddev, self.stddev_clip))
            with self.target_qvalue_network_params.to_module(self.qvalue_network):
                target_value = self.qvalue_network(next_td)[keys.value]
            reward = tensordict["next", keys.reward]
            discount = bootstrap_discount(self._steps(tensordict), tensordict["next", keys.terminated], self.gamma)
            target = reward + discount.to(reward.dtype) * target_value
        current = TensorDict(
            {keys.encoding: tensordict[keys.encoding], keys.action: tensordict[keys.action]}, batch_size=batch_size
        )
        twin = self.qvalue_network(current)[keys.twin_value]
        loss = (twin - target).square().sum(-1).mean()
        return loss, {"q": twin.detach().mean(), "target_q": target.mean()}

    def actor_loss(self, tensordict: TensorDictBase, stddev: float) -> Tensor:
        """``−min(Q1, Q2)`` of the actor's noisy action, on the detached encoding; needs :meth:`encode` first."""
        keys = self.tensor_keys
        td = TensorDict({keys.encoding: tensordict[keys.encoding].detach()}, batch_size=tensordict.batch_size)
        mean = self.actor_network(td)[keys.action]
        td.set(keys.action, sample_clipped_action(mean, stddev, self.stddev_clip))
        # Detached critic parameters: the actor loss must not leave gradients on the critic.
        with self.qvalue_network_params.detach().to_module(self.qvalue_network):
            value = self.qvalue_network(td)[keys.value]
        return -value.mean()

    def forward(self, tensordict: TensorDictBase, stddev: float) -> TensorDictBase:
        """Both losses from the same parameters (one backward updates encoder, critic and actor).

        The recipe runs the pieces in DrQ-v2's order instead (critic step, then actor loss).
        """
        tensordict = self.encode(tensordict.copy())
        loss_critic, info = self.critic_loss(tensordict, stddev)
        loss_actor = self.actor_loss(tensordict, stddev)
        return TensorDict(loss_critic=loss_critic, loss_actor=loss_actor, **info)
