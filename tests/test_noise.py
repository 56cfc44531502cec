"""AdaptiveGaussianNoise: Eq. noise, clamping, exploration modes, schedules, state."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_least import LEAST_KEYS, AdaptiveGaussianNoise
from torchrl_least.functional import adaptive_sigma

SPEC = Bounded(-1.0, 1.0, shape=(3,))


def actions(batch=4096, stop_rate=None):
    td = TensorDict(action=torch.zeros(batch, 3), batch_size=[batch])
    if stop_rate is not None:
        td[LEAST_KEYS.stop_rate] = torch.full((batch, 1), stop_rate)
    return td


@pytest.mark.parametrize("stop_rate", [0.0, 0.5, 0.9])
def test_empirical_std_follows_eq_noise(stop_rate):
    torch.manual_seed(0)
    noise = AdaptiveGaussianNoise(SPEC, sigma_min=0.1, sigma_max=0.3)
    out = noise(actions(stop_rate=stop_rate))
    expected = adaptive_sigma(stop_rate, 0.1, 0.3).item()
    assert out["action"].std().item() == pytest.approx(expected, rel=0.05)
    assert out[LEAST_KEYS.sigma].eq(expected).all()


def test_per_env_sigma_and_absent_rate():
    noise = AdaptiveGaussianNoise(SPEC, sigma_min=0.1, sigma_max=0.3)
    td = actions(batch=2)
    td[LEAST_KEYS.stop_rate] = torch.tensor([[0.0], [1.0]])
    sigma = noise(td)[LEAST_KEYS.sigma].squeeze(-1)
    assert sigma[0].item() == pytest.approx(0.1) and sigma[1].item() == pytest.approx(0.298, abs=1e-3)
    assert noise(actions(batch=2))[LEAST_KEYS.sigma].eq(0.1).all()  # no key: σ = σ*


def test_actions_are_clamped_to_the_spec():
    noise = AdaptiveGaussianNoise(Bounded(-0.05, 0.05, shape=(3,)), sigma_min=0.5, sigma_max=1.0)
    out = noise(actions())
    assert out["action"].abs().max().item() <= 0.05 + 1e-7
    assert (out["action"].abs() == 0.05).any()


def test_no_noise_in_deterministic_mode():
    noise = AdaptiveGaussianNoise(SPEC, sigma_min=0.1, sigma_max=0.3)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = noise(actions(stop_rate=1.0))
    assert out["action"].eq(0).all()
    assert noise.frames.item() == 0


def test_sigma_min_schedule_of_frames_and_state_dict():
    def schedule(frames):
        return max(1.0 - 0.9 * frames / 100, 0.1)  # DrQ-v2's linear(1.0, 0.1, 100)

    noise = AdaptiveGaussianNoise(SPEC, sigma_min=schedule, sigma_max=1.0)
    assert noise.current_sigma_min() == pytest.approx(1.0)
    for _ in range(5):
        noise(actions(batch=10))
    assert noise.frames.item() == 50
    assert noise.current_sigma_min() == pytest.approx(0.55)
    restored = AdaptiveGaussianNoise(SPEC, sigma_min=schedule, sigma_max=1.0)
    restored.load_state_dict(noise.state_dict())
    assert restored.current_sigma_min() == pytest.approx(0.55)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(sigma_min=0.4, sigma_max=0.3), "sigma_max must be >= sigma_min"),
        (dict(sigma_max=0.0), "sigma_max"),
        (dict(sigma_min=-0.1), "sigma_min"),
        (dict(temperature=0.0), "temperature"),
        (dict(offset=float("nan")), "offset"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AdaptiveGaussianNoise(SPEC, **kwargs)


def test_unbounded_spec_is_rejected():
    from torchrl.data import Unbounded

    with pytest.raises(ValueError, match="Bounded"):
        AdaptiveGaussianNoise(Unbounded(shape=(3,)))


def test_no_extra_noise_for_sac_before_any_early_cut():
    """SAC / REDQ (σ* = 0): at β = 0, as at every step before LEAST is active, the action is untouched.

    The paper's sigmoid alone gives σ̄/(1 + e⁵) = 0.0013 at β = 0; a LEAST run would then part
    from vanilla SAC at its first action.
    """
    noise = AdaptiveGaussianNoise(SPEC, sigma_min=0.0, sigma_max=0.2)
    td = actions(batch=64, stop_rate=0.0)
    td["action"] = torch.rand(64, 3) * 2 - 1
    before = td["action"].clone()
    out = noise(td)
    assert out[LEAST_KEYS.sigma].eq(0.0).all()
    assert torch.equal(out["action"], before)
    assert adaptive_sigma(torch.tensor([0.0, 0.02]), 0.0, 0.2).tolist()[0] == 0.0
    assert adaptive_sigma(0.02, 0.0, 0.2).item() > 0  # one early cut in the window: the sigmoid acts
    # TD3 (σ* = 0.1) is unchanged: the sigmoid's floor was below σ* anyway
    assert adaptive_sigma(0.0, 0.1, 0.3).item() == pytest.approx(0.1)
