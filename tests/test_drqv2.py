"""DrQ-v2 + LEAST: architecture, augmentation, n-step returns, replay, loss, value hook, config, recipe smoke run."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.objectives import SoftUpdate

from torchrl_least.drqv2 import (
    DrQv2Loss,
    FrameStackReplayBuffer,
    LinearSchedule,
    RandomShiftsAug,
    make_drqv2_modules,
    make_drqv2_value_hook,
    n_step_return,
)
from torchrl_least.drqv2.config import resolve_drq_config
from torchrl_least.drqv2.returns import bootstrap_discount
from torchrl_least.training import read_train_episodes

REPO = Path(__file__).resolve().parents[1]
RECIPE = REPO / "recipes" / "drq_least.py"
CONFIG = REPO / "recipes" / "config"


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One torch thread: on a small shared CPU, parallel ops stall whenever a core is busy elsewhere."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# -- architecture ---------------------------------------------------------------------------------
def test_parameter_counts_match_drqv2_for_walker_walk():
    # walker-walk: 3 stacked RGB frames (9 channels) of 84x84, 6 actions, feature dim 50, hidden 1024.
    channels, actions, feature, hidden, filters = 9, 6, 50, 1024, 32

    def conv(c_in, c_out):
        return c_in * c_out * 3 * 3 + c_out

    def linear(n_in, n_out):
        return n_in * n_out + n_out

    side = 84
    side = (side - 3) // 2 + 1  # 41, stride 2
    side = side - 2 - 2 - 2  # three stride-1 3x3 convolutions: 35
    repr_dim = filters * side * side
    assert repr_dim == 39200
    trunk = linear(repr_dim, feature) + 2 * feature  # Linear + LayerNorm (weight and bias)
    expected_encoder = conv(channels, filters) + 3 * conv(filters, filters)
    expected_actor = trunk + linear(feature, hidden) + linear(hidden, hidden) + linear(hidden, actions)
    q_head = linear(feature + actions, hidden) + linear(hidden, hidden) + linear(hidden, 1)
    expected_critic = trunk + 2 * q_head

    encoder, actor, critic = make_drqv2_modules(channels, actions, feature_dim=feature, hidden_dim=hidden)
    assert encoder.module.repr_dim == repr_dim
    assert (_count(encoder), _count(actor), _count(critic)) == (expected_encoder, expected_actor, expected_critic)
    assert (expected_encoder, expected_actor, expected_critic) == (30_368, 3_068_124, 4_178_136)

    # Shapes: an unbatched frame stack and a batch of them.
    td = TensorDict(pixels=torch.randint(0, 256, (channels, 84, 84), dtype=torch.uint8))
    td = critic(actor(encoder(td)))
    assert td["encoding"].shape == (repr_dim,) and td["action"].shape == (actions,)
    assert td["state_action_value"].shape == (1,) and td["twin_state_action_value"].shape == (2,)
    assert td["action"].abs().max() <= 1
    assert torch.equal(td["state_action_value"], td["twin_state_action_value"].amin(-1, keepdim=True))


# -- augmentation ---------------------------------------------------------------------------------
def _crops(x: torch.Tensor, pad: int) -> list[torch.Tensor]:
    padded = torch.nn.functional.pad(x.float(), (pad,) * 4, mode="replicate")
    size = x.shape[-1]
    return [padded[..., dy:dy + size, dx:dx + size] for dy in range(2 * pad + 1) for dx in range(2 * pad + 1)]


@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
def test_random_shift_is_an_integer_shift_of_at_most_pad(dtype):
    aug = RandomShiftsAug(pad=4)
    x = torch.randint(0, 256, (4, 9, 84, 84)).to(dtype)
    out = aug(x)
    assert out.shape == x.shape and out.dtype == dtype
    for image, shifted in zip(x, out):
        # Some crop of the replicate-padded image, i.e. a shift by at most 4 pixels per axis (the
        # tolerance is float rounding of the grid; a wrong pixel would be off by ~100 on noise).
        errors = [(shifted.float() - crop).abs().max().item() for crop in _crops(image, 4)]
        assert min(errors) < 0.05


def test_random_shift_explicit_shift_and_identity():
    aug = RandomShiftsAug(pad=4)
    x = torch.randint(0, 256, (2, 3, 84, 84), dtype=torch.uint8)
    assert torch.equal(aug(x, shift=torch.zeros(2, 2, dtype=torch.long)), x)
    assert torch.allclose(aug(x.float(), shift=torch.zeros(2, 2, dtype=torch.long)), x.float(), atol=0.01)
    assert torch.equal(RandomShiftsAug(pad=0)(x), x)
    # shift = (dx, dy): out[i, j] = x[clamp(i + dy), clamp(j + dx)].
    out = aug(x, shift=torch.tensor([[3, -2], [-4, 4]]))
    assert torch.equal(out[0, :, 2:, :81], x[0, :, :82, 3:])
    assert torch.equal(out[1, :, :80, 4:], x[1, :, 4:, :80])
    assert torch.equal(out[0, :, :2, :81], x[0, :, :1, 3:].expand(-1, 2, -1))  # the top row, replicated
    with pytest.raises(ValueError, match="shift"):
        aug(x, shift=torch.tensor([[5, 0], [0, 0]]))


# -- schedule ---------------------------------------------------------------------------------------
def test_std_schedule_values():
    schedule = LinearSchedule(1.0, 0.1, 500_000)
    assert schedule(0) == 1.0
    assert schedule(100_000) == pytest.approx(0.82)
    assert schedule(250_000) == pytest.approx(0.55)
    assert schedule(500_000) == pytest.approx(0.1)
    assert schedule(3_000_000) == pytest.approx(0.1)
    humanoid = LinearSchedule(1.0, 0.1, 2_000_000)
    assert humanoid(1_000_000) == pytest.approx(0.55)
    # The offset shifts the clock (the noise counts only the actions it noised).
    assert LinearSchedule(1.0, 0.1, 500_000, offset=2000)(0) == pytest.approx(schedule(2000))
    with pytest.raises(ValueError, match="duration"):
        LinearSchedule(1.0, 0.1, 0)


# -- n-step returns -------------------------------------------------------------------------------
GAMMA = 0.9
# Episode A: 5 transitions, rewards 1..5, the last one cut by LEAST (truncated: bootstraps).
# Episode B: 4 transitions, rewards 10..40, the last one terminated (no bootstrap).
REWARDS = [1.0, 2.0, 3.0, 4.0, 5.0, 10.0, 20.0, 30.0, 40.0]
DONE = [False, False, False, False, True, False, False, False, True]
TERMINATED = [False] * 8 + [True]
#                 (R, m, terminated) of each transition, by hand, for n = 3
EXPECTED = [
    (1 + 0.9 * 2 + 0.81 * 3, 3, False),
    (2 + 0.9 * 3 + 0.81 * 4, 3, False),
    (3 + 0.9 * 4 + 0.81 * 5, 3, False),  # reaches the cut: bootstraps from the final observation
    (4 + 0.9 * 5, 2, False),
    (5.0, 1, False),  # the cut transition itself: bootstraps with gamma^1
    (10 + 0.9 * 20 + 0.81 * 30, 3, False),
    (20 + 0.9 * 30 + 0.81 * 40, 3, True),  # reaches the termination: no bootstrap
    (30 + 0.9 * 40, 2, True),
    (40.0, 1, True),
]


def test_n_step_return_of_hand_made_trajectory():
    n = 3
    pad = n - 1  # windows past the trajectory's end read garbage, which must not leak in
    reward = torch.tensor(REWARDS + [float("nan")] * pad)
    done = torch.tensor(DONE + [True] * pad)
    terminated = torch.tensor(TERMINATED + [False] * pad)
    windows = torch.arange(len(REWARDS)).unsqueeze(-1) + torch.arange(n)
    ret, steps, term = n_step_return(reward[windows], terminated[windows], done[windows], GAMMA)
    assert torch.allclose(ret.squeeze(-1), torch.tensor([e[0] for e in EXPECTED]))
    assert steps.squeeze(-1).tolist() == [e[1] for e in EXPECTED]
    assert term.squeeze(-1).tolist() == [e[2] for e in EXPECTED]
    discount = bootstrap_discount(steps, term, GAMMA).squeeze(-1)
    assert discount[4] == pytest.approx(0.9)  # cut by LEAST: still bootstraps
    assert discount[2] == pytest.approx(0.729)
    assert discount[6:].tolist() == [0.0, 0.0, 0.0]  # terminated: no bootstrap


# -- replay buffer --------------------------------------------------------------------------------
def _frame(episode: int, step: int) -> torch.Tensor:
    """A 3-channel 2x2 frame that names its (episode, step)."""
    return torch.tensor([episode, step, 7], dtype=torch.uint8).view(3, 1, 1).expand(3, 2, 2)


def _stack(episode: int, step: int, frame_stack: int = 3) -> torch.Tensor:
    """The frame stack CatFrames gives at ``step`` (the first frame repeated before the start)."""
    return torch.cat([_frame(episode, max(s, 0)) for s in range(step - frame_stack + 1, step + 1)])


def _batch(episodes: list[tuple[int, list[float], list[bool], list[bool]]]) -> TensorDict:
    """A collector-like batch of one env: (episode id, rewards, done, terminated) per episode, in order."""
    rows = []
    for episode, rewards, done, terminated in episodes:
        for step, (r, d, t) in enumerate(zip(rewards, done, terminated)):
            rows.append(TensorDict({
                "pixels": _stack(episode, step), "action": torch.full((1,), float(10 * episode + step)),
                "step_count": torch.tensor([step]),
                "next": {"pixels": _stack(episode, step + 1), "reward": torch.tensor([r]),
                         "done": torch.tensor([d]), "terminated": torch.tensor([t])},
            }))
    return torch.stack(rows)


def test_replay_buffer_rebuilds_stacks_and_n_step_targets():
    rb = FrameStackReplayBuffer(100, frame_stack=3, n_step=3, gamma=GAMMA, batch_size=4)
    batch = _batch([(1, REWARDS[:5], DONE[:5], TERMINATED[:5]), (2, REWARDS[5:], DONE[5:], TERMINATED[5:])])
    rb.extend(batch[:3])  # the first episode spans two collector batches
    rb.extend(batch[3:])
    assert len(rb) == 9 + 2  # 9 transitions, a final observation per finished episode
    rows = rb.valid_rows()
    assert len(rows) == 9
    data = rb.transitions(rows)
    assert torch.allclose(data["next", "reward"].squeeze(-1), torch.tensor([e[0] for e in EXPECTED]))
    assert data["steps_to_next_obs"].squeeze(-1).tolist() == [e[1] for e in EXPECTED]
    assert data["next", "terminated"].squeeze(-1).tolist() == [e[2] for e in EXPECTED]
    steps = [0, 1, 2, 3, 4, 0, 1, 2, 3]
    episodes = [1] * 5 + [2] * 4
    for i, (episode, step) in enumerate(zip(episodes, steps)):
        assert torch.equal(data["pixels"][i], _stack(episode, step))
        assert torch.equal(data["next", "pixels"][i], _stack(episode, step + EXPECTED[i][1]))
        assert data["action"][i].item() == 10 * episode + step
    assert rb.sample(16)["pixels"].shape == (16, 9, 2, 2)


def test_replay_buffer_wraps_around_and_round_trips():
    rb = FrameStackReplayBuffer(13, frame_stack=3, n_step=2, gamma=GAMMA, batch_size=8)
    for episode in range(1, 6):  # 5 episodes of 4 transitions + 1 final row: 25 rows through 13 slots
        rb.extend(_batch([(episode, [1.0] * 4, [False] * 3 + [True], [False] * 4)]))
    assert len(rb) == 13
    rows = rb.valid_rows()
    data = rb.transitions(rows)
    for i in range(len(rows)):
        episode, step = int(data["pixels"][i, -3, 0, 0]), int(data["pixels"][i, -2, 0, 0])
        assert torch.equal(data["pixels"][i], _stack(episode, step))
        m = int(data["steps_to_next_obs"][i])
        assert torch.equal(data["next", "pixels"][i], _stack(episode, step + m))
    # Oldest surviving rows whose frame history was overwritten are never sampled.
    assert 2 not in {int(e) for e in data["pixels"][:, -3, 0, 0]}
    restored = FrameStackReplayBuffer(13, frame_stack=3, n_step=2, gamma=GAMMA)
    restored.load_state_dict(rb.state_dict())
    assert torch.equal(restored.valid_rows(), rows)
    assert torch.equal(restored.transitions(rows)["next", "pixels"], data["next", "pixels"])


@pytest.mark.slow
def test_quadruped_actions_in_plus_minus_one_reach_its_asymmetric_actuator_bounds():
    """DrQ-v2's actor lives in ±1; the env maps ±1 onto quadruped's [-1, 1.1] and [-0.8, 0.8] actuators."""
    import numpy as np

    from torchrl_least.drqv2 import make_dmc_env, setup_rendering

    setup_rendering()
    env = make_dmc_env("quadruped", "run", image_size=16, max_episode_steps=5, seed=0)
    try:
        spec = env.action_spec_unbatched
        assert torch.equal(spec.space.low, -torch.ones(12)) and torch.equal(spec.space.high, torch.ones(12))
        physics = env.base_env._env.physics  # through the pixel and action-repeat wrappers
        low, high = physics.model.actuator_ctrlrange.T
        assert high.max() == pytest.approx(1.1) and low.max() == pytest.approx(-0.8)  # not ±1: the case that matters
        td = env.reset()
        for action, expected in ((1.0, high), (-1.0, low), (0.0, (low + high) / 2)):
            td["action"] = torch.full((12,), action)
            td = env.step(td)["next"]
            np.testing.assert_allclose(physics.data.ctrl, expected, atol=1e-6)
    finally:
        env.close()


def test_replay_buffer_matches_the_env_frame_stacks():
    """Stacks rebuilt from single frames equal what the DMC env's CatFrames gave, across resets."""
    from torchrl.envs.utils import check_env_specs

    from torchrl_least.drqv2 import make_dmc_env, setup_rendering

    setup_rendering()
    env = make_dmc_env("cartpole", "swingup", image_size=24, max_episode_steps=4, seed=0)
    check_env_specs(env)
    rollout = env.rollout(10, break_when_any_done=False)  # episodes of 4, 4 and 2 agent steps
    env.close()
    assert rollout["pixels"].shape == (10, 9, 24, 24) and rollout["pixels"].dtype == torch.uint8
    rb = FrameStackReplayBuffer(50, frame_stack=3, n_step=1, gamma=0.99)
    rb.extend(rollout[:5])
    rb.extend(rollout[5:])
    # n = 1: every transition in collection order, but the last one, whose next observation is only
    # stored with the next transition (or the episode's end).
    data = rb.transitions(rb.valid_rows())
    expected = rollout[:9]
    assert torch.equal(data["pixels"], expected["pixels"])
    assert torch.equal(data["next", "pixels"], expected["next", "pixels"])
    assert torch.equal(data["action"], expected["action"])
    assert torch.equal(data["next", "done"], expected["next", "done"])


# -- loss and value hook --------------------------------------------------------------------------
def _tiny_loss(image_size: int = 20, actions: int = 2) -> DrQv2Loss:
    encoder, actor, critic = make_drqv2_modules(9, actions, image_size=image_size, feature_dim=8, hidden_dim=16)
    return DrQv2Loss(encoder, actor, critic, gamma=0.99, stddev_clip=0.3)


def _pixel_batch(batch: int, image_size: int = 20, actions: int = 2) -> TensorDict:
    return TensorDict({
        "pixels": torch.randint(0, 256, (batch, 9, image_size, image_size), dtype=torch.uint8),
        "action": torch.rand(batch, actions) * 2 - 1,
        "steps_to_next_obs": torch.randint(1, 4, (batch, 1)),
        "next": {"pixels": torch.randint(0, 256, (batch, 9, image_size, image_size), dtype=torch.uint8),
                 "reward": torch.rand(batch, 1), "terminated": torch.rand(batch, 1) < 0.3},
    }, batch_size=[batch])


def test_loss_gradients_follow_drqv2():
    loss = _tiny_loss()
    SoftUpdate(loss, tau=0.01)
    batch = loss.encode(_pixel_batch(8))
    critic_loss, _ = loss.critic_loss(batch, stddev=0.5)
    critic_loss.backward()
    # The critic loss trains the encoder and the critic, never the actor.
    assert all(p.grad is not None for p in loss.encoder.parameters())
    assert all(p.grad is not None for p in loss.qvalue_network_params.values(True, True))
    assert all(p.grad is None for p in loss.actor_network_params.values(True, True))
    loss.zero_grad(set_to_none=True)
    loss.actor_loss(batch, stddev=0.5).backward()
    # The actor loss trains the actor only (detached encoding, detached critic parameters).
    assert all(p.grad is not None for p in loss.actor_network_params.values(True, True))
    assert all(p.grad is None for p in loss.encoder.parameters())
    assert all(p.grad is None for p in loss.qvalue_network_params.values(True, True))


def test_critic_target_is_the_n_step_target_with_target_critics():
    loss = _tiny_loss()
    SoftUpdate(loss, tau=0.01)
    with torch.no_grad():  # make the target critics differ from the online ones
        for target in loss.target_qvalue_network_params.values(True, True):
            target.add_(0.1)
    batch = loss.encode(_pixel_batch(6))
    torch.manual_seed(3)
    critic_loss, info = loss.critic_loss(batch, stddev=0.0)  # σ = 0: the target action is the actor's mean
    with torch.no_grad():
        mean = loss.actor_network(TensorDict(encoding=batch["next", "encoding"], batch_size=[6]))["action"]
        probe = TensorDict(encoding=batch["next", "encoding"], action=mean.clamp(-1 + 1e-6, 1 - 1e-6), batch_size=[6])
        with loss.target_qvalue_network_params.to_module(loss.qvalue_network):
            value = loss.qvalue_network(probe)["state_action_value"]
        discount = 0.99 ** batch["steps_to_next_obs"].float() * (~batch["next", "terminated"]).float()
        target = batch["next", "reward"] + discount * value
        twin = loss.qvalue_network(batch.select("encoding", "action"))["twin_state_action_value"]
    assert info["target_q"] == pytest.approx(target.mean().item(), rel=1e-5)
    assert critic_loss.item() == pytest.approx((twin - target).square().sum(-1).mean().item(), rel=1e-5)


def test_value_hook_gives_q_and_one_step_td_error_on_encodings():
    loss = _tiny_loss()
    SoftUpdate(loss, tau=0.01)
    with torch.no_grad():
        for target in loss.target_qvalue_network_params.values(True, True):
            target.mul_(0.9)
    hook = make_drqv2_value_hook(loss)
    transition = _pixel_batch(5)
    transition["action"] = transition["action"].double()  # LEAST sees the base env's dtype (DMC: float64)
    out = hook(transition.clone())
    with torch.no_grad():
        h = loss.encoder(transition.select("pixels"))["encoding"]
        h_next = loss.encoder(transition["next"].select("pixels"))["encoding"]
        q = loss.qvalue_network(TensorDict(encoding=h, action=transition["action"].float(), batch_size=[5]))
        mean = loss.actor_network(TensorDict(encoding=h_next, batch_size=[5]))["action"]
        with loss.target_qvalue_network_params.to_module(loss.qvalue_network):
            next_q = loss.qvalue_network(TensorDict(encoding=h_next, action=mean, batch_size=[5]))
        q_hat = q["twin_state_action_value"].amin(-1, keepdim=True)
        not_terminated = (~transition["next", "terminated"]).float()
        g = (transition["next", "reward"] + 0.99 * not_terminated * next_q["state_action_value"] - q_hat).abs()
    assert torch.allclose(out["least", "q"], q_hat, atol=1e-5)
    assert torch.allclose(out["least", "td_error"], g, atol=1e-5)
    assert "encoding" not in out.keys() and "encoding" not in out["next"].keys()


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_update_and_hook_on_cuda():
    device = torch.device("cuda")
    encoder, actor, critic = make_drqv2_modules(9, 2, image_size=20, feature_dim=8, hidden_dim=16, device=device)
    loss = DrQv2Loss(encoder, actor, critic)
    SoftUpdate(loss, tau=0.01)
    batch = _pixel_batch(8).to(device)
    losses = loss(batch, 0.5)
    (losses["loss_critic"] + losses["loss_actor"]).backward()
    assert all(p.grad is not None and p.grad.device.type == "cuda" for p in loss.encoder.parameters())
    transition = _pixel_batch(1)[0]  # an unbatched transition on the CPU, as the env gives it
    out = make_drqv2_value_hook(loss)(transition)
    assert out["least", "q"].device.type == "cpu" and out["least", "q"].shape == (1,)


# -- config ---------------------------------------------------------------------------------------
def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONFIG), version_base=None):
        cfg = compose(config_name="drq", overrides=overrides)
    return resolve_drq_config(cfg, overrides)


def test_task_presets_and_least_defaults(tmp_path):
    log = [f"logger.log_dir={tmp_path}"]
    walker = _compose(["env.name=walker-walk", *log])
    assert (walker.optim.batch_size, walker.replay_buffer.n_step, walker.env.camera_id) == (512, 1, 0)
    assert walker.env.max_episode_steps == 500  # DMC's 1000 env steps at action repeat 2
    assert (walker.least.start_frames, walker.least.init_episodes, walker.least.entropy_gamma) == (400_000, 250, 0.1)
    assert walker.least.early_step == 250 and walker.least.omega_scale == 0.5
    quadruped = _compose(["env.name=quadruped-run", *log])
    assert (quadruped.env.camera_id, quadruped.replay_buffer.size, quadruped.optim.lr) == (2, 100_000, 8e-5)
    assert (quadruped.optim.batch_size, quadruped.replay_buffer.n_step) == (256, 3)
    humanoid = _compose(["env.name=humanoid-walk", *log])
    assert (humanoid.network.feature_dim, humanoid.noise.stddev_duration) == (100, 2_000_000)
    finger = _compose(["env.name=finger-turn_hard", "optim.batch_size=32", "collector.total_frames=20000", *log])
    assert finger.optim.batch_size == 32 and finger.least.start_frames == 8000  # 0.4 of the budget
    with pytest.raises(ValueError, match="collector.frames_per_batch"):
        _compose(["collector.frames_per_batch=201", *log])
    with pytest.raises(ValueError, match="env.name"):
        _compose(["env.name=walker-fly", *log])
    with pytest.raises(ValueError, match="noise.sigma_max"):
        _compose(["noise.sigma_max=0.5", *log])
    with pytest.raises(ValueError, match="least.enabled must be true or false, got 'off'"):
        _compose(["least.enabled=off", *log])


def test_missing_gl_backend_fails_clearly():
    # glfw without a display: a backend that cannot render (an unknown MUJOCO_GL already fails at
    # `import torchrl`, which imports mujoco).
    code = "from torchrl_least.drqv2 import setup_rendering; setup_rendering()"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert "MuJoCo cannot render with MUJOCO_GL='glfw'" in result.stderr
    assert "osmesa" in result.stderr


# -- recipe ---------------------------------------------------------------------------------------
def _last(log_dir: Path, metric: str) -> float:
    path = next(log_dir.glob(f"*/scalars/{metric}.csv"))
    with open(path) as file:
        return float(list(csv.reader(file))[-1][1])


@pytest.mark.slow
def test_recipe_smoke_run_cuts_logs_checkpoints_and_resumes(tmp_path):
    """A few hundred frames on the CPU with LEAST forced on early; then a resume to more frames."""
    log_dir = tmp_path / "run"
    tiny = [
        "num_threads=1", "seed=1", "device=cpu", "env.name=walker-walk", "env.max_episode_steps=10",
        "collector.init_random_frames=60", "collector.frames_per_batch=20", "optim.batch_size=16",
        "optim.update_every=2", "replay_buffer.size=5000", "least.start_frames=60", "least.init_episodes=2",
        "logger.backend=csv", "logger.log_every=2", "logger.eval_every=200", "logger.eval_episodes=1",
        "checkpoint.every=100", f"logger.log_dir={log_dir}", f"hydra.run.dir={tmp_path / 'hydra'}",
    ]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}

    def run(*overrides: str) -> None:
        result = subprocess.run([sys.executable, str(RECIPE), *overrides], cwd=tmp_path, env=env,
                                capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stderr[-3000:]

    run(*tiny, "collector.total_frames=300")
    assert _last(log_dir, "least/num_cuts") >= 1  # LEAST cut at least one episode
    assert _last(log_dir, "least/active") == 1.0
    assert _last(log_dir, "eval/episode_length") == 10
    assert sorted(p.name for p in (log_dir / "checkpoints").iterdir())[-1] == "ckpt_0000000300.pt"
    saved = torch.load(log_dir / "checkpoints" / "ckpt_0000000300.pt", weights_only=False)
    assert saved["counters"]["updates"] == (150 - 30) // 2
    assert OmegaConf.load(log_dir / "config.yaml").least.start_frames == 60
    # train_episodes.csv: every finished episode (lengths in agent steps), its cuts those LEAST counted
    episodes = read_train_episodes(log_dir)
    assert episodes["cut"].sum() == _last(log_dir, "least/num_cuts")
    assert ((episodes["length"] >= 1) & (episodes["length"] <= 10)).all()
    assert (np.diff(episodes["frames"]) >= 0).all() and episodes["frames"][-1] <= 300
    assert not (episodes["cut"] & episodes["terminated"]).any()

    run(f"resume={log_dir}", "collector.total_frames=400", f"hydra.run.dir={tmp_path / 'hydra2'}")
    resumed = torch.load(log_dir / "checkpoints" / "ckpt_0000000400.pt", weights_only=False)
    assert resumed["counters"]["updates"] == (200 - 30) // 2
    assert resumed["state_dicts"]["least"]["_extra_state"]["frames_seen"] == 200  # agent steps, carried over
    assert math.isfinite(_last(log_dir, "train/loss_critic"))
    resumed_episodes = read_train_episodes(log_dir)  # the first run's rows, then the resumed run's
    assert resumed_episodes["cut"].sum() == _last(log_dir, "least/num_cuts")
    assert (np.diff(resumed_episodes["frames"]) >= 0).all() and resumed_episodes["frames"][-1] > 300
    first = len(episodes["frames"])
    assert all(np.array_equal(resumed_episodes[key][:first], episodes[key]) for key in ("frames", "length", "cut"))
    # the resumed run went on training: every critic weight matrix moved after the resume
    before, after = saved["state_dicts"]["loss_module"], resumed["state_dicts"]["loss_module"]
    critic_weights = [key for key, value in before.items() if key.startswith("qvalue_network_params.")
                      and key.endswith("weight") and value.dim() == 2]
    assert critic_weights
    assert all(not torch.equal(before[key], after[key]) for key in critic_weights)
