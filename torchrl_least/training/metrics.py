"""What a recipe logs, gathered for older imports: the names now live one concern per module.

- :mod:`torchrl_least.training.batch_metrics`: per-batch metrics, loss and throughput meters, logging;
- :mod:`torchrl_least.training.evaluation`: deterministic evaluation, the mazes' end positions, the shadow judgement;
- :mod:`torchrl_least.training.snapshots`: Q̂ / TD-error snapshots of the last collected transitions;
- :mod:`torchrl_least.fau`: the critic's fraction of active units.
"""

from torchrl_least.fau import FAU_ACTIVATIONS, FAU_SAMPLES, critic_fau, fraction_active_units
from torchrl_least.training.batch_metrics import (
    BatchMetrics,
    LossMeter,
    Throughput,
    histogram_median,
    least_counters,
    log_metrics,
    next_multiple,
)
from torchrl_least.training.evaluation import (
    EVAL_POSITIONS_FILE,
    append_eval_positions,
    evaluate,
    first_would_stop_step,
    shadow_metrics,
)
from torchrl_least.training.snapshots import (
    SNAPSHOT_CAPACITY,
    SNAPSHOT_GLOB,
    ReplaySnapshot,
    make_replay_snapshot,
    snapshot_path,
)

__all__ = [
    "EVAL_POSITIONS_FILE",
    "FAU_ACTIVATIONS",
    "FAU_SAMPLES",
    "SNAPSHOT_CAPACITY",
    "SNAPSHOT_GLOB",
    "BatchMetrics",
    "LossMeter",
    "ReplaySnapshot",
    "Throughput",
    "append_eval_positions",
    "critic_fau",
    "evaluate",
    "first_would_stop_step",
    "fraction_active_units",
    "histogram_median",
    "least_counters",
    "log_metrics",
    "make_replay_snapshot",
    "next_multiple",
    "shadow_metrics",
    "snapshot_path",
]
