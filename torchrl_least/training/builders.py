"""``make_*`` builders shared by the TD3, SAC and REDQ recipes (TorchRL SOTA-recipe style).

Each builder takes the resolved config (see :func:`~torchrl_least.training.resolve_config`) and
returns one TorchRL object. Algorithm-specific pieces (TD3's deterministic actor, the losses, the
update step) stay in the recipes.
"""

from __future__ import annotations

import functools
import logging
import os
import random
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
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
from torchrl.objectives import LossModule, SoftUpdate
from torchrl.record.loggers import Logger, get_logger

from torchrl_least import LEAST, LEAST_KEYS, AdaptiveGaussianNoise, LEASTValueHook
from torchrl_least.training.checkpoint import CHECKPOINT_DIR, truncate_csv_scalars
from torchrl_least.training.presets import task_preset

__all__ = [
    "ACTIVATIONS",
    "OBSERVATION_KEY",
    "REPLAY_EXCLUDED_KEYS",
    "close_logger",
    "env_seed",
    "make_adam",
    "Bf16Loss",
    "ForeachSoftUpdate",
    "bf16_unsupported",
    "make_fused_loss",
    "make_base_env",
    "make_collector",
    "make_critic",
    "make_env",
    "make_eval_env",
    "make_least",
    "make_logger",
    "make_noise",
    "make_replay_buffer",
    "make_tanh_normal_actor",
    "maybe_compile",
    "prepare_run_dir",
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

REPLAY_EXCLUDED_KEYS = (LEAST_KEYS.q[0], ("next", LEAST_KEYS.q[0]))
"""Batch entries the replay buffer does not store: LEAST's per-step diagnostics.

No loss reads them, and leaving them out keeps the replay storage (its memory and its copy
costs) the same with and without LEAST.
"""


# -- seeding ------------------------------------------------------------------------------------
def set_num_threads(num_threads: int | None) -> None:
    """Caps torch's intra-op CPU threads (``num_threads``); ``None`` keeps torch's default (one per core).

    Two runs side by side on a small machine go faster with one thread each than with
    oversubscribed cores (``benchmarks/throughput.py --parallel`` measures it).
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


def make_adam(params, lr: float, cfg: DictConfig) -> torch.optim.Adam:
    """Adam on ``params`` (a parameter TensorDict or an iterable) with ``cfg.optim``'s eps and decay.

    ``optim.fused_adam`` picks PyTorch's fused kernel (one pass over all parameters, on CPU and
    CUDA): the same update rule as the default, at ~2× less time per step on the recipes' networks.
    """
    if hasattr(params, "flatten_keys"):
        params = list(params.flatten_keys().values())
    return torch.optim.Adam(
        params, lr=lr, weight_decay=cfg.optim.weight_decay, eps=cfg.optim.adam_eps,
        fused=bool(cfg.optim.get("fused_adam", False)) or None,
    )


def make_fused_loss(cfg: DictConfig, loss_module: LossModule):
    """What the update step calls: ``loss_module`` itself, or its fused view (``optim.fused_loss``),
    wrapped in :class:`Bf16Loss` when ``optim.precision=bf16``.

    ``auto`` fuses when the networks allow it (the recipes' MLPs: not DroQ's dropout and layer
    norm) and logs which path runs; ``true`` raises if they do not; ``false`` keeps TorchRL's loss.
    Both paths compute the same losses (:mod:`torchrl_least.training.fused_losses`).
    """
    from torchrl_least.training.fused_losses import fusable, fuse_loss

    mode = cfg.optim.get("fused_loss", False)
    loss = loss_module
    if mode is not False:
        reason = fusable(loss_module)
        if reason is None:
            log.info("update step: fused %s", type(loss_module).__name__)
            loss = fuse_loss(loss_module)
        elif mode is True:
            raise ValueError(f"optim.fused_loss=true, but {type(loss_module).__name__} cannot be fused: {reason}")
        else:
            log.info("update step: TorchRL's %s (not fused: %s)", type(loss_module).__name__, reason)
    if cfg.optim.get("precision", "fp32") == "bf16":
        log.info("update step: bf16 autocast for the networks' matmuls (fp32 weights, optimiser and losses)")
        loss = Bf16Loss(loss, torch.device(cfg.device).type)
    return loss


class ForeachSoftUpdate(SoftUpdate):
    """TorchRL's ``SoftUpdate`` as one foreach ``lerp_`` over every target tensor: the same update, fewer dispatches.

    ``SoftUpdate.step`` goes through a tensordict ``lerp_`` per network and checks every target
    leaf; on the recipes' 256-256 TD3 networks that is ~220 µs per step on this CPU against
    ~60 µs for one ``torch._foreach_lerp_`` over the same tensors (``benchmarks/README.md``). The
    leaves are gathered once: optimisers and ``load_state_dict`` write into them in place.
    State, checks and arguments are ``SoftUpdate``'s.

    Build it once the loss module is on its device: the tensors are gathered at the first step.

    Examples:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import MLP, ValueOperator
        >>> from torchrl.objectives import DDPGLoss
        >>> actor = TensorDictModule(MLP(in_features=3, out_features=2, num_cells=[8]), ["observation"], ["action"])
        >>> critic = ValueOperator(MLP(in_features=5, out_features=1, num_cells=[8]), in_keys=["observation", "action"])
        >>> updater = ForeachSoftUpdate(DDPGLoss(actor, critic), eps=0.995)
        >>> updater.step()
    """

    _pairs: tuple[list[torch.Tensor], list[torch.Tensor]] | None = None

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized (init_()) before calling step()")
        for name in self._target_names:  # as SoftUpdate: lets the loss copy lazily initialised sources in
            getattr(self.loss_module, name)
        if self._pairs is None:
            targets, sources = [], []
            for key, source in self._sources.items():
                target = self._targets.get(f"target_{key}")
                for leaf in source.keys(True, True):
                    if target[leaf].requires_grad:
                        raise RuntimeError("the target parameter is part of a graph.")
                    sources.append(source[leaf].data)
                    targets.append(target[leaf].data)
            self._pairs = (targets, sources)
        targets, sources = self._pairs
        torch._foreach_lerp_(targets, sources, 1 - self.eps)


def bf16_unsupported(device: torch.device | str) -> str | None:
    """Why ``device`` cannot run ``optim.precision=bf16`` fast, or ``None`` when it can.

    A CPU without AVX512-BF16 or AMX would emulate every bf16 matmul, slower than fp32.
    """
    device = torch.device(device)
    if device.type == "cuda":
        return None if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "this GPU has no bf16 support"
    if device.type == "cpu":
        # private helpers, but the only ones torch has; an older torch without them is refused
        native = [getattr(torch.cpu, name, lambda: False)() for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
        return None if any(native) else "this CPU has neither AVX512-BF16 nor AMX, so bf16 matmuls would be emulated"
    return f"bf16 autocast is only supported here on cpu and cuda, not {device.type}"


class Bf16Loss:
    """A view of a loss module whose calls run under bf16 autocast, returning fp32 losses.

    The networks' matmuls run in bf16 (``torch.autocast``); the weights, the optimiser state and
    every returned tensor stay fp32, so the optimiser and the logged losses see fp32 values. The
    fused forwards cast each network's output back to fp32 (:mod:`torchrl_least.modules._fused`),
    so with ``optim.fused_loss`` the loss arithmetic itself is fp32 too.
    """

    def __init__(self, loss, device_type: str) -> None:
        self.loss = loss
        self.device_type = device_type

    def _run(self, method, *args, **kwargs):
        with torch.autocast(self.device_type, dtype=torch.bfloat16):
            out = method(*args, **kwargs)
        return _to_fp32(out)

    def __call__(self, *args, **kwargs):
        return self._run(self.loss, *args, **kwargs)

    def __getattr__(self, name: str):
        attr = getattr(self.loss, name)
        if name.startswith("_") or not callable(attr) or isinstance(attr, torch.nn.Module):
            return attr
        return functools.partial(self._run, attr)


def _to_fp32(out):
    if isinstance(out, torch.Tensor):
        return out.float() if out.dtype in (torch.bfloat16, torch.float16) else out
    if isinstance(out, TensorDictBase):
        return out.apply(_to_fp32)
    if isinstance(out, tuple):
        items = [_to_fp32(item) for item in out]
        return type(out)(*items) if hasattr(out, "_fields") else tuple(items)
    return out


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


def make_replay_buffer(cfg: DictConfig) -> ReplayBuffer:
    """A uniform replay buffer, preallocated at the first write (``LazyTensorStorage``).

    Prioritized replay is not offered: torchrl's C++ extension, which it needs, does not load
    against the pinned torch.
    """
    storage = LazyTensorStorage(cfg.replay_buffer.size, device=torch.device(cfg.replay_buffer.device or cfg.device))
    return ReplayBuffer(storage=storage, batch_size=cfg.optim.batch_size)


# -- logging ------------------------------------------------------------------------------------
def make_logger(cfg: DictConfig, resume_state: dict | None = None) -> Logger | None:
    """A TorchRL logger writing under ``cfg.logger.log_dir``; ``None`` for ``logger.backend=none``.

    It changes no file already in the run folder (:func:`prepare_run_dir` drops the CSV rows a
    resumed run logs again, once the run has started). ``csv`` writes
    ``<log_dir>/<exp_name>/scalars/<metric>.csv``; ``wandb`` writes its run under
    ``<log_dir>/wandb`` and, with ``logger.mode=offline``, needs no network.

    Args:
        cfg: the resolved config.
        resume_state: on resume, what :func:`logger_state` returned when the checkpoint was
            written (the wandb run id, so the resumed run continues the same wandb run).
    """
    backend = cfg.logger.backend
    if backend in (None, "", "none"):
        return None
    if backend == "wandb":
        offline = cfg.logger.mode == "offline"
        if offline:
            # Why: WandbLogger only sets WANDB_MODE when it starts the run; set it before, so
            # nothing earlier tries the network either.
            os.environ["WANDB_MODE"] = "offline"
        wandb_kwargs = {
            "offline": offline,
            "mode": cfg.logger.mode,
            "project": cfg.logger.project_name,
            "group": cfg.logger.group_name,
            "config": OmegaConf.to_container(cfg, resolve=True),
            "log_env_packages": False,
        }
        if resume_state and resume_state.get("wandb_id"):
            wandb_kwargs["id"] = resume_state["wandb_id"]
        return get_logger(
            "wandb", logger_name=cfg.logger.log_dir, experiment_name=cfg.logger.exp_name, wandb_kwargs=wandb_kwargs
        )
    return get_logger(backend, logger_name=cfg.logger.log_dir, experiment_name=cfg.logger.exp_name)


def prepare_run_dir(cfg: DictConfig, resume_frames: int | None = None) -> Path:
    """Writes the run's ``config.yaml`` and drops the CSV rows the run will log again; returns the checkpoint folder.

    The first change a run makes to its folder: the recipes call it (through
    :func:`~torchrl_least.training.run.begin_run`) once everything is built and restored, so a
    start that fails earlier (a bad value, a resume that does not match, a crash while building)
    leaves the folder as it was. ``<log_dir>/config.yaml`` is the config the run really used
    (presets applied, nulls filled); Hydra's own ``.hydra/config.yaml`` holds the unresolved one.

    Args:
        cfg: the resolved config.
        resume_frames: on resume, the checkpoint's frames: CSV rows logged after them by the
            interrupted run are dropped, since the resumed run logs those frames again. A fresh
            run (``None``) drops every row already in its folder.
    """
    log_dir = Path(cfg.logger.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    tmp = log_dir / ".config.yaml.tmp"
    OmegaConf.save(cfg, tmp)
    os.replace(tmp, log_dir / "config.yaml")
    # Rows past the checkpoint (resume), or every row (a fresh start in a folder where a killed run
    # logged before its first checkpoint), would be logged twice: drop them.
    truncate_csv_scalars(os.path.join(cfg.logger.log_dir, cfg.logger.exp_name), -1 if resume_frames is None else resume_frames)
    return log_dir / CHECKPOINT_DIR


def close_logger(logger: Logger | None) -> None:
    """Flushes and closes ``logger`` (for wandb: finishes the run, which writes an offline run's files)."""
    if logger is None:
        return
    experiment = getattr(logger, "experiment", None)
    if type(logger).__name__ == "WandbLogger" and hasattr(experiment, "finish"):
        experiment.finish()
    elif hasattr(experiment, "close"):
        experiment.close()  # tensorboard's SummaryWriter


def maybe_compile(update: Callable, cfg: DictConfig) -> Callable:
    """``torch.compile`` and / or CUDA-graph the update step, as ``cfg.compile`` asks (the SOTA recipes' logic).

    A compiled step may run as a CUDA graph ("reduce-overhead", or ``compile.cudagraphs``), whose
    outputs are overwritten by the next replay: the wrapper marks each step and returns a copy.

    Args:
        update: the update function (``sampled tensordict, ... -> loss tensordict``).
        cfg: the resolved config.
    """
    if not (cfg.compile.compile or cfg.compile.cudagraphs):
        return update
    compiled = update
    if cfg.compile.compile:
        mode = cfg.compile.compile_mode or ("default" if cfg.compile.cudagraphs else "reduce-overhead")
        compiled = torch.compile(compiled, mode=mode)
    if cfg.compile.cudagraphs:
        from tensordict.nn import CudaGraphModule

        compiled = CudaGraphModule(compiled, in_keys=[], out_keys=[], warmup=5)

    def step(*args, **kwargs):
        torch.compiler.cudagraph_mark_step_begin()
        return compiled(*args, **kwargs).clone()

    return step
