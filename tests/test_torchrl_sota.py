"""LEAST in the shape of TorchRL's own SOTA SAC script, with the README's two lines.

TorchRL's ``sota-implementations/sac`` builds a ``ParallelEnv``, wraps it in a ``TransformedEnv``
(``InitTracker``, ``StepCounter``, ``DoubleToFloat``, ``RewardSum``), builds a ``ProbabilisticActor``
and ``SACLoss``, and collects with a ``Collector``. The README promises that LEAST drops into such a
script with two lines: ``append_transform(LEAST(...))`` on the built env, and the noise module after
the actor. This test builds that script's objects the same way (our code, not TorchRL's) and checks
that the collector's batches carry LEAST's keys and that LEAST, living in the main process above
the workers, becomes active and cuts.
"""

from __future__ import annotations

import pytest
import torch
from factories import make_critic, make_sac_actor
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    EnvCreator,
    GymEnv,
    InitTracker,
    ParallelEnv,
    RewardSum,
    StepCounter,
    TransformedEnv,
)
from torchrl.objectives import SACLoss

from torchrl_least import LEAST, LEAST_KEYS, AdaptiveGaussianNoise, LEASTValueHook

MAX_STEPS = 40


def hopper():
    return GymEnv("Hopper-v5")


@pytest.mark.slow
def test_the_readme_two_lines_in_torchrl_sota_sac_shape_on_a_parallel_env():
    torch.manual_seed(0)
    parallel = ParallelEnv(2, EnvCreator(hopper), serial_for_single=True)
    parallel.set_seed(0)
    train_env = TransformedEnv(parallel, Compose(InitTracker(), StepCounter(MAX_STEPS), DoubleToFloat(), RewardSum()))
    try:
        action_spec = train_env.action_spec_unbatched
        actor = make_sac_actor(11, 3, action_spec)
        loss_module = SACLoss(actor, make_critic(11, 3), num_qvalue_nets=2, delay_qvalue=True)
        loss_module.make_value_estimator(gamma=0.99)

        # The README's two lines.
        train_env.append_transform(LEAST(LEASTValueHook.from_loss(loss_module), max_episode_steps=MAX_STEPS,
                                         start_frames=400, init_episodes=4))
        policy = TensorDictSequential(actor, AdaptiveGaussianNoise(action_spec, sigma_min=0.0, sigma_max=0.2))

        collector = Collector(train_env, policy, frames_per_batch=200, total_frames=2_000, init_random_frames=200)
        collector.set_seed(0)
        least = train_env.transform[-1]
        cuts_in_batches = 0
        for batch in collector:
            assert batch.batch_size == (2, 100)
            for key in (LEAST_KEYS.q, LEAST_KEYS.stopped, LEAST_KEYS.stop_rate, LEAST_KEYS.threshold):
                assert ("next", *key) in batch.keys(True), key
            stopped = batch["next", *LEAST_KEYS.stopped]
            cuts_in_batches += int(stopped.sum())
            # A cut ends the episode as a truncation, so the collector starts the next one.
            assert batch["next", "truncated"][stopped].all() and not batch["next", "terminated"][stopped].any()
        collector.shutdown()
        assert least.active
        assert least.num_cuts > 0 and cuts_in_batches == least.num_cuts
    finally:
        if not train_env.is_closed:
            train_env.close()
