"""``make_*`` builders shared by the TD3, SAC and REDQ recipes (TorchRL SOTA-recipe style).

Each builder takes the resolved config (see :func:`~torchrl_least.training.resolve_config`) and
returns one TorchRL object. Algorithm-specific pieces (TD3's deterministic actor, the losses, the
update step) stay in the recipes.
"""

from __future__ import annotations

import functools
import logging
import random

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict import NestedKey
from tensordict.nn import InteractionType, NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorSpec
from torchrl.envs import (
    CatTensors,
    Compose,
    DoubleToFloat,
    EnvBase,
    EnvCreator,
    GymEnv,
    InitTracker,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import LossModule

from torchrl_least import LEAST, AdaptiveGaussianNoise, LEASTValueHook
from torchrl_least.training.presets import task_preset

__all__ = [
    "ACTIVATIONS",
    "OBSERVATION_KEY",
    "env_seed",
    "make_base_env",
    "make_collector",
    "make_critic",
    "make_env",
    "make_eval_env",
    "make_least",
    "make_noise",
    "make_replay_buffer",
    "replay_keys",
    "make_tanh_normal_actor",
    "seed_everything",
    "set_num_threads",
]

log = logging.getLogger("torchrl_least.training")

EVAL_SEED_TAG = 0x5EED_E7A1
"""Mixed into the evaluation env's seed, which must differ from every training env's."""

OBSERVATION_KEY = "observation"
"""The flat float32 policy input of every task (MuJoCo's and the mazes')."""

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "leaky_relu": nn.LeakyReLU, "elu": nn.ELU}
"""``network.activation`` choices."""

# -- seeding ------------------------------------------------------------------------------------
def set_num_threads(num_threads: int | None) -> None:
    """Caps torch's intra-op CPU threads (``num_threads``); ``None`` keeps torch's default (one per core).

    The state recipes default to one thread: with more, the update's threads wait for each
    other after every parallel op, so one core held by another process slows the whole run
    (``benchmarks/threads.py`` measures it), and two runs side by side go faster with one thread
    each than with oversubscribed cores (``benchmarks/throughput.py --multirun``).
    """
    if num_threads is not None:
        torch.set_num_threads(int(num_threads))


def seed_everything(seed: int) -> None:
    """Seeds torch (CPU and CUDA), NumPy and Python's ``random`` from ``seed``."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def env_seed(seed: int, frames: int) -> int:
    """The seed of the training env after ``frames`` frames.

    A fresh run seeds with ``seed``; a resumed one with a seed derived from ``(seed, frames)``, so
    it does not replay the episodes the run started with.
    """
    if frames == 0:
        return seed
    return int(np.random.SeedSequence([seed, frames]).generate_state(1)[0] >> 1)


# -- environments -------------------------------------------------------------------------------
def make_base_env(
    env_name: str,
    max_episode_steps: int,
    maze_reward_type: str = "l2",
    maze_continuing_task: bool = False,
    library: str = "gymnasium",
    task: str | None = None,
) -> EnvBase:
    """One unbatched env of a task with one float32 ``observation`` vector and a ``StepCounter`` time limit.

    A module-level function of plain arguments, so ``ParallelEnv`` can pickle it. Observations
    that come as several entries (dm_control's, a gymnasium ``Dict`` space) are concatenated
    into ``observation``, in sorted key order.

    Args:
        env_name: a key of :data:`~torchrl_least.training.ENV_PRESETS`, any gymnasium id, or a
            dm_control domain (``library="dm_control"``).
        max_episode_steps: ``L``: the ``StepCounter`` truncates there.
        maze_reward_type, maze_continuing_task: the mazes' ``reward_type`` and
            ``continuing_task`` (see :func:`~torchrl_least.envs.make_dead_end_pointmaze`).
        library: ``"gymnasium"`` or ``"dm_control"``.
        task: the dm_control task of ``env_name``.
    """
    preset = task_preset(library, env_name, task)
    if preset.kind == "pointmaze":
        from torchrl_least.envs import make_dead_end_pointmaze

        return make_dead_end_pointmaze(
            preset.env_id,
            max_episode_steps=max_episode_steps,
            reward_type=maze_reward_type,
            continuing_task=maze_continuing_task,
        )
    if preset.kind == "dm_control":
        from torchrl.envs import DMControlEnv

        base = DMControlEnv(preset.env_id, preset.task)
    else:
        base = GymEnv(preset.env_id)
    transforms = [DoubleToFloat()]
    observation_keys = sorted(base.observation_spec.keys(True, True), key=str)
    if observation_keys != [OBSERVATION_KEY]:
        transforms.append(CatTensors(in_keys=observation_keys, out_key=OBSERVATION_KEY, del_keys=True))
    return TransformedEnv(base, Compose(*transforms, StepCounter(max_episode_steps)))


def make_env(cfg: DictConfig, num_envs: int = 1, backend: str = "serial") -> TransformedEnv:
    """The task of ``cfg.env``, ``num_envs`` copies batched, with episode bookkeeping transforms.

    Training and evaluation envs are both built here, from scratch: the eval env never clones
    the training env's transforms, so it can never carry LEAST (which the recipe appends to the
    training env alone).

    Args:
        cfg: the resolved config.
        num_envs: copies stepped together (a ``SerialEnv`` / ``ParallelEnv`` when > 1).
        backend: ``"serial"`` (one process) or ``"parallel"`` (one process per env).
    """
    create = functools.partial(
        make_base_env,
        cfg.env.name,
        cfg.env.max_episode_steps,
        maze_reward_type=cfg.env.maze_reward_type,
        maze_continuing_task=cfg.env.maze_continuing_task,
        library=cfg.env.get("library", "gymnasium"),
        task=cfg.env.get("task"),
    )
    if num_envs == 1:
        env = create()  # already a TransformedEnv: extend its transforms rather than nest it
    elif backend == "parallel":
        env = TransformedEnv(ParallelEnv(num_envs, EnvCreator(create)))
    else:
        env = TransformedEnv(SerialEnv(num_envs, create))
    env.append_transform(InitTracker())
    # RewardSum gives the return of every finished episode, cut or not, in ("next", "episode_reward").
    env.append_transform(RewardSum())
    return env


def make_eval_env(cfg: DictConfig) -> TransformedEnv:
    """The evaluation env: one copy of the task built from scratch (never LEAST), seeded apart.

    Its seed is derived from ``cfg.seed`` so that it never repeats a training env's episodes.
    """
    env = make_env(cfg)
    env.set_seed(int(np.random.SeedSequence([cfg.seed, EVAL_SEED_TAG]).generate_state(1)[0] >> 1))
    return env


# -- networks -----------------------------------------------------------------------------------
def _mlp(cfg: DictConfig, in_features: int, out_features: int, device: torch.device, **kwargs) -> MLP:
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(cfg.network.hidden_sizes),
        activation_class=ACTIVATIONS[cfg.network.activation],
        device=device,
        **kwargs,
    )


def make_critic(
    cfg: DictConfig, obs_dim: int, action_dim: int, device: torch.device, dropout: float = 0.0,
    layer_norm: bool = False,
) -> ValueOperator:
    """Q(s, a): an MLP on ``[action, observation]``; DroQ adds dropout and layer norm per layer.

    TorchRL's MLP orders each hidden layer Linear → Dropout → LayerNorm → activation, the
    order of the DroQ paper. The losses stack ``num_qvalue_nets`` copies of it and vmap them.
    """
    kwargs = {}
    if dropout > 0:
        kwargs["dropout"] = dropout
    if layer_norm:
        kwargs["norm_class"] = nn.LayerNorm
        kwargs["norm_kwargs"] = [{"normalized_shape": width} for width in cfg.network.hidden_sizes]
    net = _mlp(cfg, obs_dim + action_dim, 1, device, **kwargs)
    return ValueOperator(net, in_keys=["action", OBSERVATION_KEY])


def make_tanh_normal_actor(cfg: DictConfig, obs_dim: int, action_spec: TensorSpec, device: torch.device):
    """SAC's (and REDQ's) stochastic actor, as in TorchRL's SOTA SAC recipe.

    A TanhNormal over the action box; its deterministic mode (used for evaluation and by
    LEAST's value hook) is the squashed mean.
    """
    action_dim = action_spec.shape[-1]
    net = nn.Sequential(
        _mlp(cfg, obs_dim, 2 * action_dim, device),
        NormalParamExtractor(
            scale_mapping=f"biased_softplus_{cfg.network.default_policy_scale}", scale_lb=cfg.network.scale_lb
        ),
    )
    module = TensorDictModule(net, in_keys=[OBSERVATION_KEY], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high, "tanh_loc": False},
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=False,
    )


# -- LEAST --------------------------------------------------------------------------------------
def make_least(cfg: DictConfig, loss_module: LossModule) -> LEAST | None:
    """The LEAST transform for the training env, fed by ``loss_module``'s live critics; ``None`` when off.

    Args:
        cfg: the resolved config; ``cfg.least`` holds the transform's arguments.
        loss_module: the algorithm's TorchRL loss (TD3Loss, SACLoss or REDQLoss), with its value
            estimator already made (the hook reads γ from it).
    """
    least_cfg = cfg.least
    if not least_cfg.enabled:
        return None
    hook = LEASTValueHook.from_loss(loss_module, reduction=least_cfg.q_reduction)
    return LEAST(
        hook,
        max_episode_steps=cfg.env.max_episode_steps,
        start_frames=least_cfg.start_frames,
        init_episodes=least_cfg.init_episodes,
        max_episodes=least_cfg.max_episodes,
        omega_scale=least_cfg.omega_scale,
        statistic=least_cfg.statistic,
        use_td_weight=least_cfg.use_td_weight,
        clip=least_cfg.clip,
        omega_band=tuple(least_cfg.omega_band),
        entropy_gamma=least_cfg.entropy_gamma,
        entropy_every=least_cfg.entropy_every,
        resize_step=least_cfg.resize_step,
        entropy_baseline=least_cfg.entropy_baseline,
        entropy_bins=least_cfg.entropy_bins,
        noise_window=least_cfg.noise_window,
        early_step=least_cfg.early_step,
        # noise only: decide in shadow, never cut, and let the would-cuts drive β (docs/design.md §5)
        shadow=least_cfg.noise_only,
        shadow_drives_noise=least_cfg.noise_only,
    )


def make_noise(cfg: DictConfig, action_spec: TensorSpec, device: torch.device) -> AdaptiveGaussianNoise:
    """The exploration noise: σ* alone without LEAST, Eq. noise's schedule in β with it.

    Without LEAST no ``("least", "stop_rate")`` reaches the policy, so σ = σ* = ``noise.sigma_min``:
    TD3's N(0, 0.1²), and for SAC / REDQ σ* = 0 (adds exactly zero: the vanilla algorithm, with the
    same random-number stream as a LEAST run).
    """
    return AdaptiveGaussianNoise(
        action_spec,
        sigma_min=cfg.noise.sigma_min,
        sigma_max=cfg.noise.sigma_max,
        temperature=cfg.noise.temperature,
        offset=cfg.noise.offset,
    ).to(device)


# -- data ---------------------------------------------------------------------------------------
def make_collector(cfg: DictConfig, env: EnvBase, policy, frames_done: int = 0) -> Collector:
    """The synchronous collector for the frames still to collect after ``frames_done``.

    A resumed run gets the remaining budget and the remaining random warm-up. The env is
    stepped on the CPU, the policy runs on ``cfg.device`` and batches are stored where the
    replay buffer lives.
    """
    device = torch.device(cfg.device)
    init_random_frames = max(cfg.collector.init_random_frames - frames_done, 0)
    # Seed before the collector exists: it resets the env when it is built, and a seed set after
    # that reset leaves the run's first observation unseeded (a different first transition, and
    # so a different run, every time).
    env.set_seed(env_seed(cfg.seed, frames_done))
    collector = Collector(
        env,
        policy,
        frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=cfg.collector.total_frames - frames_done,
        init_random_frames=init_random_frames,
        policy_device=device,
        env_device=torch.device("cpu"),
        storing_device=torch.device(cfg.replay_buffer.device or cfg.device),
        reset_at_each_iter=False,
    )
    return collector


def replay_keys(loss_module: LossModule) -> tuple[NestedKey, ...]:
    """The batch entries the replay buffer stores: the ones the loss reads (its ``in_keys``).

    Everything else a batch carries (episode returns and step counts, the collector's trajectory
    ids, LEAST's per-step diagnostics) is read from the batch itself, never from the replay.
    Storing it would cost memory and one gather per entry at every sample: 17 entries instead of
    TD3's 6 made a sample about twice as slow. The sampled indices, and so training, are the same.
    A loss may list an entry it can do without (REDQLoss lists the actor's log-probability, which
    our actors do not write): select with ``strict=False``, and a key the loss truly needs fails
    at its first update.
    """
    keys = tuple(dict.fromkeys(loss_module.in_keys))  # ordered, without repeats
    if not keys:
        raise ValueError(f"{type(loss_module).__name__} reads no in_keys: nothing to store in the replay buffer")
    return keys


def make_replay_buffer(cfg: DictConfig) -> ReplayBuffer:
    """A uniform replay buffer, preallocated at the first write (``LazyTensorStorage``).

    Prioritized replay is not offered: torchrl's C++ extension, which it needs, does not load
    against the pinned torch.
    """
    storage = LazyTensorStorage(cfg.replay_buffer.size, device=torch.device(cfg.replay_buffer.device or cfg.device))
    return ReplayBuffer(storage=storage, batch_size=cfg.optim.batch_size)


