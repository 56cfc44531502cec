"""Find the recipes' run folders and group them into configurations (LEAST vs vanilla, ablations).

A run folder holds the resolved ``config.yaml`` a recipe writes (``prepare_run_dir``) and a CSV log
or a wandb run. Runs are grouped by algorithm, task, ``least.enabled`` and any other config key
whose value differs between the runs of that algorithm and task; the runs of a group are its seeds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_least.analysis import read_run_scalars
from torchrl_least.training.run_folder import REPLACED_DIR, RESUMES_FILE

__all__ = [
    "ALGORITHM_LABELS",
    "CONFIG_FILE",
    "Group",
    "Run",
    "by_task",
    "final_score",
    "find_runs",
    "flatten",
    "group_runs",
    "infer_algorithm",
    "migrate_config",
    "migrate_scalars",
    "score_metric",
    "show_value",
    "vanilla_of",
]

CONFIG_FILE = "config.yaml"
"""The resolved config every recipe writes into its run folder (``prepare_run_dir``)."""

ALGORITHM_LABELS = {"td3": "TD3", "sac": "SAC", "redq": "REDQ", "drqv2": "DrQ-v2"}

# A key only one recipe's yaml has tells the algorithm (REDQ before SAC: both have alpha_init).
_ALGORITHM_MARKERS = (
    ("drqv2", "env.action_repeat"),
    ("td3", "optim.policy_update_delay"),
    ("redq", "optim.sub_sample_len"),
    ("sac", "optim.alpha_init"),
)
# Keys that never make two runs different experiments (bookkeeping, devices, evaluation).
_NOT_GROUPED = ("seed", "resume", "device", "num_threads", "logger", "checkpoint", "compile",
                "replay_buffer.device", "env.gl_backend", "collector.env_backend", "least.enabled")
# Keys that change nothing without LEAST: β never reaches the noise module of a vanilla run.
_LEAST_ONLY = ("least", "noise.sigma_max", "noise.temperature", "noise.offset")
_NO_SCHEDULE_OFFSET = 100.0  # noise.offset beyond it: σ = σ* for every β in [0, 1] (the sweep's "no schedule")


@dataclass
class Run:
    """One run folder: its resolved config (flattened to dotted keys) and its logged scalars."""

    path: Path
    config: dict[str, Any]
    algorithm: str
    scalars: dict[str, np.ndarray]
    source: str

    @property
    def task(self) -> str:
        """``env.name``, or ``DOMAIN-TASK`` for a dm_control task."""
        if self.config.get("env.library") == "dm_control":
            return f"{self.config['env.name']}-{self.config['env.task']}"
        return str(self.config["env.name"])

    @property
    def least(self) -> bool:
        return bool(self.config.get("least.enabled", False))

    @property
    def seed(self) -> int:
        return int(self.config.get("seed", 0))

    @property
    def resumes_without_buffer(self) -> list[int]:
        """The frames at which the run was resumed with an empty replay buffer (its ``resumes.csv``)."""
        path = self.path / RESUMES_FILE
        if not path.exists():
            return []
        rows = [line.split(",") for line in path.read_text().splitlines()[1:] if line]
        return [int(frames) for frames, restored in rows if restored.strip() == "0"]


@dataclass
class Group:
    """Runs (seeds) of one configuration: algorithm, task, LEAST on or off, and ablation values."""

    label: str
    algorithm: str
    task: str
    least: bool
    ablation: tuple[tuple[str, Any], ...]
    runs: list[Run] = field(default_factory=list)

    @property
    def scalars(self) -> list[dict[str, np.ndarray]]:
        return [run.scalars for run in self.runs]

    @property
    def seeds(self) -> list[int]:
        return sorted(run.seed for run in self.runs)


def flatten(config: Mapping, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` → ``{"a.b": 1}``; lists become tuples (hashable)."""
    flat = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = tuple(value) if isinstance(value, list) else value
    return flat


def infer_algorithm(config: Mapping[str, Any]) -> str:
    """The recipe a flattened config comes from, by a key only that recipe has, else its ``exp_name``."""
    for algorithm, key in _ALGORITHM_MARKERS:
        if key in config:
            return algorithm
    prefix = str(config.get("logger.exp_name", "")).split("_", 1)[0]
    if prefix in ALGORITHM_LABELS:
        return prefix
    raise ValueError(f"config has none of the recipes' keys {[key for _, key in _ALGORITHM_MARKERS]}")


def find_runs(root: str | Path) -> tuple[list[Run], list[tuple[Path, str]]]:
    """Every run folder under ``root`` (a folder with ``config.yaml`` and a log), and those skipped, with why."""
    from omegaconf import OmegaConf

    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"RUNS_DIR must be a folder, got {str(root)!r}")
    runs, skipped = [], []
    for path in sorted(root.rglob(CONFIG_FILE)):
        parts = path.relative_to(root).parts
        if ".hydra" in parts or "wandb" in parts or REPLACED_DIR in parts[:-1]:
            continue  # Hydra's unresolved copy; wandb's own files; an earlier run a fresh start set aside
        folder = path.parent
        try:
            config = migrate_config(flatten(OmegaConf.to_container(OmegaConf.load(path))))
            if "env.name" not in config:
                raise ValueError("config.yaml has no env.name")
            algorithm = infer_algorithm(config)
            scalars, source = read_run_scalars(folder)
            scalars = migrate_scalars(scalars)
        except (OSError, ValueError, KeyError) as err:
            skipped.append((folder, f"{type(err).__name__}: {err}"))
            continue
        runs.append(Run(folder, config, algorithm, scalars, source))
    return runs, skipped


_LEGACY_SCALARS = {"least/frames_saved": "least/frames_to_time_limit"}


def migrate_config(config: dict[str, Any]) -> dict[str, Any]:
    """A flattened config of an earlier version, in today's keys (the values it ran with).

    ``least.clip_threshold: true`` was the first version's column clip: such runs read as
    ``least.clip: column`` (the ablation), so they group apart from the band runs.
    """
    config = dict(config)
    if "least.clip_threshold" in config:
        legacy = config.pop("least.clip_threshold")
        config.setdefault("least.clip", "column" if legacy else "none")
    if "least.clip" in config:
        config.setdefault("least.omega_band", (0.25, 0.75))
    return config


def migrate_scalars(scalars: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A run's scalars with metrics an earlier version logged under another name renamed."""
    return {_LEGACY_SCALARS.get(name, name): values for name, values in scalars.items()}


def _matches(key: str, prefixes: Sequence[str]) -> bool:
    return any(key == prefix or key.startswith(f"{prefix}.") for prefix in prefixes)


CUTS_ONLY_KEY = "least.cuts_only"
"""Not a config key: a LEAST run whose ``noise.sigma_max`` is its ``noise.sigma_min`` (σ stays σ*) reads as cuts only."""


def _relevant(run: Run) -> dict[str, Any]:
    """The config keys that can make ``run`` a different experiment from another of its task.

    A LEAST run whose noise schedule is flat (``noise.sigma_max`` = ``noise.sigma_min``) gets
    ``least.cuts_only: true`` in place of its ``noise.sigma_max``, and every other LEAST run
    ``least.cuts_only: false``: the cuts-only arm then groups and reads as "cuts only", and the
    full LEAST arm keeps its plain label.
    """
    relevant = {
        key: value for key, value in run.config.items()
        if not _matches(key, _NOT_GROUPED) and (run.least or not _matches(key, _LEAST_ONLY))
    }
    if run.least:
        cuts_only = "noise.sigma_max" in relevant and relevant["noise.sigma_max"] == run.config.get("noise.sigma_min")
        relevant[CUTS_ONLY_KEY] = cuts_only
        if cuts_only:
            del relevant["noise.sigma_max"]
    return relevant


def _differing_keys(runs: Sequence[Run]) -> list[str]:
    """Keys whose value differs between runs that have them; keys a backbone preset sets are left to ``preset``."""
    values: dict[str, set] = {}
    for run in runs:
        for key, value in _relevant(run).items():
            values.setdefault(key, set()).add(value)
    keys = sorted(key for key, seen in values.items() if len(seen) > 1)
    if "preset" in keys:
        from torchrl_least.training.presets import BACKBONE_PRESETS

        preset_keys = {key for presets in BACKBONE_PRESETS.values() for algo in presets.values() for key in algo}
        keys = [key for key in keys if key not in preset_keys]
    return keys


def show_value(value: Any) -> str:
    """A config value as it reads in a label or a table (``null``, ``true``, ``0.3``)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _ablation_name(key: str, value: Any) -> str | None:
    """How an ablation value reads in a label (``None``: the paper's default, not shown)."""
    if key == "preset" and value == "droq":
        return None  # the label's algorithm says DroQ
    if key in ("least.noise_only", CUTS_ONLY_KEY):
        return (key.removeprefix("least.").replace("_", " ")) if value else None
    if key == "least.use_td_weight":
        return None if value else "Q-only"
    if key == "least.statistic":
        return None if value == "median" else str(value)
    if key == "least.clip":
        return None if value == "band" else f"{value} clip" if value == "column" else "no clip"
    if key == "least.omega_band" and tuple(value) == (0.25, 0.75):
        return None
    if key == "least.entropy_gamma" and value is None:
        return "no resizing"
    if key == "noise.offset" and isinstance(value, (int, float)) and value >= _NO_SCHEDULE_OFFSET:
        return "no noise schedule"
    short = key.removeprefix("least.")
    return f"{short}={show_value(value)}"


def _label(algorithm: str, config: Mapping[str, Any], least: bool, ablation: Sequence[tuple[str, Any]]) -> str:
    base = "DroQ" if algorithm == "sac" and config.get("preset") == "droq" else ALGORITHM_LABELS[algorithm]
    parts = [name for key, value in ablation if (name := _ablation_name(key, value))]
    return f"{base}{'+LEAST' if least else ''}" + (f" ({', '.join(parts)})" if parts else "")


def group_runs(runs: Sequence[Run]) -> list[Group]:
    """Groups runs by (algorithm, task, least.enabled, differing keys); sorted by task, then label."""
    by_task: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        by_task.setdefault((run.algorithm, run.task), []).append(run)
    groups: dict[tuple, Group] = {}
    for (algorithm, task), task_runs in by_task.items():
        keys = _differing_keys(task_runs)
        for run in task_runs:
            relevant = _relevant(run)
            ablation = tuple((key, relevant[key]) for key in keys if key in relevant)
            identity = (algorithm, task, run.least, ablation)
            if identity not in groups:
                label = _label(algorithm, run.config, run.least, ablation)
                groups[identity] = Group(label, algorithm, task, run.least, ablation)
            groups[identity].runs.append(run)
    for group in groups.values():
        group.runs.sort(key=lambda run: run.seed)
    return sorted(groups.values(), key=lambda g: (g.task, g.algorithm, g.least, g.label))


def vanilla_of(group: Group, groups: Sequence[Group]) -> Group | None:
    """The vanilla group ``group`` (a LEAST group) is compared with: same algorithm, task and non-LEAST keys."""
    shared = {(key, value) for key, value in group.ablation if not _matches(key, _LEAST_ONLY)}
    candidates = [g for g in groups if not g.least and g.algorithm == group.algorithm and g.task == group.task]
    exact = [g for g in candidates if set(g.ablation) == shared]
    if exact:
        return exact[0]
    return candidates[0] if len(candidates) == 1 else None


def score_metric(task: str) -> str:
    """The evaluation metric a task is scored by: the mazes' 0-100 score, else the episode return."""
    return "eval/normalized_score" if task.startswith("pointmaze-") else "eval/episode_return"


def by_task(groups: Sequence[Group]) -> dict[str, list[Group]]:
    """``task -> its groups``, in the order of ``groups``."""
    tasks: dict[str, list[Group]] = {}
    for group in groups:
        tasks.setdefault(group.task, []).append(group)
    return tasks


def final_score(run: Run, metric: str) -> float:
    """The last logged value of ``metric`` in ``run`` (NaN if it never logged it)."""
    values = run.scalars.get(metric)
    return float(values[-1, 1]) if values is not None and len(values) else math.nan
