"""Shared factories for the tests: small TorchRL networks and losses, a scripted-value transform."""

from __future__ import annotations

import math
import re
import shlex
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import DDPGLoss, REDQLoss, SACLoss, TD3Loss

from torchrl_least import LEAST_KEYS


def make_td3_loss(obs_dim: int, act_dim: int, action_spec, hidden=(32, 32)) -> TD3Loss:
    actor = TensorDictModule(
        torch.nn.Sequential(MLP(in_features=obs_dim, out_features=act_dim, num_cells=list(hidden)), torch.nn.Tanh()),
        in_keys=["observation"],
        out_keys=["action"],
    )
    critic = ValueOperator(MLP(in_features=obs_dim + act_dim, out_features=1, num_cells=list(hidden)),
                           in_keys=["observation", "action"])
    loss = TD3Loss(actor, critic, action_spec=action_spec)
    loss.make_value_estimator(gamma=0.99)
    return loss


def make_sac_actor(obs_dim, act_dim, action_spec, hidden=(32, 32)):
    net = torch.nn.Sequential(MLP(in_features=obs_dim, out_features=2 * act_dim, num_cells=list(hidden)),
                              NormalParamExtractor())
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module, in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
    )


def make_critic(obs_dim, act_dim, hidden=(32, 32)):
    return ValueOperator(MLP(in_features=obs_dim + act_dim, out_features=1, num_cells=list(hidden)),
                         in_keys=["observation", "action"])


def make_sac_loss(obs_dim, act_dim, action_spec) -> SACLoss:
    loss = SACLoss(make_sac_actor(obs_dim, act_dim, action_spec), make_critic(obs_dim, act_dim),
                   action_spec=action_spec)
    loss.make_value_estimator(gamma=0.99)
    return loss


def make_redq_loss(obs_dim, act_dim, action_spec, num_qvalue_nets=4) -> REDQLoss:
    loss = REDQLoss(make_sac_actor(obs_dim, act_dim, action_spec), make_critic(obs_dim, act_dim),
                    num_qvalue_nets=num_qvalue_nets, action_spec=action_spec)
    loss.make_value_estimator(gamma=0.99)
    return loss


def make_ddpg_loss(obs_dim, act_dim) -> DDPGLoss:
    actor = TensorDictModule(
        torch.nn.Sequential(MLP(in_features=obs_dim, out_features=act_dim, num_cells=[32]), torch.nn.Tanh()),
        in_keys=["observation"], out_keys=["action"],
    )
    loss = DDPGLoss(actor, make_critic(obs_dim, act_dim), delay_actor=True, delay_value=True)
    loss.make_value_estimator(gamma=0.99)
    return loss


__all__ = ["make_td3_loss", "make_sac_loss", "make_redq_loss", "make_ddpg_loss", "ScriptedValues"]


class ScriptedValues(Transform):
    """Writes a scripted stream of Q̂ and G into each step's output, for LEAST(value_hook=None).

    ``q_stream`` / ``td_stream`` are ``(T, num_envs)``; the t-th step of the env reads row t.
    """

    def __init__(self, q_stream: torch.Tensor, td_stream: torch.Tensor):
        super().__init__()
        self.q_stream, self.td_stream = q_stream, td_stream
        self.t = 0

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        shape = (*next_tensordict.batch_size, 1)
        next_tensordict.set(LEAST_KEYS.q, self.q_stream[self.t].reshape(shape).float())
        next_tensordict.set(LEAST_KEYS.td_error, self.td_stream[self.t].reshape(shape).float())
        self.t += 1
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        nan = torch.full((*tensordict_reset.batch_size, 1), math.nan)
        tensordict_reset.set(LEAST_KEYS.q, nan)
        tensordict_reset.set(LEAST_KEYS.td_error, nan.clone())
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = (*observation_spec.shape, 1)
        observation_spec["least"] = Composite(
            q=Unbounded(shape=shape), td_error=Unbounded(shape=shape), shape=observation_spec.shape
        )
        return observation_spec


def readme_smoke_overrides() -> list[str]:
    """The overrides of the README's smoke command (its ``readme-smoke`` block), ``logger.log_dir`` left out."""
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = re.search(r"<!-- readme-smoke[^>]*-->\s*```bash\n(.*?)```", text, re.S)
    assert block, "the README lost its smoke command"
    words = shlex.split(block.group(1).replace("\\\n", " "))
    assert words[:2] == ["python", "recipes/td3_least.py"], words[:2]
    return [word for word in words[2:] if not word.startswith("logger.log_dir=")]

