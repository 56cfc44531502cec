"""The envs' runtime state saved in checkpoints (torchrl_least.training.env_state)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv, TransformedEnv

from torchrl_least.training.builders import make_base_env
from torchrl_least.training.env_state import RuntimeState, capturable_gym_envs, get_gym_state, set_gym_state


def _steps(gym_env, actions):
    return [gym_env.step(action) for action in actions]


def _flat(obs) -> np.ndarray:
    """A gymnasium observation (an array, or a dict of arrays: the maze's) as one array."""
    return np.concatenate([np.ravel(obs[key]) for key in sorted(obs)]) if isinstance(obs, dict) else obs


@pytest.mark.parametrize(("name", "steps"), [("Hopper-v5", 1000), ("pointmaze-small", 50)])
def test_a_restored_env_steps_and_resets_as_the_original(name, steps):
    env = make_base_env(name, steps)
    gym_env = capturable_gym_envs(env)[0]
    gym_env.reset(seed=11)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(40, *gym_env.action_space.shape)).astype(np.float32)
    _steps(gym_env, actions[:10])
    saved = get_gym_state(gym_env)
    first = _steps(gym_env, actions[10:30])
    first_reset = gym_env.reset()[0]

    # Another env of the task, elsewhere in its own episode: restored, it continues the first.
    other = capturable_gym_envs(make_base_env(name, steps))[0]
    other.reset(seed=99)
    _steps(other, actions[:3])
    set_gym_state(other, saved)
    second = _steps(other, actions[10:30])
    for (obs_a, reward_a, term_a, trunc_a, _), (obs_b, reward_b, term_b, trunc_b, _) in zip(first, second, strict=True):
        np.testing.assert_array_equal(_flat(obs_a), _flat(obs_b))
        assert (reward_a, term_a, trunc_a) == (reward_b, term_b, trunc_b)
    np.testing.assert_array_equal(_flat(first_reset), _flat(other.reset()[0]))  # the next reset draws the same start


def test_runtime_state_reaches_serial_envs_but_not_other_processes_or_dm_control():
    serial = TransformedEnv(SerialEnv(2, lambda: make_base_env("Hopper-v5", 50)))
    serial.reset()
    assert len(capturable_gym_envs(serial)) == 2
    serial.close()
    dmc = make_base_env("cartpole", 50, library="dm_control", task="balance")
    assert capturable_gym_envs(dmc) is None
    parallel = TransformedEnv(ParallelEnv(1, functools.partial(make_base_env, "Hopper-v5", 50)))
    assert capturable_gym_envs(parallel) is None
    runtime = RuntimeState(collector=None, train_env=dmc)
    assert not runtime.capturable and runtime.state_dict() is None
    assert runtime.load_state_dict(None) is False  # a resume then starts new episodes (and logs it)


def test_a_state_from_another_task_is_refused():
    hopper = capturable_gym_envs(make_base_env("Hopper-v5", 50))[0]
    hopper.reset(seed=0)
    maze = capturable_gym_envs(make_base_env("pointmaze-small", 50))[0]
    maze.reset(seed=0)
    with pytest.raises(ValueError, match="resume"):
        set_gym_state(maze, get_gym_state(hopper))


def test_runtime_state_saves_the_meters_windows():
    from tensordict import TensorDict

    from torchrl_least.training import LossMeter

    meter = LossMeter()
    meter.add(TensorDict({"loss_qvalue": torch.tensor(2.0)}))
    restored = LossMeter()
    restored.load_state_dict(meter.state_dict())
    restored.add(TensorDict({"loss_qvalue": torch.tensor(4.0)}))
    assert restored.compute() == {"train/loss_qvalue": 3.0}
