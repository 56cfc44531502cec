"""TanhNormalSampler: the SAC actor's random draw, bit for bit, in less Python."""

from __future__ import annotations

from pathlib import Path

import hydra
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Bounded
from torchrl.envs import Compose, DoubleToFloat, GymEnv, InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

from torchrl_least.modules import TanhNormalSampler
from torchrl_least.training import make_tanh_normal_actor, resolve_config

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"


def recipe_actor(low: float = -1.0, high: float = 1.0, obs_dim: int = 5, act_dim: int = 3):
    """The SAC recipe's own actor (biased-softplus scale, the recipe's network) over a [low, high] box."""
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        cfg = hydra.compose(config_name="sac", overrides=["network.hidden_sizes=[16,16]"])
    cfg = resolve_config(cfg, "sac", overrides=["network.hidden_sizes=[16,16]"])
    spec = Bounded(low * torch.ones(act_dim), high * torch.ones(act_dim), (act_dim,))
    return make_tanh_normal_actor(cfg, obs_dim, spec, torch.device("cpu"))


def draw(module, tensordict, seed: int = 3):
    """``module``'s output on a copy of ``tensordict`` under a seed, and the next numbers of the stream."""
    torch.manual_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        out = module(tensordict.clone())
    return out, torch.rand(4)


@pytest.mark.parametrize("bounds", [(-1.0, 1.0), (-2.0, 0.5)], ids=["unit box", "affine box"])
@pytest.mark.parametrize("batch", [1, 8])
def test_the_sampler_draws_the_actors_actions_bit_for_bit(bounds, batch):
    actor = recipe_actor(*bounds)
    sampler = TanhNormalSampler(actor)
    td = TensorDict(observation=3 * torch.randn(batch, 5), batch_size=[batch])
    (by_actor, stream_actor), (by_sampler, stream_sampler) = draw(actor, td), draw(sampler, td)
    assert set(by_sampler.keys()) == set(by_actor.keys()) == {"observation", "loc", "scale", "action"}
    for key in ("loc", "scale", "action"):
        assert torch.equal(by_sampler[key], by_actor[key]), key
    assert torch.equal(stream_sampler, stream_actor)  # the same random numbers were used, no more, no fewer
    low, high = bounds
    assert (by_sampler["action"] >= low).all() and (by_sampler["action"] <= high).all()
    assert sampler.in_keys == actor.in_keys and sampler.out_keys == actor.out_keys


def test_the_sampler_follows_the_actors_live_weights_and_dtype():
    actor = recipe_actor()
    sampler = TanhNormalSampler(actor)
    td = TensorDict(observation=torch.randn(2, 5), batch_size=[2])
    before = draw(sampler, td)[0]["loc"]
    with torch.no_grad():
        for parameter in actor.parameters():
            parameter.add_(0.5)  # an optimiser step writes in place
    after, _ = draw(sampler, td)
    assert not torch.equal(after["loc"], before)
    assert torch.equal(after["action"], draw(actor, td)[0]["action"])
    actor.double()
    td64 = td.double()
    assert torch.equal(draw(sampler, td64)[0]["action"], draw(actor, td64)[0]["action"])
    assert draw(sampler, td64)[0]["action"].dtype == torch.float64


def test_the_sampler_hands_other_modes_and_gradients_to_the_actor():
    actor = recipe_actor()
    sampler = TanhNormalSampler(actor)
    td = TensorDict(observation=torch.randn(2, 5), batch_size=[2])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(sampler(td.clone())["action"], actor(td.clone())["action"])
    torch.manual_seed(0)
    with set_exploration_type(ExplorationType.RANDOM):
        action = sampler(td.clone())["action"]
    assert action.grad_fn is not None  # the actor's own rsample, with its autograd graph


def _actor(distribution_class=TanhNormal, kwargs=None, **head):
    net = torch.nn.Sequential(MLP(in_features=5, out_features=6, num_cells=[8]), NormalParamExtractor())
    body = TensorDictModule(net, ["observation"], ["loc", "scale"])
    return ProbabilisticActor(body, in_keys=["loc", "scale"], distribution_class=distribution_class,
                              distribution_kwargs=kwargs or {}, **head)


@pytest.mark.parametrize("actor, message", [
    (lambda: TensorDictModule(torch.nn.Linear(5, 3), ["observation"], ["action"]), "needs a ProbabilisticActor"),
    (lambda: _actor(torch.distributions.Normal), "draws a TanhNormal, the actor's distribution is Normal"),
    (lambda: _actor(kwargs={"tanh_loc": True}), "tanh_loc=True"),
    (lambda: _actor(kwargs={"upscale": 3.0}), "distribution_kwargs \\['upscale'\\]"),
    (lambda: _actor(return_log_prob=True), "without its log-prob"),
    (lambda: _actor(safe=True, spec=Bounded(-1.0, 1.0, (3,))), "safe=True"),
], ids=["module", "normal", "tanh_loc", "upscale", "log_prob", "safe"])
def test_the_sampler_refuses_actors_it_does_not_reproduce(actor, message):
    with pytest.raises(ValueError, match=message):
        TanhNormalSampler(actor())


def test_a_collector_with_the_sampler_collects_the_actors_transitions_without_calling_it(monkeypatch):
    """Hopper-v5 through TorchRL's collector: the same batch as with the actor, and the actor never runs."""
    def collect(policy):
        env = TransformedEnv(GymEnv("Hopper-v5"), Compose(DoubleToFloat(), InitTracker()))
        env.set_seed(0)
        torch.manual_seed(0)
        collector = Collector(env, policy, frames_per_batch=20, total_frames=20)
        batch = next(iter(collector))
        collector.shutdown()
        return batch

    actor = recipe_actor(obs_dim=11, act_dim=3)
    by_actor = collect(TensorDictSequential(actor))
    sampler = TanhNormalSampler(actor)
    calls = []
    monkeypatch.setattr(type(actor), "forward", lambda self, *args, **kwargs: calls.append(1) or pytest.fail())
    by_sampler = collect(TensorDictSequential(sampler))
    assert calls == []
    for key in ("action", ("next", "observation"), ("next", "reward"), "loc", "scale"):
        assert torch.equal(by_sampler[key], by_actor[key]), key
