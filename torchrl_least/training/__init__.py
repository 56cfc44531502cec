"""Shared code of the recipes (``recipes/*_least.py``): presets, config checks, builders, checkpoints, metrics.

The recipes themselves hold only what is algorithm-specific (networks, loss, update step) and the
training loop; everything they share lives here, so the TD3, SAC and REDQ scripts never drift apart.
"""

from torchrl_least.fau import critic_fau, fraction_active_units
from torchrl_least.training.batch_metrics import (
    BatchMetrics,
    LossMeter,
    Throughput,
    least_counters,
    log_metrics,
    next_multiple,
)
from torchrl_least.training.builders import (
    ACTIVATIONS,
    OBSERVATION_KEY,
    env_seed,
    make_base_env,
    make_collector,
    make_critic,
    make_env,
    make_eval_env,
    make_least,
    make_noise,
    make_replay_buffer,
    make_tanh_normal_actor,
    replay_keys,
    seed_everything,
    set_num_threads,
)
from torchrl_least.training.checkpoint import (
    CHECKPOINT_DIR,
    Checkpointer,
    Counters,
    find_checkpoint,
    load_checkpoint,
    logger_state,
    save_checkpoint,
    truncate_csv_scalars,
)
from torchrl_least.training.config import (
    ResumeMismatch,
    RunFinished,
    check_override_keys,
    resolve_config,
    task_name,
    validate_config,
)
from torchrl_least.training.diagnostics import (
    STOP_STEPS_FILE,
    LeastRunFiles,
    find_start_set,
    read_stop_steps,
)
from torchrl_least.training.env_state import RuntimeState
from torchrl_least.training.episode_log import TRAIN_EPISODES_FILE, TrainingEpisodeLog, read_train_episodes
from torchrl_least.training.evaluation import EVAL_POSITIONS_FILE, evaluate
from torchrl_least.training.loggers import close_logger, make_logger, prepare_run_dir
from torchrl_least.training.presets import (
    ALGORITHMS,
    BACKBONE_PRESETS,
    EARLY_STEP_FRACTION,
    ENV_PRESETS,
    PAPER_BUDGET,
    EnvPreset,
    env_preset,
)
from torchrl_least.training.run import RESUMES_FILE, begin_run, configure_run, finish_run, start_run
from torchrl_least.training.snapshots import ReplaySnapshot, make_replay_snapshot, snapshot_path
from torchrl_least.training.updates import (
    Bf16Loss,
    ForeachSoftUpdate,
    bf16_unsupported,
    make_adam,
    make_fused_loss,
    maybe_compile,
)

__all__ = [
    "ResumeMismatch",
    "RunFinished",
    "RuntimeState",
    "ACTIVATIONS",
    "ALGORITHMS",
    "BACKBONE_PRESETS",
    "CHECKPOINT_DIR",
    "EARLY_STEP_FRACTION",
    "ENV_PRESETS",
    "EVAL_POSITIONS_FILE",
    "STOP_STEPS_FILE",
    "LeastRunFiles",
    "find_start_set",
    "read_stop_steps",
    "OBSERVATION_KEY",
    "PAPER_BUDGET",
    "TRAIN_EPISODES_FILE",
    "TrainingEpisodeLog",
    "read_train_episodes",
    "BatchMetrics",
    "Checkpointer",
    "Counters",
    "EnvPreset",
    "LossMeter",
    "ReplaySnapshot",
    "Throughput",
    "env_preset",
    "env_seed",
    "evaluate",
    "close_logger",
    "critic_fau",
    "find_checkpoint",
    "finish_run",
    "fraction_active_units",
    "least_counters",
    "load_checkpoint",
    "log_metrics",
    "logger_state",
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
    "replay_keys",
    "make_replay_snapshot",
    "make_tanh_normal_actor",
    "maybe_compile",
    "next_multiple",
    "prepare_run_dir",
    "resolve_config",
    "task_name",
    "save_checkpoint",
    "seed_everything",
    "snapshot_path",
    "set_num_threads",
    "start_run",
    "begin_run",
    "check_override_keys",
    "configure_run",
    "RESUMES_FILE",
    "truncate_csv_scalars",
    "validate_config",
]
