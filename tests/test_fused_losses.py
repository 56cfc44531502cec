"""The fused update path computes what TorchRL's losses compute.

Each recipe's own ``make_loss_module`` and ``make_update`` build two identical agents; one
updates through TorchRL's loss module, the other through its fused view, on the same batches
from the same RNG state. Losses and every parameter (online, target, log α) must agree after a
few updates, to float rounding.
"""

from __future__ import annotations

import copy
import importlib.util
import sys
from pathlib import Path

import hydra
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_least.training import (
    make_adam,
    make_critic,
    make_fused_loss,
    make_tanh_normal_actor,
    resolve_config,
)
from torchrl_least.training.fused_losses import FusedREDQLoss, FusedSACLoss, FusedTD3Loss, fusable, fuse_loss

ROOT = Path(__file__).resolve().parents[1]
OBS_DIM, ACTION_DIM, BATCH = 7, 3, 64
NUM_UPDATES = 4


def _recipe(name: str):
    spec = importlib.util.spec_from_file_location(f"recipe_{name}", ROOT / "recipes" / f"{name}_least.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _cfg(algorithm: str, *overrides: str):
    with hydra.initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        cfg = hydra.compose(algorithm, overrides=["network.hidden_sizes=[32,32]", "logger.backend=none", *overrides])
    return resolve_config(cfg, algorithm, overrides=[])


def _batches(seed: int = 0) -> list[TensorDict]:
    generator = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(NUM_UPDATES):
        out.append(TensorDict({
            "observation": torch.randn(BATCH, OBS_DIM, generator=generator),
            "action": torch.rand(BATCH, ACTION_DIM, generator=generator) * 2 - 1,
            "next": {
                "observation": torch.randn(BATCH, OBS_DIM, generator=generator),
                "reward": torch.randn(BATCH, 1, generator=generator),
                "terminated": torch.rand(BATCH, 1, generator=generator) < 0.2,
                "done": torch.rand(BATCH, 1, generator=generator) < 0.3,
            },
        }, [BATCH]))
    return out


SPEC = Bounded(-torch.ones(ACTION_DIM), torch.ones(ACTION_DIM), (ACTION_DIM,))


def _build(algorithm: str, cfg):
    recipe = _recipe(algorithm)
    cpu = torch.device("cpu")
    if algorithm == "td3":
        actor = recipe.make_td3_actor(cfg, OBS_DIM, SPEC, cpu)
    else:
        actor = make_tanh_normal_actor(cfg, OBS_DIM, SPEC, cpu)
    network = cfg.network
    critic = make_critic(cfg, OBS_DIM, ACTION_DIM, cpu, dropout=network.get("critic_dropout", 0.0),
                         layer_norm=network.get("critic_layer_norm", False))
    loss_module, target_updater = recipe.make_loss_module(cfg, actor, critic, SPEC)
    return recipe, loss_module, target_updater


def _optimizers(algorithm, loss_module, cfg):
    from torchrl.objectives import group_optimizers

    if algorithm == "td3":
        return (make_adam(loss_module.qvalue_network_params, 3e-4, cfg),
                make_adam(loss_module.actor_network_params, 3e-4, cfg))
    return (group_optimizers(
        make_adam(loss_module.actor_network_params, 3e-4, cfg),
        make_adam(loss_module.qvalue_network_params, 3e-4, cfg),
        torch.optim.Adam([loss_module.log_alpha], lr=3e-4),
    ),)


def _train(algorithm, recipe, loss, loss_module, target_updater, optimizers, batches):
    update = recipe.make_update(loss, *optimizers, target_updater)
    torch.manual_seed(1234)
    losses = []
    for index, batch in enumerate(batches):
        out = update(batch.clone(), index % 2 == 1) if algorithm == "td3" else update(batch.clone())
        losses.append(out)
    return losses


@pytest.mark.parametrize(("algorithm", "preset"), [("td3", "sota"), ("sac", "sota"), ("redq", "sota"), ("sac", "droq")])
@pytest.mark.parametrize("fused_adam", [False, True])
def test_fused_updates_match_torchrl_losses(algorithm, preset, fused_adam):
    """DroQ too: its dropout masks are drawn as TorchRL's vmap draws them, so the losses agree."""
    cfg = _cfg(algorithm, f"optim.fused_adam={str(fused_adam).lower()}", f"preset={preset}")
    torch.manual_seed(0)
    recipe, plain_module, plain_target = _build(algorithm, cfg)
    fused_module = copy.deepcopy(plain_module)
    initial_state = copy.deepcopy(plain_module.state_dict())
    fused_target = type(plain_target)(fused_module, eps=plain_target.eps)
    batches = _batches()

    fused = make_fused_loss(cfg, fused_module)
    assert isinstance(fused, {"td3": FusedTD3Loss, "sac": FusedSACLoss, "redq": FusedREDQLoss}[algorithm])
    plain_losses = _train(algorithm, recipe, plain_module, plain_module, plain_target,
                          _optimizers(algorithm, plain_module, cfg), batches)
    fused_losses = _train(algorithm, recipe, fused, fused_module, fused_target,
                          _optimizers(algorithm, fused_module, cfg), batches)

    for plain, fast in zip(plain_losses, fused_losses):
        assert set(plain.keys()) == set(fast.keys())
        for key in plain.keys():
            torch.testing.assert_close(fast[key], plain[key], rtol=1e-5, atol=1e-6, msg=key)
    plain_state, fused_state = plain_module.state_dict(), fused_module.state_dict()
    assert plain_state.keys() == fused_state.keys()
    for key, value in plain_state.items():
        torch.testing.assert_close(fused_state[key], value, rtol=1e-5, atol=1e-6, msg=key)
    # the updates did train: every online weight moved away from where it started
    for key, value in plain_module.state_dict().items():
        if key.startswith(("qvalue_network_params", "actor_network_params")) and key.endswith(("weight", "bias")):
            assert not torch.equal(value, initial_state[key]), key


def test_fused_path_is_the_recipe_default():
    for algorithm in ("td3", "sac", "redq"):
        cfg = _cfg(algorithm)
        assert cfg.optim.fused_loss == "auto" and cfg.optim.fused_adam is True
        _, loss_module, _ = _build(algorithm, cfg)
        assert make_fused_loss(cfg, loss_module) is not loss_module


def test_droq_critics_are_fused_and_dropout_follows_the_training_flag():
    cfg = _cfg("sac", "preset=droq")
    _, droq, _ = _build("sac", cfg)
    assert any(isinstance(m, torch.nn.Dropout) for m in droq.qvalue_network.modules())
    assert any(isinstance(m, torch.nn.LayerNorm) for m in droq.qvalue_network.modules())
    fused = make_fused_loss(cfg, droq)
    assert isinstance(fused, FusedSACLoss)
    batch = _batches()[0]
    critic = fused._critic
    train_a, train_b = critic(batch, droq.qvalue_network_params), critic(batch, droq.qvalue_network_params)
    assert not torch.equal(train_a, train_b)  # dropout draws a new mask each call
    # TorchRL keeps the loss' critic out of the loss module's children (loss.eval() leaves it
    # training, so DroQ's loss always drops out): the layer's own flag is what counts
    droq.qvalue_network.eval()
    eval_a, eval_b = critic(batch, droq.qvalue_network_params), critic(batch, droq.qvalue_network_params)
    torch.testing.assert_close(eval_a, eval_b, rtol=0, atol=0)
    # in eval mode the first critic's fused output is the module's own under its weights
    with droq.qvalue_network_params[0].to_module(droq.qvalue_network):
        first = droq.qvalue_network(batch.clone())["state_action_value"]
    torch.testing.assert_close(eval_a[0], first, rtol=1e-5, atol=1e-6)


def test_dropout_critics_with_shared_masks_are_not_fused_and_say_why():
    cfg = _cfg("sac", "preset=droq")
    _, droq, _ = _build("sac", cfg)
    droq.set_vmap_randomness("same")
    assert "vmap_randomness='same'" in fusable(droq)
    assert make_fused_loss(cfg, droq) is droq  # auto: TorchRL's loss, logged
    with pytest.raises(ValueError, match="optim.fused_loss=true.*cannot be fused"):
        make_fused_loss(_cfg("sac", "preset=droq", "optim.fused_loss=true"), droq)
    _, loss_module, _ = _build("sac", _cfg("sac"))
    assert make_fused_loss(_cfg("sac", "optim.fused_loss=false"), loss_module) is loss_module


def test_fuse_loss_rejects_other_losses():
    from torchrl.objectives import DDPGLoss

    sys.path.insert(0, str(ROOT / "tests"))
    from factories import make_ddpg_loss

    loss = make_ddpg_loss(OBS_DIM, ACTION_DIM)
    assert isinstance(loss, DDPGLoss)
    with pytest.raises(ValueError, match="no fused version of DDPGLoss"):
        fuse_loss(loss)


def test_bad_fused_loss_setting_is_named():
    with pytest.raises(ValueError, match="optim.fused_loss"):
        _cfg("td3", "optim.fused_loss=sometimes")
    with pytest.raises(ValueError, match="num_threads"):
        _cfg("td3", "num_threads=0")




@pytest.mark.parametrize("fused_loss", ["auto", "false"])
@pytest.mark.parametrize("algorithm", ["td3", "sac", "redq"])
def test_bf16_updates_train_with_fp32_weights_and_losses(algorithm, fused_loss, monkeypatch):
    """optim.precision=bf16: finite fp32 losses near the fp32 ones but not equal to them, fp32 weights that move.

    Runs on every CPU: where bf16 is not native the config check is told it is, and the bf16
    matmuls are emulated (slow, but not at these sizes), so the test runs in CI too.
    """
    from torchrl_least.training import Bf16Loss

    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)
    torch.manual_seed(0)
    cfg32 = _cfg(algorithm, f"optim.fused_loss={fused_loss}")
    cfg16 = _cfg(algorithm, f"optim.fused_loss={fused_loss}", "optim.precision=bf16")
    recipe, module32, target32 = _build(algorithm, cfg32)
    module16 = copy.deepcopy(module32)
    initial_state = copy.deepcopy(module32.state_dict())
    target16 = type(target32)(module16, eps=target32.eps)
    loss16 = make_fused_loss(cfg16, module16)
    assert isinstance(loss16, Bf16Loss) and not isinstance(make_fused_loss(cfg32, module32), Bf16Loss)
    batches = _batches()
    losses32 = _train(algorithm, recipe, make_fused_loss(cfg32, module32), module32, target32,
                      _optimizers(algorithm, module32, cfg32), batches)
    losses16 = _train(algorithm, recipe, loss16, module16, target16, _optimizers(algorithm, module16, cfg16), batches)
    for full, half in zip(losses32, losses16):
        for key in full.keys():
            assert half[key].dtype == torch.float32 and torch.isfinite(half[key]).all(), key
            # bf16 keeps ~3 significant digits: near, not equal
            torch.testing.assert_close(half[key], full[key], rtol=0.1, atol=0.05, msg=key)
    # ... and really computed in bf16: with autocast a no-op the losses would equal fp32's bit for bit
    assert any(not torch.equal(half[key], full[key]) for full, half in zip(losses32, losses16) for key in full.keys())
    for key, value in module16.state_dict().items():
        if value.is_floating_point():
            assert value.dtype == torch.float32, key
        if key.startswith(("qvalue_network_params", "actor_network_params")) and key.endswith(("weight", "bias")):
            assert not torch.equal(value, initial_state[key]), key


def test_bf16_is_refused_where_the_device_has_none(monkeypatch):
    for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"):
        monkeypatch.setattr(torch.cpu, name, lambda: False, raising=False)
    with pytest.raises(ValueError, match=r"optim.precision=bf16 is refused on device='cpu'.*AVX512-BF16 nor AMX"):
        _cfg("td3", "optim.precision=bf16")
    with pytest.raises(ValueError, match="optim.precision must be one of"):
        _cfg("sac", "optim.precision=fp16")
    assert _cfg("sac").optim.precision == "fp32"


@pytest.mark.parametrize("algorithm", ["td3", "sac", "redq"])
def test_foreach_soft_update_is_torchrl_soft_update(algorithm):
    """The recipes' ForeachSoftUpdate moves every target exactly as TorchRL's SoftUpdate does."""
    from torchrl.objectives import SoftUpdate

    from torchrl_least.training import ForeachSoftUpdate

    cfg = _cfg(algorithm)
    torch.manual_seed(0)
    _, foreach_module, foreach_updater = _build(algorithm, cfg)
    assert type(foreach_updater) is ForeachSoftUpdate
    plain_module = copy.deepcopy(foreach_module)
    plain_updater = SoftUpdate(plain_module, eps=foreach_updater.eps)
    initial = copy.deepcopy(plain_module.state_dict())
    for step in range(3):
        with torch.no_grad():  # stand-in for optimiser steps: move every online parameter
            for module in (plain_module, foreach_module):
                for key in ("qvalue_network_params", "actor_network_params"):
                    for param in getattr(module, key).values(True, True):
                        if param.requires_grad:  # weights, not buffers such as TanhModule's bounds
                            param.add_(0.01 * (step + 1))
        plain_updater.step()
        foreach_updater.step()
    plain_state, foreach_state = plain_module.state_dict(), foreach_module.state_dict()
    targets = [key for key in plain_state if key.startswith("target_") and plain_state[key].is_floating_point()]
    assert targets and any(not torch.equal(plain_state[key], initial[key]) for key in targets)
    for key, value in plain_state.items():
        assert torch.equal(foreach_state[key], value), key
    assert foreach_updater.state_dict() == plain_updater.state_dict()


def test_detached_first_critics_are_the_detached_tensordict_slice_without_building_it():
    """``critic(inputs, params, detach=True, first=k)`` equals ``critic(inputs, params.detach()[:k])``, bit for bit."""
    recipe = _recipe("td3")
    cfg = _cfg("td3")
    spec = Bounded(-torch.ones(ACTION_DIM), torch.ones(ACTION_DIM), (ACTION_DIM,))
    actor = recipe.make_td3_actor(cfg, OBS_DIM, spec, torch.device("cpu"))
    loss_module, _ = recipe.make_loss_module(cfg, actor, make_critic(cfg, OBS_DIM, ACTION_DIM, torch.device("cpu")), spec)
    critic = FusedTD3Loss(loss_module)._critic
    params = loss_module.qvalue_network_params
    action = torch.rand(BATCH, ACTION_DIM, requires_grad=True)
    inputs = {"observation": torch.randn(BATCH, OBS_DIM), "action": action}
    first = critic(inputs, params, detach=True, first=1)
    assert torch.equal(first, critic(inputs, params.detach()[0]))
    both = critic(inputs, params, detach=True)
    assert torch.equal(both, critic(inputs, params.detach()))
    first.sum().backward()  # the gradient reaches the action, never the critic's weights
    assert action.grad is not None and all(p.grad is None for p in params.values(True, True))
    with pytest.raises(ValueError, match="first=3"):
        critic(inputs, params, first=3)
    with pytest.raises(ValueError, match="first=1"):
        critic(inputs, params[0], first=1)
