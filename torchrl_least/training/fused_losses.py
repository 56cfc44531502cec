"""TorchRL's TD3, SAC and REDQ losses computed with fused network forwards: same numbers, less overhead.

TorchRL's losses evaluate a critic ensemble with ``vmap`` over stacked parameters and move
every intermediate through tensordicts. On a CPU at batch 256 that costs ~2.5 ms of Python per
TD3 value loss on top of ~1.3 ms of arithmetic. When the networks are the recipes' usual ones (a
TorchRL ``MLP`` critic, with DroQ's dropout and layer norm or without, TD3's MLP +
``TanhModule`` actor, SAC's MLP + ``NormalParamExtractor`` + ``TanhNormal`` actor), the
classes here compute the same losses with one ``baddbmm`` per layer over all critics, reading
the loss module's own parameter tensordicts at every call. They do
the same random draws in the same order as the TorchRL loss, so on the same batch and RNG state
they give the same losses and gradients (to float rounding; ``tests/test_fused_losses.py``).

Everything stateful stays in the TorchRL loss module: optimisers, ``SoftUpdate``, checkpoints,
``LEASTValueHook.from_loss`` and ``make_value_estimator`` work on it unchanged. A fused loss is
a view that evaluates it faster. Unlike TorchRL's losses it does not write the ``"td_error"``
priority back into the sampled batch: the recipes' replay is uniform (prioritized replay needs
torchrl's C++ extension, which does not load against the pinned torch).

Example:
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> from torchrl.modules import MLP, TanhModule, ValueOperator
    >>> from tensordict.nn import TensorDictModule, TensorDictSequential
    >>> from torchrl.objectives import TD3Loss
    >>> spec = Bounded(-1.0, 1.0, (2,))
    >>> actor = TensorDictSequential(
    ...     TensorDictModule(MLP(in_features=3, out_features=2, num_cells=[8]), ["observation"], ["param"]),
    ...     TanhModule(["param"], ["action"], spec=spec))
    >>> critic = ValueOperator(MLP(in_features=5, out_features=1, num_cells=[8]), in_keys=["action", "observation"])
    >>> loss = TD3Loss(actor, critic, action_spec=spec)
    >>> fused = fuse_loss(loss)
    >>> type(fused).__name__
    'FusedTD3Loss'
"""

from __future__ import annotations

import logging

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import Tensor
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import LossModule, REDQLoss, SACLoss, TD3Loss
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value import TD0Estimator

from torchrl_least.modules._fused import _chain_forward, fused_mlp_forward
from torchrl_least.modules._fused_actor import fused_actor_forward

__all__ = ["FusedREDQLoss", "FusedSACLoss", "FusedTD3Loss", "fuse_loss", "fusable"]

log = logging.getLogger("torchrl_least.training")


class _NotFusable(ValueError):
    """The loss' networks or settings are outside what the fused path reproduces."""


def _check_common(loss_module: LossModule) -> None:
    if getattr(loss_module, "reduction", "mean") != "mean":
        raise _NotFusable(f"reduction={loss_module.reduction!r} (only 'mean')")
    if not isinstance(loss_module.value_estimator, TD0Estimator):
        raise _NotFusable(f"value estimator {type(loss_module.value_estimator).__name__} (only TD0)")
    in_keys = loss_module.qvalue_network.in_keys
    if len(in_keys) != 2 or set(in_keys) != {"action", "observation"}:
        raise _NotFusable(f"critic in_keys {loss_module.qvalue_network.in_keys} (expected action and observation)")


def _critic_forward(loss_module: LossModule):
    forward = fused_mlp_forward(loss_module.qvalue_network)
    if forward is None:
        raise _NotFusable(
            "the critic is not a TensorDictModule over an MLP of Linear layers, activations, dropout"
            " and 1-d layer norms"
        )
    has_dropout = any(isinstance(m, torch.nn.Dropout) for m in loss_module.qvalue_network.modules())
    if has_dropout and loss_module.vmap_randomness != "different":
        # the fused forward draws one dropout mask per critic, which is vmap's "different"
        raise _NotFusable(f"dropout critics with vmap_randomness={loss_module.vmap_randomness!r} (only 'different')")
    return forward


def _td0_target(loss_module: LossModule, sampled: TensorDictBase, next_value: Tensor) -> Tensor:
    """``r + γ (1 − terminated) V'`` exactly as ``TD0Estimator.value_estimate`` (shapes ``(B, 1)``)."""
    estimator = loss_module.value_estimator
    reward = sampled["next", estimator.tensor_keys.reward]
    terminated = sampled["next", estimator.tensor_keys.terminated]
    gamma = estimator.gamma
    return reward + gamma * (~terminated).int() * next_value


def _tanh_normal_parts(actor: ProbabilisticActor):
    """``(mlp_forward, param_extractor, distribution_kwargs)`` of a recipe-style SAC actor, or raise."""
    if type(actor) is not ProbabilisticActor or len(actor.module) != 2:
        raise _NotFusable("the actor is not a ProbabilisticActor(TensorDictModule, distribution head)")
    body, head = actor.module
    if head.distribution_class is not TanhNormal:
        raise _NotFusable(f"actor distribution {head.distribution_class.__name__} (only TanhNormal)")
    if not (type(body) is TensorDictModule and isinstance(body.module, torch.nn.Sequential)
            and len(body.module) == 2 and isinstance(body.module[1], NormalParamExtractor)
            and list(body.out_keys) == ["loc", "scale"] and list(body.in_keys) == ["observation"]):
        raise _NotFusable("the actor body is not TensorDictModule(Sequential(MLP, NormalParamExtractor))")
    mlp = _chain_forward(body.module[0], ("module", "0", "module", "0"), list(body.in_keys))
    if mlp is None:
        raise _NotFusable("the actor's network is not a plain MLP")
    return mlp, body.module[1], dict(head.distribution_kwargs)


def _rsample_log_prob(dist: TanhNormal) -> tuple[Tensor, Tensor]:
    # the same call SACLoss and REDQLoss make (compute_rsample_log_prob / rsample_and_log_prob)
    from torchrl.objectives.sac import compute_rsample_log_prob

    return compute_rsample_log_prob(dist)


class FusedTD3Loss:
    """``TD3Loss.value_loss`` and ``TD3Loss.actor_loss`` with fused forwards.

    Args:
        loss_module: a ``TD3Loss`` whose critic is an MLP ``ValueOperator`` on
            ``(action, observation)`` and whose actor is an MLP module, or
            ``TensorDictSequential(MLP module, TanhModule)`` as in the recipes, with a TD(0) value estimator and ``reduction="mean"``.

    Raises:
        ValueError: if the loss' networks or settings are not ones this class reproduces.
    """

    def __init__(self, loss_module: TD3Loss) -> None:
        if not isinstance(loss_module, TD3Loss):
            raise _NotFusable(f"loss_module must be a TD3Loss, got {type(loss_module).__name__}")
        _check_common(loss_module)
        actor = loss_module.actor_network
        self._actor = None if isinstance(actor, ProbabilisticActor) else fused_actor_forward(actor)
        if self._actor is None:
            raise _NotFusable(
                "the actor is neither a TensorDictModule over a plain MLP nor"
                " TensorDictSequential(TensorDictModule(MLP), TanhModule)"
            )
        self._critic = _critic_forward(loss_module)
        self.loss_module = loss_module

    def value_loss(self, sampled: TensorDictBase) -> tuple[Tensor, dict]:
        """The critic loss, ``Σ_k ℓ(Q_k(s, a), y)`` averaged over the batch, as ``TD3Loss.value_loss``."""
        loss = self.loss_module
        action = sampled["action"]
        noise = (torch.randn_like(action) * loss.policy_noise).clamp(-loss.noise_clip, loss.noise_clip)
        with torch.no_grad():
            next_obs = {"observation": sampled["next", "observation"]}
            next_action = (self._actor(next_obs, loss.target_actor_network_params)[0] + noise).clamp(
                loss.min_action, loss.max_action
            )
            next_q = self._critic(
                {"observation": next_obs["observation"], "action": next_action}, loss.target_qvalue_network_params
            ).squeeze(-1)
            target = _td0_target(loss, sampled, next_q.min(0)[0].unsqueeze(-1)).squeeze(-1)
        current_q = self._critic(sampled, loss.qvalue_network_params).squeeze(-1)
        loss_q = distance_loss(current_q, target.expand_as(current_q), loss_function=loss.loss_function).sum(0)
        return loss_q.mean(), {"td_error": (current_q - target).pow(2).detach()}

    def actor_loss(self, sampled: TensorDictBase) -> tuple[Tensor, dict]:
        """``−Q_1(s, π(s))`` averaged over the batch, the first critic's weights detached, as ``TD3Loss.actor_loss``."""
        loss = self.loss_module
        action = self._actor(sampled, loss.actor_network_params)[0]
        inputs = {"observation": sampled["observation"], "action": action}
        q = self._critic(inputs, loss.qvalue_network_params, detach=True, first=1)[0].squeeze(-1)
        return -q.mean(), {}


class FusedSACLoss:
    """``SACLoss(sampled)`` (version 2: no value network) with fused forwards.

    Args:
        loss_module: a ``SACLoss`` without a value network, an MLP critic on
            ``(action, observation)``, the recipes' TanhNormal actor, a TD(0) estimator,
            ``reduction="mean"`` and ``skip_done_states=False``.

    Raises:
        ValueError: if the loss' networks or settings are not ones this class reproduces.
    """

    def __init__(self, loss_module: SACLoss) -> None:
        if type(loss_module) is not SACLoss:
            raise _NotFusable(f"loss_module must be a SACLoss, got {type(loss_module).__name__}")
        if loss_module._version != 2:
            raise _NotFusable("SAC version 1 (with a value network)")
        if loss_module.skip_done_states:
            raise _NotFusable("skip_done_states=True")
        _check_common(loss_module)
        self._critic = _critic_forward(loss_module)
        self._mlp, self._extractor, self._dist_kwargs = _tanh_normal_parts(loss_module.actor_network)
        self.loss_module = loss_module

    def _dist(self, observation: Tensor, params: TensorDictBase) -> TanhNormal:
        loc, scale = self._extractor(self._mlp({"observation": observation}, params)[0])
        return TanhNormal(loc, scale, **self._dist_kwargs)

    def __call__(self, sampled: TensorDictBase) -> TensorDict:
        loss = self.loss_module
        alpha = loss._alpha
        # Q loss first, then the actor: the same order of random draws as SACLoss.forward.
        with torch.no_grad():
            next_obs = sampled["next", "observation"]
            next_action, next_log_prob = _rsample_log_prob(self._dist(next_obs, loss.actor_network_params))
            next_q = self._critic({"observation": next_obs, "action": next_action}, loss.target_qvalue_network_params)
            next_value = (next_q - alpha * next_log_prob.unsqueeze(-1)).min(0)[0]
            target = _td0_target(loss, sampled, next_value).squeeze(-1)
        current_q = self._critic(sampled, loss.qvalue_network_params).squeeze(-1)
        loss_q = distance_loss(current_q, target.expand_as(current_q), loss_function=loss.loss_function).sum(0).mean()

        observation = sampled["observation"]
        action, log_prob = _rsample_log_prob(self._dist(observation, loss.actor_network_params))
        q = self._critic({"observation": observation, "action": action}, loss.qvalue_network_params, detach=True)
        loss_actor = (alpha * log_prob - q.min(0)[0].squeeze(-1)).mean()
        loss_alpha = loss._alpha_loss(log_prob.detach()).mean()
        return TensorDict(
            loss_actor=loss_actor, loss_qvalue=loss_q, loss_alpha=loss_alpha, alpha=alpha,
            entropy=-log_prob.detach().mean(),
        )


class FusedREDQLoss:
    """``REDQLoss(sampled)`` with fused forwards: one critic pass over actor, target and online inputs.

    Args:
        loss_module: a ``REDQLoss`` with an MLP critic on ``(action, observation)``, the
            recipes' TanhNormal actor (no gSDE), a TD(0) estimator and ``reduction="mean"``.

    Raises:
        ValueError: if the loss' networks or settings are not ones this class reproduces.
    """

    def __init__(self, loss_module: REDQLoss) -> None:
        if type(loss_module) is not REDQLoss:
            raise _NotFusable(f"loss_module must be a REDQLoss, got {type(loss_module).__name__}")
        if loss_module.gSDE:
            raise _NotFusable("gSDE exploration")
        _check_common(loss_module)
        self._critic = _critic_forward(loss_module)
        self._mlp, self._extractor, self._dist_kwargs = _tanh_normal_parts(loss_module.actor_network)
        self.loss_module = loss_module

    def __call__(self, sampled: TensorDictBase) -> TensorDict:
        loss = self.loss_module
        num_nets, sub_sample_len = loss.num_qvalue_nets, loss.sub_sample_len
        selected = torch.randperm(num_nets)[:sub_sample_len].sort()[0]
        # The actor on (s under θ, s' under the target θ) at once, one draw of shape (2, B, A) as REDQLoss does.
        actor_params = torch.stack([loss.actor_network_params, loss.target_actor_network_params], 0)
        observations = torch.stack([sampled["observation"], sampled["next", "observation"]], 0)
        loc, scale = self._extractor(self._mlp({"observation": observations}, actor_params, per_net=True))
        action, log_prob = _rsample_log_prob(TanhNormal(loc, scale, **self._dist_kwargs))

        qvalue_params = torch.cat(
            [loss.qvalue_network_params.detach(), loss.target_qvalue_network_params[selected], loss.qvalue_network_params],
            0,
        )
        obs = sampled["observation"]
        inputs = {
            "observation": torch.cat([
                obs.expand(num_nets, *obs.shape), observations[1].expand(sub_sample_len, *obs.shape),
                obs.expand(num_nets, *obs.shape),
            ], 0),
            "action": torch.cat([
                action[0].expand(num_nets, *action.shape[1:]), action[1].expand(sub_sample_len, *action.shape[1:]),
                sampled["action"].to(action.dtype).expand(num_nets, *action.shape[1:]),
            ], 0),
        }
        q = self._critic(inputs, qvalue_params, per_net=True).squeeze(-1)
        q_actor, next_q, q_online = q.split([num_nets, sub_sample_len, num_nets], dim=0)
        log_prob_actor, next_log_prob = log_prob.unbind(0)
        alpha = loss.alpha
        loss_actor = -(q_actor - alpha * log_prob_actor)
        next_value = (next_q - alpha * next_log_prob).min(0)[0]
        target = _td0_target(loss, sampled, next_value.unsqueeze(-1)).squeeze(-1)
        loss_q = distance_loss(q_online, target.expand_as(q_online), loss_function=loss.loss_function)
        loss_alpha = loss._loss_alpha(log_prob)
        return TensorDict(
            loss_actor=loss_actor.mean(), loss_qvalue=loss_q.mean(), loss_alpha=loss_alpha.mean(),
            alpha=alpha.detach(), entropy=-log_prob.detach().mean(),
        )


def fusable(loss_module: LossModule) -> str | None:
    """Why ``loss_module`` cannot be fused, or ``None`` if :func:`fuse_loss` accepts it."""
    try:
        fuse_loss(loss_module)
    except _NotFusable as error:
        return str(error)
    return None


def fuse_loss(loss_module: LossModule) -> FusedTD3Loss | FusedSACLoss | FusedREDQLoss:
    """The fused equivalent of a TorchRL ``TD3Loss``, ``SACLoss`` or ``REDQLoss``.

    Raises:
        ValueError: if the loss, its networks or its settings are not ones the fused path
            reproduces exactly (the message says which).
    """
    if isinstance(loss_module, TD3Loss):
        return FusedTD3Loss(loss_module)
    if type(loss_module) is SACLoss:
        return FusedSACLoss(loss_module)
    if type(loss_module) is REDQLoss:
        return FusedREDQLoss(loss_module)
    raise _NotFusable(f"no fused version of {type(loss_module).__name__} (TD3Loss, SACLoss or REDQLoss)")
