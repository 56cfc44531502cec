"""LEASTValueHook: Q̂(s, a) and the TD-error magnitude G of a transition, from the live critic."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import DDPGLoss, LossModule, REDQLoss, SACLoss, TD3Loss
from torchrl.objectives.utils import _vmap_func

from torchrl_least.keys import LEAST_KEYS
from torchrl_least.modules._fused import fused_mlp_forward
from torchrl_least.modules._fused_actor import fused_actor_forward

__all__ = ["LEASTValueHook"]

_REDUCTIONS = ("min", "mean")


class LEASTValueHook(TensorDictModuleBase):
    """Writes ``("least", "q")`` = Q̂(s, a) and ``("least", "td_error")`` = G for a transition.

    ``Q̂ = reduce_j Q_θj(s, a)`` and
    ``G = |r + γ (1 − terminated) reduce_j Q_θ̄j(s', π(s')) − Q̂|`` with target critics
    θ̄ (docs/design.md §3, items 1–2): G is the magnitude of the TD loss' gradient with respect
    to Q, the paper's "learning potential". ``reduce`` is ``min`` (clipped double-Q)
    or ``mean`` (REDQ's ensemble option). π runs under ``exploration_type`` (the
    deterministic mode by default), without TD3's target smoothing noise and without
    SAC's entropy term: G measures how wrong the critic is, not the exploration bonus.

    Parameters are used *live*: the hook holds references to the loss' parameter
    tensordicts, so every optimiser step is seen, and runs under ``torch.no_grad()``.
    Build it with :meth:`from_loss` from a TorchRL ``TD3Loss``, ``SACLoss``, ``REDQLoss``
    or ``DDPGLoss``.

    Args:
        actor: module mapping the next observation to the next action.
        critic: module mapping observation and action to ``critic_value_key``.
        critic_params: parameters of the critics, stacked along a leading critic
            dimension (or a single critic's with no batch dimension).
        target_critic_params: the target critics', shaped as ``critic_params``.
        actor_params: parameters π runs with (TD3's target actor); ``None`` uses the
            actor's own.
        gamma: discount, a float or a zero-argument callable returning it (read at
            every call, so a value estimator built later is followed).
        reduction: ``"min"`` or ``"mean"`` over the critics.
        action_key, critic_value_key, reward_key, terminated_key: tensordict keys.
        exploration_type: exploration mode of π for the next action.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.data import Bounded
        >>> from torchrl.modules import MLP, ValueOperator
        >>> from torchrl.objectives import TD3Loss
        >>> actor = TensorDictModule(MLP(out_features=1, num_cells=[8]), ["observation"], ["action"])
        >>> critic = ValueOperator(MLP(out_features=1, num_cells=[8]), ["observation", "action"])
        >>> _ = actor(TensorDict(observation=torch.zeros(1, 3), batch_size=[1]))
        >>> _ = critic(TensorDict(observation=torch.zeros(1, 3), action=torch.zeros(1, 1), batch_size=[1]))
        >>> loss = TD3Loss(actor, critic, action_spec=Bounded(-1.0, 1.0, shape=(1,)))
        >>> hook = LEASTValueHook.from_loss(loss)
        >>> td = TensorDict(observation=torch.randn(4, 3), action=torch.rand(4, 1), batch_size=[4])
        >>> td["next"] = TensorDict(
        ...     observation=torch.randn(4, 3), reward=torch.randn(4, 1),
        ...     terminated=torch.zeros(4, 1, dtype=torch.bool), batch_size=[4])
        >>> hook(td)["least", "td_error"].shape
        torch.Size([4, 1])
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        critic: TensorDictModuleBase,
        *,
        critic_params: TensorDictBase,
        target_critic_params: TensorDictBase,
        actor_params: TensorDictBase | None = None,
        gamma: float | Callable[[], Tensor | float] = 0.99,
        reduction: str = "min",
        action_key: NestedKey = "action",
        critic_value_key: NestedKey = "state_action_value",
        reward_key: NestedKey = "reward",
        terminated_key: NestedKey = "terminated",
        exploration_type: ExplorationType = ExplorationType.DETERMINISTIC,
    ) -> None:
        super().__init__()
        if reduction not in _REDUCTIONS:
            raise ValueError(f"reduction must be one of {_REDUCTIONS}, got {reduction!r}")
        if not callable(gamma) and not 0.0 <= float(gamma) <= 1.0:
            raise ValueError(f"gamma must be in [0, 1] or a callable, got {gamma!r}")
        if critic_params.batch_dims > 1:
            raise ValueError(
                "critic_params must be stacked along at most one (critic) dimension, got batch "
                f"size {tuple(critic_params.batch_size)}"
            )
        if target_critic_params.batch_size != critic_params.batch_size:
            raise ValueError(
                f"target_critic_params must have the batch size of critic_params "
                f"{tuple(critic_params.batch_size)}, got {tuple(target_critic_params.batch_size)}"
            )
        # Plain attributes, not submodules: the networks belong to the loss, and the hook
        # must neither copy them nor put them in its own state_dict.
        self.__dict__["_actor"] = actor
        self.__dict__["_critic"] = critic
        self.__dict__["_critic_params"] = critic_params
        self.__dict__["_target_critic_params"] = target_critic_params
        self.__dict__["_actor_params"] = actor_params
        self._gamma = gamma
        self.reduction = reduction
        self.action_key = action_key
        self.critic_value_key = critic_value_key
        self.reward_key = reward_key
        self.terminated_key = terminated_key
        self.exploration_type = exploration_type
        self._vmap_critic = _vmap_func(critic, (0, 0), randomness="different") if critic_params.batch_dims else None
        self._param_dtype = next(iter(critic_params.values(True, True))).dtype
        self._fused_critic = fused_mlp_forward(critic)
        # π is fused too when it is one of TorchRL's usual actors (see fused_actor_forward) and
        # its deterministic action is asked for; otherwise it runs as a module under
        # exploration_type, swapping in actor_params unless they are its own.
        if actor_params is None:
            actor_params = TensorDict.from_module(actor)  # views of the live parameters
        self._fused_actor = fused_actor_forward(actor) if exploration_type is ExplorationType.DETERMINISTIC else None
        if self._fused_actor is None and _same_tensors(actor_params, actor):
            actor_params = None
        self.__dict__["_actor_params"] = actor_params
        self.in_keys = [
            *critic.in_keys,
            *(("next", key) if isinstance(key, str) else ("next", *key) for key in actor.in_keys),
            ("next", reward_key) if isinstance(reward_key, str) else ("next", *reward_key),
            ("next", terminated_key) if isinstance(terminated_key, str) else ("next", *terminated_key),
        ]
        self.out_keys = [LEAST_KEYS.q, LEAST_KEYS.td_error]

    @property
    def gamma(self) -> float:
        gamma = self._gamma() if callable(self._gamma) else self._gamma
        return float(gamma)

    @property
    def num_critics(self) -> int:
        return self._critic_params.batch_size[0] if self._critic_params.batch_dims else 1

    def _critic_values(self, tensordict: TensorDictBase, params: TensorDictBase) -> Tensor:
        """``(num_critics, *batch)`` values of the critics at ``tensordict``'s (s, a)."""
        if self._fused_critic is not None:
            return self._fused_critic(tensordict, params).squeeze(-1)
        inputs = tensordict.select(*self._critic.in_keys)
        if self._vmap_critic is None:
            with params.to_module(self._critic):
                return self._critic(inputs)[self.critic_value_key].squeeze(-1).unsqueeze(0)
        inputs = inputs.expand(self.num_critics, *inputs.batch_size)
        return self._vmap_critic(inputs, params)[self.critic_value_key].squeeze(-1)

    def _reduce(self, values: Tensor) -> Tensor:
        return values.amin(0) if self.reduction == "min" else values.mean(0)

    def _fused_values(self, transition: TensorDictBase) -> tuple[Tensor, Tensor]:
        """``(Q̂, V̄)`` through the fused networks' no-grad fast path, on plain tensors.

        The per-layer views are prepared once per parameter tensordict (see
        ``_FusedMLP.prepare``); what is left per call is the arithmetic and a handful of
        lookups. The numbers are those of the fused forwards: the same operations.
        """
        critic, actor = self._fused_critic, self._fused_actor
        q = self._reduce(critic.run(transition, critic.prepare(self._critic_params)).squeeze(-1))
        next_inputs = {key: transition[_next(key)] for key in actor.in_keys}
        next_inputs[self.action_key] = actor.run(next_inputs, actor.prepare(self._actor_params))[0]
        next_values = critic.run(next_inputs, critic.prepare(self._target_critic_params))
        return q, self._reduce(next_values.squeeze(-1))

    def _module_values(self, transition: TensorDictBase) -> tuple[Tensor, Tensor]:
        """``(Q̂, V̄)`` through the critic (fused or vmapped) and the actor as a module."""
        q = self._reduce(self._critic_values(transition, self._critic_params))
        next_td = transition["next"].select(*self._actor.in_keys)
        with set_exploration_type(self.exploration_type):
            if self._actor_params is None:
                next_td = self._actor(next_td)
            else:
                with self._actor_params.to_module(self._actor):
                    next_td = self._actor(next_td)
        return q, self._reduce(self._critic_values(next_td, self._target_critic_params))

    @property
    def device(self) -> torch.device:
        """Where the critic's parameters are, so where the hook computes (the env may step elsewhere).

        Read from a parameter tensor at each call: a TorchRL loss's parameter TensorDict reports no
        device of its own (``None``), and moving the loss replaces its tensors.
        """
        return next(iter(self._critic_params.values(True, True))).device

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        device = self.device
        # an env on the CPU, its tensordict often without a device, and a critic there: no move
        here = tensordict.device == device or (tensordict.device is None and device.type == "cpu")
        transition = tensordict if here else tensordict.to(device)
        action = transition[self.action_key]
        if action.dtype != self._param_dtype:
            # an env's inverse transforms (DoubleToFloat on DMC) can turn the policy's action back
            # into float64; the critic computes in its own dtype
            transition = transition.copy().set(self.action_key, action.to(self._param_dtype))
        if self._fused_actor is not None and self._fused_critic is not None:
            q, next_value = self._fused_values(transition)
        else:
            q, next_value = self._module_values(transition)
        reward = transition["next", self.reward_key].reshape(q.shape)
        terminated = transition["next", self.terminated_key].reshape(q.shape)
        # G = |r + γ (1 − terminated) V̄ − Q̂|, in place on the fresh V̄ (fewer kernels at batch 1);
        # γ stays a tensor when the estimator holds one (no host sync per step)
        gamma = self._gamma() if callable(self._gamma) else self._gamma
        td_error = next_value.mul_(gamma).masked_fill_(terminated, 0.0).add_(reward).sub_(q).abs_()
        out_device = tensordict.device or tensordict[self.action_key].device  # back where the env's data is
        tensordict.set(LEAST_KEYS.q, q.unsqueeze(-1).to(out_device))
        tensordict.set(LEAST_KEYS.td_error, td_error.unsqueeze(-1).to(out_device))
        return tensordict

    @classmethod
    def from_loss(
        cls,
        loss: LossModule,
        *,
        reduction: str | None = None,
        gamma: float | None = None,
    ) -> LEASTValueHook:
        """Build the hook from a TorchRL ``TD3Loss``, ``SACLoss``, ``REDQLoss`` or ``DDPGLoss``.

        Uses the loss' live critic (and its target), and as π: TD3/DDPG's target actor,
        SAC/REDQ's actor in deterministic mode. ``gamma`` defaults to the loss' value
        estimator's (read at every call). ``reduction`` defaults to ``"min"``.
        """
        if not isinstance(loss, (TD3Loss, SACLoss, REDQLoss, DDPGLoss)):
            raise ValueError(
                "LEASTValueHook.from_loss expects a TD3Loss, SACLoss, REDQLoss or DDPGLoss, "
                f"got {type(loss).__name__}; build LEASTValueHook(actor, critic, ...) directly."
            )
        reduction = "min" if reduction is None else reduction
        if gamma is None:
            def gamma():  # noqa: E306 - read lazily: make_value_estimator may come later
                return loss.value_estimator.gamma
        keys = loss.tensor_keys
        common = dict(
            gamma=gamma,
            reduction=reduction,
            action_key=getattr(keys, "action", "action"),  # DDPGLoss names no action key
            critic_value_key=keys.state_action_value,
            reward_key=keys.reward,
            terminated_key=keys.terminated,
        )
        if isinstance(loss, DDPGLoss):
            critic, critic_params = loss.value_network, loss.value_network_params
            target_critic_params = loss.target_value_network_params
        else:
            critic, critic_params = loss.qvalue_network, loss.qvalue_network_params
            target_critic_params = loss.target_qvalue_network_params
        if isinstance(loss, (SACLoss, REDQLoss)):
            if isinstance(loss, SACLoss) and getattr(loss, "_version", 2) != 2:
                raise ValueError("LEASTValueHook.from_loss supports SACLoss without a value network (v2)")
            actor_params = loss.actor_network_params  # no target actor: the live one, deterministic
        else:
            actor_params = loss.target_actor_network_params
        return cls(
            loss.actor_network,
            critic,
            critic_params=critic_params,
            target_critic_params=target_critic_params,
            actor_params=actor_params,
            **common,
        )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_critics={self.num_critics}, reduction={self.reduction!r}, "
            f"out_keys={self.out_keys})"
        )


def _next(key: NestedKey) -> tuple:
    return ("next", *key) if isinstance(key, tuple) else ("next", key)


def _same_tensors(params: TensorDictBase, module: TensorDictModuleBase) -> bool:
    """Whether ``params`` are ``module``'s own parameters (then no swap is needed)."""
    own = {p.data_ptr() for p in module.parameters()}
    leaves = list(params.values(True, True))
    return bool(leaves) and all(leaf.data_ptr() in own for leaf in leaves)
