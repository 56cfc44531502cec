"""The paper's per-task and per-algorithm settings, as data.

Two kinds of preset fill a recipe's config (see :func:`torchrl_least.training.resolve_config`):

- :data:`ENV_PRESETS`, one per ``env.name``: the time limit, the discount, the replay size and
  LEAST's per-task start and loss-ratio scale (Appendix B of the paper, docs/design.md §4). They fill the
  config keys left ``null``.
- :data:`BACKBONE_PRESETS`, selected by ``preset=``: ``sota`` (TorchRL's SOTA recipe defaults,
  what the yaml files hold), ``paper`` (the paper's Tables tab.1-tab.4) and ``droq`` (SAC with
  dropout and layer-norm critics at a high update-to-data ratio). They replace yaml values, but
  never a key given on the command line.

Reading of the paper where it is ambiguous, written down once here:

- "ω is 0.5 for all tasks, but 0.7 for Humanoid and 0.6 for HalfCheetah in SAC": Humanoid 0.7
  for SAC and REDQ (docs/design.md §4 puts it in the SAC / REDQ column), HalfCheetah 0.6 for SAC only,
  TD3 0.5 everywhere.
- Start times are for a 1M-frame budget. For other budgets the start keeps its fraction of the
  budget (docs/design.md §4: "short CPU budgets scale start_frames").
- The early-stop step ``e`` (500 for TD3, 400 for SAC at ``L = 1000``) is kept as a fraction of
  the episode length, so shorter episodes (the mazes, a smoke test) get a proportional ``e``.
- The paper gives no LEAST start for the mazes: they take the algorithm's generic MuJoCo start
  fraction (0.6 TD3, 0.5 SAC / REDQ), their time limit from the maze factory (the paper's 50
  steps; 100 for the large maze, whose shortest path is twice as long), γ = 0.95 and a replay
  buffer of 1e5 (Appendix "Maze", §3.1).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from types import MappingProxyType

from torchrl_least.envs.pointmaze import DEFAULT_MAX_EPISODE_STEPS as MAZE_MAX_EPISODE_STEPS

__all__ = [
    "ALGORITHMS",
    "BACKBONE_PRESETS",
    "DERIVED_OMEGA_SCALE",
    "DERIVED_START_FRACTION",
    "ENV_LIBRARIES",
    "ENV_PRESETS",
    "PAPER_BUDGET",
    "EARLY_STEP_FRACTION",
    "EnvPreset",
    "env_preset",
    "task_preset",
]

ALGORITHMS = ("td3", "sac", "redq")
"""The algorithms the recipes implement, the keys of the per-algorithm presets."""

PAPER_BUDGET = 1_000_000
"""Frames of the paper's MuJoCo and maze runs: the start times below are for this budget."""

EARLY_STEP_FRACTION = MappingProxyType({"td3": 0.5, "sac": 0.4, "redq": 0.4})
"""``e / L``: a cut before ``e`` counts as early for β (the paper: e = 500 TD3, 400 SAC, L = 1000)."""

ENV_LIBRARIES = ("gymnasium", "dm_control")
"""``env.library`` choices: a gymnasium id in ``env.name``, or a dm_control suite domain in
``env.name`` and its task in ``env.task``."""

DERIVED_START_FRACTION = MappingProxyType({"td3": 0.6, "sac": 0.5, "redq": 0.5})
"""LEAST's start as a fraction of the budget on a task without a preset: the paper's rule of thumb
("generally 0.6M (TD3), 0.5M (SAC / REDQ)" of a 1M-frame run)."""

DERIVED_OMEGA_SCALE = 0.5
"""The loss-ratio scale on a task without a preset (the paper's value for all but two tasks)."""


@dataclass(frozen=True)
class EnvPreset:
    """What the recipes need to know about one task.

    Attributes:
        kind: ``"gym"`` (a gymnasium id), ``"dm_control"`` (a suite task) or ``"pointmaze"``
            (a dead-end maze of :mod:`torchrl_least.envs`).
        env_id: the gymnasium id, the dm_control domain, or the maze size.
        max_episode_steps: ``L``, the time limit; ``None`` for a task that has none (the config
            must then give ``env.max_episode_steps``).
        least_start: LEAST's start, in frames of a :data:`PAPER_BUDGET`-frame run, per algorithm.
        omega_scale: the scale of the loss ratio ω, per algorithm.
        gamma: the discount.
        replay_buffer_size: the replay capacity.
        task: the dm_control task (``None`` otherwise).
        derived: ``True`` when the task has no preset and these values are the paper's rule of
            thumb (:func:`task_preset`), not its per-task settings.
    """

    kind: str
    env_id: str
    max_episode_steps: int | None
    least_start: MappingProxyType
    omega_scale: MappingProxyType = field(
        default_factory=lambda: MappingProxyType({"td3": 0.5, "sac": 0.5, "redq": 0.5})
    )
    gamma: float = 0.99
    replay_buffer_size: int = 1_000_000
    task: str | None = None
    derived: bool = False


def _per_algo(td3: float, sac: float, redq: float | None = None) -> MappingProxyType:
    return MappingProxyType({"td3": td3, "sac": sac, "redq": sac if redq is None else redq})


_GENERIC_START = _per_algo(600_000, 500_000)  # "generally 0.6M (TD3), 0.5M (SAC / REDQ)"

ENV_PRESETS: MappingProxyType = MappingProxyType(
    {
        "Hopper-v5": EnvPreset("gym", "Hopper-v5", 1000, _GENERIC_START),
        "Walker2d-v5": EnvPreset("gym", "Walker2d-v5", 1000, _GENERIC_START),
        "HalfCheetah-v5": EnvPreset(
            "gym", "HalfCheetah-v5", 1000, _per_algo(250_000, 250_000), omega_scale=_per_algo(0.5, 0.6, 0.5)
        ),
        "Ant-v5": EnvPreset("gym", "Ant-v5", 1000, _per_algo(750_000, 650_000)),
        "Humanoid-v5": EnvPreset("gym", "Humanoid-v5", 1000, _GENERIC_START, omega_scale=_per_algo(0.5, 0.7)),
        **{
            f"pointmaze-{size}": EnvPreset(
                "pointmaze", size, MAZE_MAX_EPISODE_STEPS[size], _GENERIC_START, gamma=0.95,
                replay_buffer_size=100_000,
            )
            for size in ("small", "medium", "large")
        },
    }
)
"""Every ``env.name`` the recipes accept (MuJoCo ``-v5`` and the dead-end mazes)."""


BACKBONE_PRESETS: MappingProxyType = MappingProxyType(
    {
        # TorchRL's SOTA recipes: the values the yaml files already hold.
        "sota": MappingProxyType({"td3": {}, "sac": {}, "redq": {}}),
        # The paper's Appendix B. TD3: Table tab.1 (256-128) and tab.3; Fujimoto's TD3 code uses
        # PyTorch's default Adam eps. SAC: Table tab.4 (tab.2 says 256-128, tab.4 says 256-256 units:
        # tab.4, the hyper-parameter table, is taken). REDQ: as SAC, 10 critics, UTD 1 "for fairness".
        "paper": MappingProxyType(
            {
                "td3": {
                    "network.hidden_sizes": [256, 128],
                    "optim.actor_lr": 1.0e-4,
                    "optim.critic_lr": 1.0e-3,
                    "optim.batch_size": 128,
                    "optim.adam_eps": 1.0e-8,
                },
                "sac": {
                    "network.hidden_sizes": [256, 256],
                    "optim.lr": 3.0e-4,
                    "optim.batch_size": 256,
                    "collector.init_random_frames": 5000,
                    "optim.target_update_polyak": 0.995,
                },
                "redq": {
                    "network.hidden_sizes": [256, 256],
                    "optim.lr": 3.0e-4,
                    "optim.batch_size": 256,
                    "collector.init_random_frames": 5000,
                    "network.num_qvalue_nets": 10,
                    "optim.utd_ratio": 1.0,
                },
            }
        ),
        # DroQ (Hiraoka et al., 2022): SAC whose critics use dropout and layer norm, trained at UTD 20.
        "droq": MappingProxyType(
            {
                "sac": {
                    "network.critic_dropout": 0.01,
                    "network.critic_layer_norm": True,
                    "optim.utd_ratio": 20.0,
                },
            }
        ),
    }
)
"""``preset=`` choices: per algorithm, dotted config keys and the values they take."""


def env_preset(name: str) -> EnvPreset:
    """The preset of ``env.name``.

    Raises:
        ValueError: naming ``env.name`` and the valid names if ``name`` is unknown.

    Examples:
        >>> env_preset("Ant-v5").least_start["td3"]
        750000
    """
    try:
        return ENV_PRESETS[name]
    except KeyError:
        raise ValueError(f"env.name: unknown env {name!r}; valid names are {sorted(ENV_PRESETS)}") from None



def task_preset(library: str, name: str, task: str | None = None) -> EnvPreset:
    """The preset of a task, or defaults derived for it when it has none.

    The paper's tasks (:data:`ENV_PRESETS`) keep their values. Any other gymnasium id with a
    ``Box`` action space, and any dm_control suite task, gets the paper's rule of thumb: LEAST
    starts at :data:`DERIVED_START_FRACTION` of the budget, ω scale :data:`DERIVED_OMEGA_SCALE`,
    γ 0.99, a 1e6 replay buffer, and ``L`` from the task (gymnasium's registered time limit, the
    suite's time limit over its control step). ``K`` and ``e`` come from the config as for every
    task (``least.init_episodes``, ``least.early_step`` from ``L``).

    Only the spec is read for a gymnasium id, and one env is built and closed to check its action
    space; a dm_control task is loaded once for its step limit. Results are cached.

    Raises:
        ValueError: naming ``env.library``, ``env.name`` or ``env.task``: an unknown library, id,
            domain or task, a non-``Box`` (e.g. ``Discrete``) action space, or image observations.

    Examples:
        >>> task_preset("gymnasium", "Ant-v5").least_start["td3"]
        750000
        >>> preset = task_preset("gymnasium", "Pendulum-v1")
        >>> preset.derived, preset.max_episode_steps, preset.least_start["sac"]
        (True, 200, 500000)
    """
    if library not in ENV_LIBRARIES:
        raise ValueError(f"env.library must be one of {list(ENV_LIBRARIES)}, got {library!r}")
    if library == "gymnasium":
        if task is not None:
            raise ValueError(
                f"env.task={task!r} is for env.library=dm_control; a gymnasium task is its id in env.name alone"
            )
        if name in ENV_PRESETS:
            return ENV_PRESETS[name]
        return _derived_gym_preset(name)
    if name in ENV_PRESETS:
        raise ValueError(f"env.name={name!r} is a gymnasium preset; use env.library=gymnasium for it")
    return _derived_dm_control_preset(name, task)


_DERIVED_START = MappingProxyType({algo: int(round(fraction * PAPER_BUDGET)) for algo, fraction in DERIVED_START_FRACTION.items()})
_DERIVED_OMEGA = _per_algo(DERIVED_OMEGA_SCALE, DERIVED_OMEGA_SCALE)


@functools.cache
def _derived_gym_preset(name: str) -> EnvPreset:
    import gymnasium as gym

    try:
        spec = gym.spec(name)
    except gym.error.Error as err:
        raise ValueError(
            f"env.name: {name!r} is not a registered gymnasium id ({err}); presets are {sorted(ENV_PRESETS)}, "
            "and any registered id with a Box action space works"
        ) from None
    try:
        env = gym.make(spec)
    except gym.error.DependencyNotInstalled as err:
        raise ValueError(f"env.name={name!r} needs a package that is not installed: {err}") from None
    try:
        action_space, observation_space = env.action_space, env.observation_space
    finally:
        env.close()
    if not isinstance(action_space, gym.spaces.Box):
        raise ValueError(
            f"env.name={name!r} has a {type(action_space).__name__} action space; the recipes' actors "
            "need a continuous (gymnasium.spaces.Box) one"
        )
    spaces = observation_space.spaces.values() if isinstance(observation_space, gym.spaces.Dict) else [observation_space]
    for space in spaces:
        if not isinstance(space, gym.spaces.Box) or len(space.shape) > 1:
            raise ValueError(
                f"env.name={name!r} observes {space}; the state recipes take flat vector observations "
                "(recipes/drq_least.py learns from pixels)"
            )
    return EnvPreset(
        "gym", name, spec.max_episode_steps, _DERIVED_START, omega_scale=_DERIVED_OMEGA, derived=True
    )


@functools.cache
def _derived_dm_control_preset(domain: str, task: str | None) -> EnvPreset:
    from dm_control import suite

    domains = sorted({d for d, _ in suite.ALL_TASKS})
    if domain not in domains:
        raise ValueError(f"env.name: unknown dm_control domain {domain!r}; valid domains are {domains}")
    tasks = sorted(t for d, t in suite.ALL_TASKS if d == domain)
    if task not in tasks:
        raise ValueError(f"env.task: {task!r} is not a task of dm_control's {domain!r}; valid tasks are {tasks}")
    env = suite.load(domain, task)
    step_limit = env._step_limit  # the suite's time limit over its control step (inf: no limit)
    limit = int(round(step_limit)) if math.isfinite(step_limit) else None
    return EnvPreset(
        "dm_control", domain, limit, _DERIVED_START, omega_scale=_DERIVED_OMEGA, task=task, derived=True
    )
