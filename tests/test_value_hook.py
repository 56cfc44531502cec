"""LEASTValueHook: live parameters, the hand-computed TD error, every supported loss."""

from __future__ import annotations

import pytest
import torch
from factories import make_ddpg_loss, make_redq_loss, make_sac_loss, make_td3_loss
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_least import LEAST_KEYS, LEASTValueHook

OBS, ACT, BATCH = 5, 2, 7
SPEC = Bounded(-1.0, 1.0, shape=(ACT,))


def transition(batch=BATCH, terminated=None):
    td = TensorDict(observation=torch.randn(batch, OBS), action=torch.rand(batch, ACT) * 2 - 1, batch_size=[batch])
    if terminated is None:
        terminated = torch.zeros(batch, 1, dtype=torch.bool)
        terminated[::3] = True
    td["next"] = TensorDict(observation=torch.randn(batch, OBS), reward=torch.randn(batch, 1),
                            terminated=terminated, batch_size=[batch])
    return td


def critic_values(loss, params, obs, action):
    """Each critic run by hand with one slice of the stacked parameters."""
    values = []
    for j in range(params.batch_size[0] if params.batch_dims else 1):
        p = params[j] if params.batch_dims else params
        critic = loss.qvalue_network if hasattr(loss, "qvalue_network") else loss.value_network
        with p.to_module(critic):
            out = critic(TensorDict(observation=obs, action=action, batch_size=obs.shape[:1]))
        values.append(out["state_action_value"].squeeze(-1))
    return torch.stack(values)


def test_td3_td_error_equals_hand_computation():
    loss = make_td3_loss(OBS, ACT, SPEC)
    hook = LEASTValueHook.from_loss(loss)
    td = transition()
    out = hook(td.clone())
    q = critic_values(loss, loss.qvalue_network_params, td["observation"], td["action"]).min(0).values
    with loss.target_actor_network_params.to_module(loss.actor_network):
        next_action = loss.actor_network(td["next"].select("observation").clone())["action"]
    next_q = critic_values(loss, loss.target_qvalue_network_params, td["next", "observation"], next_action).min(0).values
    r, term = td["next", "reward"].squeeze(-1), td["next", "terminated"].squeeze(-1).float()
    expected = (r + 0.99 * (1 - term) * next_q - q).abs()
    torch.testing.assert_close(out[LEAST_KEYS.q].squeeze(-1), q)
    torch.testing.assert_close(out[LEAST_KEYS.td_error].squeeze(-1), expected)
    assert out[LEAST_KEYS.q].shape == (BATCH, 1)


def test_q_follows_live_critic_parameters_and_needs_no_grad():
    loss = make_td3_loss(OBS, ACT, SPEC)
    hook = LEASTValueHook.from_loss(loss)
    td = transition()
    before = hook(td.clone())[LEAST_KEYS.q]
    with torch.no_grad():
        for p in loss.qvalue_network_params.values(True, True):
            p.add_(0.5)
    after = hook(td.clone())
    assert not torch.allclose(before, after[LEAST_KEYS.q])
    assert not after[LEAST_KEYS.q].requires_grad
    # the target critic is separate: changing only the live one leaves G's target term alone
    q = critic_values(loss, loss.qvalue_network_params, td["observation"], td["action"]).min(0).values
    torch.testing.assert_close(after[LEAST_KEYS.q].squeeze(-1), q)
    with loss.target_actor_network_params.to_module(loss.actor_network):
        next_action = loss.actor_network(td["next"].select("observation").clone())["action"]
    next_q = critic_values(loss, loss.target_qvalue_network_params, td["next", "observation"], next_action).min(0).values
    r, term = td["next", "reward"].squeeze(-1), td["next", "terminated"].squeeze(-1).float()
    torch.testing.assert_close(after[LEAST_KEYS.td_error].squeeze(-1), (r + 0.99 * (1 - term) * next_q - q).abs())


def test_optimiser_step_is_seen_by_the_hook():
    loss = make_td3_loss(OBS, ACT, SPEC)
    hook = LEASTValueHook.from_loss(loss)
    optim = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=0.1)
    td = transition()
    before = hook(td.clone())[LEAST_KEYS.q]
    batch = transition(batch=32)
    batch["next", "done"] = batch["next", "terminated"].clone()
    loss_td = loss(batch)
    loss_td["loss_qvalue"].backward()
    optim.step()
    assert not torch.allclose(before, hook(td.clone())[LEAST_KEYS.q])


def test_gamma_follows_the_value_estimator():
    loss = make_td3_loss(OBS, ACT, SPEC)
    hook = LEASTValueHook.from_loss(loss)
    loss.make_value_estimator(gamma=0.5)
    assert hook.gamma == pytest.approx(0.5)
    assert LEASTValueHook.from_loss(loss, gamma=0.9).gamma == pytest.approx(0.9)


@pytest.mark.parametrize("reduction", ["min", "mean"])
def test_sac_and_redq_use_deterministic_actor_and_reduction(reduction):
    for loss in (make_sac_loss(OBS, ACT, SPEC), make_redq_loss(OBS, ACT, SPEC, num_qvalue_nets=4)):
        hook = LEASTValueHook.from_loss(loss, reduction=reduction)
        td = transition()
        out = hook(td.clone())
        all_q = critic_values(loss, loss.qvalue_network_params, td["observation"], td["action"])
        assert all_q.shape[0] == hook.num_critics
        expected_q = all_q.min(0).values if reduction == "min" else all_q.mean(0)
        torch.testing.assert_close(out[LEAST_KEYS.q].squeeze(-1), expected_q)
        with set_exploration_type(ExplorationType.DETERMINISTIC), loss.actor_network_params.to_module(loss.actor_network):
            next_action = loss.actor_network(td["next"].select("observation").clone())["action"]
        next_all = critic_values(loss, loss.target_qvalue_network_params, td["next", "observation"], next_action)
        next_q = next_all.min(0).values if reduction == "min" else next_all.mean(0)
        r, term = td["next", "reward"].squeeze(-1), td["next", "terminated"].squeeze(-1).float()
        torch.testing.assert_close(out[LEAST_KEYS.td_error].squeeze(-1), (r + 0.99 * (1 - term) * next_q - expected_q).abs())
        # deterministic: two calls agree
        torch.testing.assert_close(hook(td.clone())[LEAST_KEYS.td_error], out[LEAST_KEYS.td_error])


def test_ddpg_single_critic():
    loss = make_ddpg_loss(OBS, ACT)
    hook = LEASTValueHook.from_loss(loss)
    assert hook.num_critics == 1
    td = transition()
    out = hook(td.clone())
    q = critic_values(loss, loss.value_network_params, td["observation"], td["action"])[0]
    torch.testing.assert_close(out[LEAST_KEYS.q].squeeze(-1), q)
    # G by hand: DDPG's target actor and its single target critic
    with loss.target_actor_network_params.to_module(loss.actor_network):
        next_action = loss.actor_network(td["next"].select("observation").clone())["action"]
    next_q = critic_values(loss, loss.target_value_network_params, td["next", "observation"], next_action)[0]
    r, term = td["next", "reward"].squeeze(-1), td["next", "terminated"].squeeze(-1).float()
    torch.testing.assert_close(out[LEAST_KEYS.td_error].squeeze(-1), (r + 0.99 * (1 - term) * next_q - q).abs())


def test_bad_inputs():
    loss = make_td3_loss(OBS, ACT, SPEC)
    with pytest.raises(ValueError, match="reduction"):
        LEASTValueHook.from_loss(loss, reduction="max")
    with pytest.raises(ValueError, match="TD3Loss, SACLoss"):
        LEASTValueHook.from_loss(torch.nn.Linear(1, 1))
    with pytest.raises(ValueError, match="gamma"):
        LEASTValueHook(loss.actor_network, loss.qvalue_network, critic_params=loss.qvalue_network_params,
                       target_critic_params=loss.target_qvalue_network_params, gamma=1.5)
    with pytest.raises(ValueError, match="target_critic_params"):
        LEASTValueHook(loss.actor_network, loss.qvalue_network, critic_params=loss.qvalue_network_params,
                       target_critic_params=loss.target_qvalue_network_params[0])


def test_hook_state_dict_holds_no_copy_of_the_networks():
    hook = LEASTValueHook.from_loss(make_td3_loss(OBS, ACT, SPEC))
    assert len(hook.state_dict()) == 0
    assert hook.in_keys[:2] == ["observation", "action"]
    assert ("next", "reward") in hook.in_keys and ("next", "terminated") in hook.in_keys


def test_fused_mlp_path_equals_vmap_path_and_falls_back_for_other_critics():
    from tensordict.nn import TensorDictModule
    from torchrl.modules import MLP
    from torchrl.objectives import TD3Loss

    loss = make_td3_loss(OBS, ACT, SPEC)
    hook = LEASTValueHook.from_loss(loss)
    assert hook._fused_critic is not None and hook._fused_actor is not None
    td = transition()
    fused = hook(td.clone())
    hook._fused_critic = hook._fused_actor = None  # the generic vmap / to_module path
    generic = hook(td.clone())
    torch.testing.assert_close(fused[LEAST_KEYS.q], generic[LEAST_KEYS.q])
    torch.testing.assert_close(fused[LEAST_KEYS.td_error], generic[LEAST_KEYS.td_error])

    # an nn.Sequential on two inputs (its forward patched to concatenate them) is not TorchRL's
    # MLP, which is what the fused path knows how to feed: the hook uses vmap
    critic = TensorDictModule(
        torch.nn.Sequential(torch.nn.Linear(OBS + ACT, 16), torch.nn.LayerNorm(16), torch.nn.ReLU(), torch.nn.Linear(16, 1)),
        in_keys=["observation", "action"], out_keys=["state_action_value"],
    )
    critic.module.forward = _concat_forward(critic.module)
    actor = TensorDictModule(torch.nn.Sequential(MLP(in_features=OBS, out_features=ACT, num_cells=[8]), torch.nn.Tanh()),
                             in_keys=["observation"], out_keys=["action"])
    layer_norm_loss = TD3Loss(actor, critic, action_spec=SPEC)
    layer_norm_loss.make_value_estimator(gamma=0.99)
    ln_hook = LEASTValueHook.from_loss(layer_norm_loss)
    assert ln_hook._fused_critic is None
    out = ln_hook(td.clone())
    expected = critic_values(layer_norm_loss, layer_norm_loss.qvalue_network_params, td["observation"], td["action"])
    torch.testing.assert_close(out[LEAST_KEYS.q].squeeze(-1), expected.min(0).values)


@pytest.mark.parametrize("training", [True, False])
def test_droq_critics_take_the_fused_path_with_the_vmap_paths_numbers(training):
    """Dropout and layer norm (DroQ's critic): one mask over all critics, as vmap's "different" draws it."""
    from factories import make_sac_actor
    from torchrl.modules import MLP, ValueOperator
    from torchrl.objectives import SACLoss

    critic = ValueOperator(MLP(in_features=OBS + ACT, out_features=1, num_cells=[16, 16], dropout=0.3,
                               norm_class=torch.nn.LayerNorm, norm_kwargs=[{"normalized_shape": 16}] * 2),
                           in_keys=["observation", "action"])
    loss = SACLoss(make_sac_actor(OBS, ACT, SPEC), critic, action_spec=SPEC)
    loss.make_value_estimator(gamma=0.99)
    loss.qvalue_network.train(training)
    hook = LEASTValueHook.from_loss(loss)
    assert hook._fused_critic is not None
    td = transition()
    torch.manual_seed(7)
    fused = hook(td.clone())
    hook._fused_critic = None  # the generic vmap path
    torch.manual_seed(7)
    generic = hook(td.clone())
    torch.testing.assert_close(fused[LEAST_KEYS.q], generic[LEAST_KEYS.q])
    torch.testing.assert_close(fused[LEAST_KEYS.td_error], generic[LEAST_KEYS.td_error])
    torch.manual_seed(8)
    again = hook(td.clone())
    assert torch.equal(again[LEAST_KEYS.q], generic[LEAST_KEYS.q]) is (not training)  # a new mask only in training


def _concat_forward(sequential):
    """Let an nn.Sequential take (observation, action) like torchrl's MLP does."""
    forward = sequential.forward

    def concat(*inputs):
        return forward(torch.cat(inputs, dim=-1))

    return concat


def test_float64_action_from_inverse_transforms_is_cast_to_the_critic_dtype():
    loss = make_td3_loss(OBS, ACT, SPEC)
    hook = LEASTValueHook.from_loss(loss)
    td = transition()
    expected = hook(td.clone())
    td64 = td.clone()
    td64["action"] = td64["action"].double()
    for fused in (True, False):
        if not fused:
            hook._fused_critic = hook._fused_actor = None
        out = hook(td64.clone())
        torch.testing.assert_close(out[LEAST_KEYS.q], expected[LEAST_KEYS.q])
        assert out["action"].dtype == torch.float64  # the caller's tensordict keeps its action


def test_fused_actor_paths_of_the_recipes_equal_the_module_path():
    """TD3's MLP + TanhModule and SAC's TanhNormal ProbabilisticActor, as the recipes build them."""
    from factories import make_critic
    from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
    from torchrl.modules import MLP, ProbabilisticActor, TanhModule, TanhNormal
    from torchrl.objectives import SACLoss, TD3Loss

    spec = Bounded(-0.4, 0.4, shape=(ACT,))  # non-trivial bounds, as Humanoid's
    td3_actor = TensorDictSequential(
        TensorDictModule(MLP(in_features=OBS, out_features=ACT, num_cells=[16]), ["observation"], ["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=spec),
    )
    sac_actor = ProbabilisticActor(
        TensorDictModule(torch.nn.Sequential(MLP(in_features=OBS, out_features=2 * ACT, num_cells=[16]),
                                             NormalParamExtractor()), ["observation"], ["loc", "scale"]),
        in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high, "tanh_loc": False},
    )
    losses = [TD3Loss(td3_actor, make_critic(OBS, ACT), action_spec=spec),
              SACLoss(sac_actor, make_critic(OBS, ACT), action_spec=spec)]
    for loss in losses:
        loss.make_value_estimator(gamma=0.99)
        hook = LEASTValueHook.from_loss(loss)
        assert hook._fused_actor is not None, type(loss).__name__
        td = transition()
        fused = hook(td.clone())[LEAST_KEYS.td_error]
        with torch.no_grad():  # the actor's live parameters are used, not a copy
            for p in loss.actor_network_params.values(True, True):
                p.mul_(1.5)
        moved = hook(td.clone())[LEAST_KEYS.td_error]
        hook._fused_actor = None
        hook.__dict__["_actor_params"] = None if isinstance(loss, SACLoss) else loss.target_actor_network_params
        generic = hook(td.clone())[LEAST_KEYS.td_error]
        torch.testing.assert_close(moved, generic, rtol=1e-5, atol=1e-5, msg=type(loss).__name__)
        if isinstance(loss, SACLoss):
            assert not torch.allclose(fused, moved)


@pytest.mark.parametrize("algorithm", ["td3", "sac"])
def test_prepared_fast_path_equals_the_fused_call_and_follows_parameter_changes(algorithm):
    """The hook's no-grad fast path gives the fused forwards' numbers bit for bit, live.

    Each change touches only the last Linear of every network, so a fast path that checks only
    the first layer for moved storage would return stale numbers.
    """
    loss = make_td3_loss(OBS, ACT, SPEC) if algorithm == "td3" else make_sac_loss(OBS, ACT, SPEC)
    hook = LEASTValueHook.from_loss(loss)
    critic, actor = hook._fused_critic, hook._fused_actor
    assert critic is not None and actor is not None  # the fast path is the one under test
    actor_params = hook._actor_params
    td = transition()

    def by_fused_call():
        q = critic(td, loss.qvalue_network_params).squeeze(-1).amin(0)
        next_td = {"observation": td["next", "observation"]}
        next_td["action"] = actor(next_td, actor_params)[0]
        next_value = critic(next_td, loss.target_qvalue_network_params).squeeze(-1).amin(0)
        return q, next_value

    def last_linear(params):
        names = sorted({key[:-1] for key in params.keys(True, True) if key[-1] == "weight"})
        return [params[(*names[-1], leaf)] for leaf in ("weight", "bias")]

    previous_q = None
    for change in ("none", "in place", "new storage"):
        with torch.no_grad():
            for params in (loss.qvalue_network_params, loss.target_qvalue_network_params, actor_params):
                for p in last_linear(params):
                    if change == "in place":  # as an optimiser or a target update writes
                        p.mul_(1.5)
                    elif change == "new storage":  # as .to() or a `.data =` swap does
                        p.data = p.data.clone() * -1.0
            expected_q, expected_next = by_fused_call()
            q, next_value = hook._fused_values(td)
        assert torch.equal(q, expected_q) and torch.equal(next_value, expected_next), change
        out = hook(td.clone())  # the public call, outside no_grad: it must not build a graph itself
        assert torch.equal(out[LEAST_KEYS.q].squeeze(-1), q), change
        assert not out[LEAST_KEYS.q].requires_grad and not out[LEAST_KEYS.td_error].requires_grad
        if change != "none":
            assert not torch.equal(q, previous_q), change  # the change reached the numbers
        previous_q = q


@pytest.mark.parametrize("make_loss", [make_td3_loss, make_sac_loss])
def test_the_hook_computes_where_the_critic_parameters_are(make_loss):
    """The device comes from the parameters' tensors (a TorchRL loss's parameter TensorDict says None).

    With the critic on another device than the env (here ``meta``, as a GPU would be), the
    transition moves there; a hook that read ``critic_params.device`` never moved it, and the
    first step failed with a device mismatch on a GPU.
    """
    loss = make_loss(OBS, ACT, SPEC)
    assert loss.qvalue_network_params.device is None  # what the hook must not rely on
    hook = LEASTValueHook.from_loss(loss)
    assert hook.device == torch.device("cpu")
    loss.to("meta")  # the loss moves after the hook was made, as a recipe may do
    assert hook.device == torch.device("meta")
    seen = []

    class Seen(Exception):
        pass

    def spy(transition):  # meta tensors hold no data: record where the transition went, then stop
        seen.append(transition["observation"].device)
        raise Seen

    for path in ("_fused_values", "_module_values"):
        setattr(hook, path, spy)
    with pytest.raises(Seen):
        hook(transition())
    assert seen == [torch.device("meta")]


def test_exploration_type_reaches_the_actor_on_the_fused_path_too():
    """SAC's actor is fused for its deterministic action; another exploration type runs the module."""
    loss = make_sac_loss(OBS, ACT, SPEC)
    deterministic = LEASTValueHook.from_loss(loss)
    assert deterministic._fused_actor is not None
    random = LEASTValueHook(loss.actor_network, loss.qvalue_network, critic_params=loss.qvalue_network_params,
                            target_critic_params=loss.target_qvalue_network_params,
                            actor_params=loss.actor_network_params, exploration_type=ExplorationType.RANDOM)
    assert random._fused_actor is None
    td = transition()
    torch.manual_seed(0)
    first = random(td.clone())[LEAST_KEYS.td_error]
    second = random(td.clone())[LEAST_KEYS.td_error]
    assert not torch.equal(first, second)  # π(s') was sampled: G differs between calls
    torch.testing.assert_close(deterministic(td.clone())[LEAST_KEYS.td_error],
                               deterministic(td.clone())[LEAST_KEYS.td_error])
