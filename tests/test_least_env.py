"""LEAST inside real TorchRL envs: specs, cuts as truncations, partial resets, errors."""

from __future__ import annotations

import math

import pytest
import torch
from factories import ScriptedValues, make_td3_loss
from tensordict import TensorDict
from torchrl.envs import Compose, DoubleToFloat, GymEnv, ParallelEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_least import LEAST, LEAST_KEYS, LEASTValueHook

CHEETAH = "HalfCheetah-v5"


def cheetah():
    return GymEnv(CHEETAH)


def test_check_env_specs_halfcheetah_with_value_hook():
    base = cheetah()
    hook = LEASTValueHook.from_loss(make_td3_loss(17, 6, base.action_spec))
    env = TransformedEnv(base, Compose(DoubleToFloat(), StepCounter(1000), LEAST(hook, max_episode_steps=1000)))
    check_env_specs(env, seed=0)
    rollout = env.rollout(4)
    for key in (LEAST_KEYS.q, LEAST_KEYS.td_error, LEAST_KEYS.threshold, LEAST_KEYS.stopped, LEAST_KEYS.stop_rate):
        assert rollout["next", key].shape == (4, 1)
    assert torch.isfinite(rollout["next", LEAST_KEYS.q]).all()
    assert (rollout["next", LEAST_KEYS.td_error] >= 0).all()
    assert torch.isnan(rollout["next", LEAST_KEYS.threshold]).all()  # not active yet


def test_a_step_with_a_hook_leaves_the_previous_outputs_alone():
    """The hook writes into a fresh "least" entry: the root's (the last step's outputs) is not touched."""
    hook = LEASTValueHook.from_loss(make_td3_loss(17, 6, cheetah().action_spec))
    least = LEAST(hook, max_episode_steps=1000)
    least._reset(None, TensorDict(step_count=torch.zeros(1, 1, dtype=torch.long), batch_size=[1]))
    previous = TensorDict(q=torch.full((1, 1), 3.0), td_error=torch.ones(1, 1), batch_size=[1])
    root = TensorDict(observation=torch.randn(1, 17), action=torch.zeros(1, 6), least=previous.clone(), batch_size=[1])
    next_td = TensorDict(
        observation=torch.randn(1, 17), reward=torch.ones(1, 1), step_count=torch.ones(1, 1, dtype=torch.long),
        terminated=torch.zeros(1, 1, dtype=torch.bool), truncated=torch.zeros(1, 1, dtype=torch.bool),
        done=torch.zeros(1, 1, dtype=torch.bool), batch_size=[1],
    )
    out = least._step(root, next_td)
    assert out["least"] is not root["least"]
    assert root["least"].keys() == previous.keys()
    for key in previous.keys():
        assert torch.equal(root["least", key], previous[key]), key
    assert set(out["least"].keys()) >= {"q", "td_error", "threshold", "stopped", "stop_rate"}
    assert not torch.equal(out["least", "q"], previous["q"])  # this step's own Q̂


def test_shadow_view_on_a_second_env_passes_check_env_specs_and_judge_agrees_with_its_steps():
    torch.manual_seed(0)
    train_base, eval_base = cheetah(), cheetah()
    hook = LEASTValueHook.from_loss(make_td3_loss(17, 6, train_base.action_spec))
    least = LEAST(hook, max_episode_steps=20, init_episodes=2, entropy_gamma=None)
    train = TransformedEnv(train_base, Compose(DoubleToFloat(), StepCounter(20), least))
    train.set_seed(0)
    train.rollout(100, break_when_any_done=False)
    assert least.active and least.reflection_set.num_stored >= 2
    stored = least.reflection_set.history.clone()
    view = least.shadow_view()
    watched = TransformedEnv(eval_base, Compose(DoubleToFloat(), StepCounter(20), view))
    check_env_specs(watched, seed=0)
    assert LEAST_KEYS.would_stop in watched.observation_spec.keys(True)
    assert LEAST_KEYS.would_stop not in train.observation_spec.keys(True)
    rollout = watched.rollout(60, break_when_any_done=False)
    would_stop = rollout["next", LEAST_KEYS.would_stop]
    assert would_stop.shape == (60, 1) and not rollout["next", LEAST_KEYS.stopped].any()
    assert rollout["next", "step_count"].max() == 20  # episodes run to the time limit, never cut
    assert torch.equal(view.judge(rollout), would_stop)
    assert 0 < would_stop.sum() < 60  # both decisions occur
    torch.testing.assert_close(least.reflection_set.history, stored, rtol=0, atol=0, equal_nan=True)


@pytest.mark.parametrize("batched_env", [SerialEnv, ParallelEnv])
def test_check_env_specs_batched(batched_env):
    base = batched_env(2, cheetah)
    try:
        hook = LEASTValueHook.from_loss(make_td3_loss(17, 6, base.action_spec[0]))
        env = TransformedEnv(base, Compose(DoubleToFloat(), StepCounter(1000), LEAST(hook, max_episode_steps=1000)))
        check_env_specs(env, seed=0)
        assert env.rollout(3)["next", LEAST_KEYS.q].shape == (2, 3, 1)
    finally:
        base.close()


def scripted_env(num_envs: int, q_stream: torch.Tensor, max_steps: int = 10, **least_kwargs):
    base = SerialEnv(num_envs, cheetah) if num_envs > 1 else cheetah()
    least = LEAST(None, max_episode_steps=max_steps, **least_kwargs)
    transforms = Compose(
        DoubleToFloat(), StepCounter(max_steps), ScriptedValues(q_stream, torch.ones_like(q_stream)), least
    )
    return TransformedEnv(base, transforms), least


def test_partial_reset_one_env_cut_the_other_goes_on():
    steps = 40
    q_stream = torch.ones(steps, 2)
    q_stream[25, 0] = -100.0  # env 0 falls into a "dead end" at its 6th step of episode 3
    env, least = scripted_env(2, q_stream, max_steps=10, init_episodes=1, max_episodes=4, entropy_gamma=None)
    env.set_seed(0)
    rollout = env.rollout(steps, break_when_any_done=False)
    stopped = rollout["next", LEAST_KEYS.stopped].squeeze(-1)
    assert stopped[0].tolist() == [t == 25 for t in range(steps)]
    assert not stopped[1].any()
    # a cut is a truncation, never a termination
    assert rollout["next", "truncated"][0, 25].item() and rollout["next", "done"][0, 25].item()
    assert not rollout["next", "terminated"].any()
    # per-env step counters: env 0 restarts after the cut, env 1 keeps its 10-step rhythm
    counts = rollout["next", "step_count"].squeeze(-1)
    assert counts[1].tolist() == [t % 10 + 1 for t in range(steps)]
    assert counts[0, 20:30].tolist() == [1, 2, 3, 4, 5, 6, 1, 2, 3, 4]
    assert least.num_cuts == 1 and least.frames_to_time_limit == 10 - 6
    assert least.stop_step_counts[5] == 1 and least.stop_step_counts.sum() == 1
    # the reflection set saw both full episodes and the cut one
    assert least.episodes_seen == 4 + 3 + 1
    env.close()


def test_cut_transition_still_bootstraps_in_td3_value_estimator():
    steps = 12
    q_stream = torch.ones(steps, 1)
    q_stream[11] = -100.0
    env, least = scripted_env(1, q_stream, max_steps=10, init_episodes=1, max_episodes=4, entropy_gamma=None)
    rollout = env.rollout(steps, break_when_any_done=False)
    cut = rollout[11]
    assert cut["next", LEAST_KEYS.stopped].item() and not cut["next", "terminated"].item()

    loss = make_td3_loss(17, 6, env.action_spec)
    gamma, next_value = 0.99, 5.0
    batch = torch.stack([cut.clone(), cut.clone()])
    batch["next", "terminated"][1] = True  # the same transition, but a real termination
    batch["next", "done"][1] = True
    batch["next", "state_action_value"] = torch.full((2, 1), next_value)
    target = loss.value_estimator.value_estimate(batch).squeeze(-1)
    reward = batch["next", "reward"].squeeze(-1)
    torch.testing.assert_close(target[0], reward[0] + gamma * next_value)  # cut: bootstraps
    torch.testing.assert_close(target[1], reward[1])  # terminated: does not


def test_missing_step_counter_is_a_clear_error():
    env = TransformedEnv(cheetah(), Compose(DoubleToFloat(), LEAST(None, max_episode_steps=10)))
    with pytest.raises(ValueError, match="StepCounter"):
        env.observation_spec  # noqa: B018 - computing the spec runs the check
    with pytest.raises(ValueError, match="StepCounter"):
        env.reset()


def test_episode_longer_than_max_episode_steps_is_a_clear_error():
    q_stream = torch.ones(30, 1)
    base = cheetah()
    env = TransformedEnv(base, Compose(DoubleToFloat(), StepCounter(20), ScriptedValues(q_stream, q_stream),
                                       LEAST(None, max_episode_steps=10)))
    with pytest.raises(ValueError, match="max_episode_steps=10"):
        env.rollout(15)


def test_missing_values_without_hook_is_a_clear_error():
    env = TransformedEnv(cheetah(), Compose(DoubleToFloat(), StepCounter(10), LEAST(None, max_episode_steps=10)))
    with pytest.raises(KeyError, match="value_hook"):
        env.rollout(2)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(init_episodes=10, max_episodes=5), "init_episodes must be <= max_episodes"),
        (dict(omega_scale=0.0), "omega_scale"),
        (dict(omega_scale=-1.0), "omega_scale"),
        (dict(statistic="mode"), "statistic"),
        (dict(start_frames=-1), "start_frames"),
        (dict(entropy_gamma=-0.1), "entropy_gamma"),
        (dict(entropy_every=0), "entropy_every"),
        (dict(noise_window=0), "noise_window"),
        (dict(early_step=0), "early_step"),
        (dict(max_episode_steps=0), "max_episode_steps"),
        (dict(entropy_bins=1), "entropy_bins"),
        (dict(clip="median_fraction"), "clip must be one of"),
        (dict(clip=True), "clip must be one of"),
        (dict(omega_band=(0.0, 0.75)), r"omega_band must lie in \(0, inf\)"),
        (dict(omega_band=(0.25, float("inf"))), r"omega_band must lie in \(0, inf\)"),
        (dict(omega_band=(0.75, 0.25)), "omega_band must have low <= high"),
        (dict(omega_band=0.5), "omega_band must be a \\(low, high\\) pair"),
        (dict(shadow="yes"), "shadow must be a bool"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, match):
    kwargs = {"max_episode_steps": 10, **kwargs}
    with pytest.raises(ValueError, match=match):
        LEAST(None, **kwargs)


def test_value_hook_without_least_keys_is_rejected():
    from tensordict.nn import TensorDictModule

    module = TensorDictModule(torch.nn.Identity(), ["observation"], ["other"])
    with pytest.raises(ValueError, match="value_hook must write"):
        LEAST(module, max_episode_steps=10)


def test_forward_outside_env_is_refused():
    with pytest.raises(RuntimeError, match="TransformedEnv"):
        LEAST(None, max_episode_steps=10)(TensorDict({}, []))


def test_stop_rate_is_written_at_reset_and_read_by_policy():
    q_stream = torch.ones(29, 1)
    # episode 1 fills the set (t 0-9); episodes 2-4 are cut at their 3rd step; episode 5 runs in full
    # (each 10× lower than the last: with one active episode, the last cut sets the bar, and the band
    # puts τ at 1.33 to 4 times a negative ε)
    q_stream[[12, 15, 18], 0] = torch.tensor([-100.0, -1000.0, -10000.0])
    env, least = scripted_env(1, q_stream, max_steps=10, init_episodes=1, max_episodes=4, entropy_gamma=None,
                              noise_window=4, early_step=5)
    rollout = env.rollout(29, break_when_any_done=False)
    rate = rollout["next", LEAST_KEYS.stop_rate].squeeze(-1)
    assert rate[:12].eq(0).all() and rate[12].item() == pytest.approx(1 / 2)
    assert least.episodes_seen == 5
    assert least.stop_rate == pytest.approx(3 / 4)
    reset_td = env.reset()
    assert reset_td[LEAST_KEYS.stop_rate].item() == pytest.approx(3 / 4)
    assert math.isnan(reset_td[LEAST_KEYS.q].item())


def test_a_nested_transformed_env_runs_a_deep_clone_whose_state_is_its_own():
    """TorchRL clones the inner transforms of a TransformedEnv built on a TransformedEnv.

    The live LEAST is the one in ``env.transform``; it must be a whole copy (its buffers the ones
    its rule writes), and the user's handle stays as it was.
    """
    from torchrl.envs import RewardSum

    least = LEAST(None, max_episode_steps=10, init_episodes=2)
    q_stream = torch.linspace(1.0, 2.0, 40).reshape(40, 1)
    inner = TransformedEnv(GymEnv("Pendulum-v1"), Compose(StepCounter(10), ScriptedValues(q_stream, torch.ones(40, 1)),
                                                         least))
    env = TransformedEnv(inner, RewardSum())
    live = next(t for t in env.transform if isinstance(t, LEAST))
    assert live is not least and live.rule is not least.rule
    env.set_seed(0)
    env.rollout(35, break_when_any_done=False)
    assert live.frames_seen == 35 and least.frames_seen == 0 and least.episodes_seen == 0
    state = live.state_dict()
    for name in ("episode_traces", "episode_return_sums", "early_cut_window", "stop_step_counts"):
        assert state[name].data_ptr() == getattr(live.rule, name).data_ptr(), name
    assert state["reflection_set.history"].data_ptr() == live.rule.reflection_set.history.data_ptr()
    assert torch.isfinite(state["reflection_set.history"]).any()
