"""The recipes' diagnostics: FAU of the critic, the mazes' final positions, the Q̂ / TD-error snapshots."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, LazyTensorStorage, ReplayBuffer
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import TD3Loss

from torchrl_least import LEAST_KEYS, LEASTValueHook
from torchrl_least.analysis import read_eval_positions, read_snapshot
from torchrl_least.training import (
    ReplaySnapshot,
    critic_fau,
    fraction_active_units,
    resolve_config,
    snapshot_path,
)
from torchrl_least.training.evaluation import append_eval_positions

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"


def hand_built_net() -> nn.Sequential:
    """2 → 3 → 2 → 1 with known weights: the activations on the test inputs are written out below."""
    net = nn.Sequential(nn.Linear(2, 3), nn.ReLU(), nn.Linear(3, 2), nn.ReLU(), nn.Linear(2, 1))
    with torch.no_grad():
        net[0].weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]]))
        net[0].bias.zero_()
        net[2].weight.copy_(torch.tensor([[1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]]))
        net[2].bias.zero_()
    return net


def test_fau_of_a_hand_built_net():
    net = hand_built_net()
    # x = (1, 2): layer 1 = relu(1, 2, -3) = (1, 2, 0) -> 2 of 3 on; layer 2 = relu(3, -3) -> 1 of 2 on.
    # x = (-1, -1): layer 1 = relu(-1, -1, 2) -> 1 of 3; layer 2 = relu(2, -2) -> 1 of 2.
    inputs = torch.tensor([[1.0, 2.0], [-1.0, -1.0]])
    assert fraction_active_units(net, inputs) == pytest.approx((2 + 1 + 1 + 1) / 10)
    assert fraction_active_units(net, inputs, scope=net[1]) == pytest.approx(3 / 6)  # the first layer only
    assert not any(module._forward_hooks for module in net.modules())  # the hooks are removed
    with pytest.raises(ValueError, match="activation module"):
        fraction_active_units(nn.Sequential(nn.Linear(2, 2), nn.Tanh()), inputs)


def td3_loss(activation=nn.ReLU) -> TD3Loss:
    actor = TensorDictModule(nn.Sequential(MLP(in_features=3, out_features=2, num_cells=[8]), nn.Tanh()),
                             ["observation"], ["action"])
    critic = ValueOperator(MLP(in_features=5, out_features=1, num_cells=[16, 16], activation_class=activation),
                           ["action", "observation"])
    loss = TD3Loss(actor, critic, action_spec=Bounded(-1.0, 1.0, shape=(2,)))
    loss.make_value_estimator(gamma=0.9)
    return loss


def transitions(n: int, seed: int = 0) -> TensorDict:
    generator = torch.Generator().manual_seed(seed)
    data = TensorDict(observation=torch.randn(n, 3, generator=generator),
                      action=torch.rand(n, 2, generator=generator) * 2 - 1, batch_size=[n])
    data["next"] = TensorDict(observation=torch.randn(n, 3, generator=generator),
                              reward=torch.randn(n, 1, generator=generator),
                              terminated=torch.zeros(n, 1, dtype=torch.bool), batch_size=[n])
    return data


class FixedBuffer:
    """A 'replay buffer' whose sample is always the same batch (and still draws a random number)."""

    def __init__(self, batch):
        self.batch = batch

    def sample(self):
        torch.rand(1)  # a real sampler draws from the global RNG
        return self.batch


def test_critic_fau_is_the_first_critics_and_leaves_the_rng_alone():
    loss = td3_loss()
    with torch.no_grad():  # make the two critics differ
        loss.qvalue_network_params["module", "0", "weight"][1].mul_(-1.0)
    batch = transitions(300)
    state = torch.get_rng_state()
    fau = critic_fau(loss, FixedBuffer(batch))["train/critic_fau"]
    assert torch.equal(state, torch.get_rng_state())
    with loss.qvalue_network_params[0].to_module(loss.qvalue_network):
        expected = fraction_active_units(loss.qvalue_network, batch[:256])
    assert fau == pytest.approx(expected)
    with loss.qvalue_network_params[1].to_module(loss.qvalue_network):
        assert fraction_active_units(loss.qvalue_network, batch[:256]) != pytest.approx(fau)

    replay = ReplayBuffer(storage=LazyTensorStorage(100), batch_size=32)
    replay.extend(batch[:100])
    assert 0.0 < critic_fau(loss, replay)["train/critic_fau"] < 1.0
    assert critic_fau(td3_loss(nn.Tanh), replay) == {}  # no ReLU-like unit: nothing logged


def test_eval_positions_append_and_drop_rows_of_a_killed_run(tmp_path):
    path = tmp_path / "eval_positions.csv"
    append_eval_positions(path, 500, torch.tensor([[0.5, -1.0], [1.5, 2.0]]))
    append_eval_positions(path, 1000, np.array([[0.0, 0.0]]))
    append_eval_positions(path, 1000, np.array([[3.0, 4.0]]))  # the resumed run evaluates 1000 again
    np.testing.assert_array_equal(read_eval_positions(path), [[500, 0, 0.5, -1.0], [500, 1, 1.5, 2.0],
                                                              [1000, 0, 3.0, 4.0]])
    assert path.read_text().splitlines()[0] == "frames,episode,x,y"
    with pytest.raises(ValueError, match="positions"):
        append_eval_positions(path, 1500, np.zeros(3))


def batch_with_diagnostics(q, td_error) -> TensorDict:
    n = len(q)
    batch = TensorDict(batch_size=[n])
    batch["next"] = TensorDict(batch_size=[n])
    batch["next", LEAST_KEYS.q] = torch.tensor(q, dtype=torch.float32).reshape(n, 1)
    batch["next", LEAST_KEYS.td_error] = torch.tensor(td_error, dtype=torch.float32).reshape(n, 1)
    return batch


def test_replay_snapshot_keeps_the_last_transitions_and_writes_at_its_frames(tmp_path):
    snapshots = ReplaySnapshot(tmp_path, [250, 100], capacity=3)
    assert snapshots.update(batch_with_diagnostics([1, 2], [10, 20]), 50) is None
    written = snapshots.update(batch_with_diagnostics([3, 4], [30, 40]), 100)
    assert written == snapshot_path(tmp_path, 100) == tmp_path / "least_snapshot_100.npz"
    saved = read_snapshot(written)
    np.testing.assert_array_equal(saved["q"], [2, 3, 4])  # the last 3, oldest first
    np.testing.assert_array_equal(saved["td_error"], [20, 30, 40])
    assert saved["frames"] == 100
    snapshots.update(batch_with_diagnostics([5, 6, 7, 8], [50, 60, 70, 80]), 300)  # passes 250 at 300 frames
    saved = read_snapshot(tmp_path / "least_snapshot_250.npz")
    np.testing.assert_array_equal(saved["q"], [6, 7, 8])
    assert saved["frames"] == 300 and saved["requested_frames"] == 250
    assert not snapshots.pending and snapshots.update(batch_with_diagnostics([9], [90]), 400) is None

    resumed = ReplaySnapshot(tmp_path, [100, 250, 400, 500], capacity=3, frames_done=300)
    assert resumed.pending == [400, 500]  # frames passed before the resume are skipped
    assert ReplaySnapshot(tmp_path, [250, 400], frames_done=200).pending == [400]  # a resume keeps 250's, written
    assert ReplaySnapshot(tmp_path, [250, 400], frames_done=0).pending == [250, 400]  # a fresh start moves it aside
    with pytest.raises(KeyError, match="value_hook"):
        ReplaySnapshot(tmp_path, [10]).update(transitions(2), 10)
    with pytest.raises(ValueError, match="frames"):
        ReplaySnapshot(tmp_path, [-1])


def test_replay_snapshot_of_a_vanilla_run_uses_the_value_hook(tmp_path):
    loss = td3_loss()
    hook = LEASTValueHook.from_loss(loss)
    batch = transitions(5)
    snapshots = ReplaySnapshot(tmp_path, [5], capacity=10, value_hook=hook)
    snapshots.update(batch, 5)
    expected = hook(batch.select(*hook.in_keys))
    saved = read_snapshot(tmp_path / "least_snapshot_5.npz")
    np.testing.assert_allclose(saved["q"], expected[LEAST_KEYS.q].reshape(-1).numpy(), rtol=1e-6)
    np.testing.assert_allclose(saved["td_error"], expected[LEAST_KEYS.td_error].reshape(-1).numpy(), rtol=1e-6)
    assert LEAST_KEYS.q not in batch.keys(True)  # the collected batch is left as it was


def resolve(algorithm: str, *overrides: str):
    import hydra

    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        cfg = hydra.compose(config_name=algorithm, overrides=list(overrides))
    return resolve_config(cfg, algorithm, overrides=list(overrides))


@pytest.mark.parametrize(
    "value",
    ["5", "[-1]", "[1.5]", "[2000000]", "null", "[true]"],
)
def test_snapshot_frames_must_be_a_list_of_frames(value):
    with pytest.raises(ValueError, match=re.escape("logger.snapshot_frames")):
        resolve("sac", f"logger.snapshot_frames={value}")


def test_snapshot_frames_default_and_accepted_values():
    assert list(resolve("td3").logger.snapshot_frames) == []
    assert list(resolve("sac", "logger.snapshot_frames=[0,200000,1000000]").logger.snapshot_frames) == [
        0, 200_000, 1_000_000]


def test_drqv2_fau_counts_q1_of_the_encoded_pixels_and_its_snapshot_hook(tmp_path):
    from torchrl_least.drqv2.loss import DrQv2Loss
    from torchrl_least.drqv2.networks import make_drqv2_modules
    from torchrl_least.training import make_replay_snapshot

    encoder, actor, critic = make_drqv2_modules(3, 2, image_size=32, feature_dim=8, hidden_dim=16)
    loss = DrQv2Loss(encoder, actor, critic)
    generator = torch.Generator().manual_seed(0)
    batch = TensorDict(pixels=torch.randint(0, 255, (6, 3, 32, 32), dtype=torch.uint8, generator=generator),
                       action=torch.rand(6, 2, generator=generator) * 2 - 1, batch_size=[6])
    batch["next"] = TensorDict(pixels=batch["pixels"].flip(0), reward=torch.randn(6, 1, generator=generator),
                               terminated=torch.zeros(6, 1, dtype=torch.bool), batch_size=[6])
    fau = critic_fau(loss, FixedBuffer(batch))["train/critic_fau"]
    with torch.no_grad(), loss.qvalue_network_params.to_module(loss.qvalue_network):
        encoded = encoder(batch.clone())
        expected = fraction_active_units(loss.qvalue_network, encoded, scope=loss.qvalue_network.module.q1)
    assert fau == pytest.approx(expected)

    cfg = OmegaConf.create({"logger": {"snapshot_frames": [12], "log_dir": str(tmp_path)},
                            "least": {"q_reduction": "min"}, "replay_buffer": {"size": 1000}})
    from torchrl_least.drqv2.hook import make_drqv2_value_hook

    # a vanilla DrQ-v2 run: the encoded value hook
    snapshots = make_replay_snapshot(cfg, None, loss, make_hook=make_drqv2_value_hook)
    assert snapshots.capacity == 1000
    snapshots.update(batch, 12)
    saved = read_snapshot(tmp_path / "least_snapshot_12.npz")
    assert saved["q"].shape == saved["td_error"].shape == (6,) and np.isfinite(saved["td_error"]).all()


def test_loss_meter_averages_each_key_over_the_updates_that_had_it():
    from tensordict import TensorDict

    from torchrl_least.training import LossMeter

    meter = LossMeter()
    for update in range(6):
        losses = TensorDict(loss_qvalue=torch.tensor(float(update)))
        if update % 2 == 1:  # TD3's delayed actor loss
            losses["loss_actor"] = torch.tensor(10.0 * update)
        meter.add(losses)
    # one running sum per key, whatever the window's length
    assert set(meter.sums) == {"loss_qvalue", "loss_actor"}
    assert meter.compute() == {"train/loss_qvalue": 2.5, "train/loss_actor": 30.0}
    assert meter.compute() == {}


class RecordingJudge:
    """A stand-in shadow LEAST: flags chosen steps and records the exploration type it judged under."""

    def __init__(self, flagged_step: int):
        self.flagged_step, self.exploration = flagged_step, None

    def judge(self, rollout):
        from torchrl.envs.utils import exploration_type

        self.exploration = exploration_type()
        would_stop = torch.zeros(*rollout.shape, 1, dtype=torch.bool)
        would_stop[self.flagged_step] = True
        return would_stop


def test_play_episode_is_deterministic_and_judged_under_the_same_exploration():
    from torchrl.envs import GymEnv, StepCounter, TransformedEnv
    from torchrl.envs.utils import ExplorationType

    from tests.factories import make_sac_actor
    from torchrl_least.training.evaluation import evaluate, play_episode

    env = TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps=12))
    actor = make_sac_actor(3, 1, env.action_spec)
    episodes = []
    for _ in range(2):
        env.set_seed(5)
        episodes.append(play_episode(env, actor, max_steps=50))
    # A sampled TanhNormal would differ between the two plays; the deterministic actor's mode does not.
    assert episodes[0].shape == (12,)
    torch.testing.assert_close(episodes[0]["action"], episodes[1]["action"], rtol=0, atol=0)
    assert ("next", *LEAST_KEYS.would_stop) not in episodes[0].keys(True)

    judge = RecordingJudge(flagged_step=4)
    judged = play_episode(env, actor, max_steps=50, shadow=judge)
    assert judge.exploration == ExplorationType.DETERMINISTIC
    assert judged["next", *LEAST_KEYS.would_stop].reshape(-1).nonzero().flatten().tolist() == [4]

    metrics = evaluate(env, actor, episodes=3, max_steps=50, env_name="Pendulum-v1", shadow=judge)
    assert metrics["eval/episode_length"] == 12
    assert metrics["eval/would_cut_fraction"] == 1.0 and metrics["eval/would_cut_step"] == 4.0
    assert "eval/kept_return" not in metrics and "eval/normalized_score" not in metrics
