"""The paper's DrQ-v2 settings per DMC task (Appendix B, Table tab.5), as data.

``env.name`` is ``DOMAIN-TASK`` (``walker-walk``, ``finger-turn_hard``, ``ball_in_cup-catch``).
Every task takes Table tab.5's values (batch 256, 3-step returns, lr 1e-4, replay 1e6, feature
dim 50, std ``linear(1.0, 0.1, 500000)``) except, as the paper's text says (following DrQ-v2):

- Walker Stand / Walk / Run: mini-batch 512 and 1-step returns;
- Quadruped Run: a replay buffer of 1e5 and a learning rate of 8e-5;
- Humanoid: feature dim 100 and the std schedule over 2M steps.

Two differences from the official DrQ-v2 configs, where the paper's table is followed: DrQ-v2's
"easy" tasks (walker-walk, walker-stand, cartpole, cup-catch, finger-spin, reacher-easy, ...)
decay the std over 100k steps, not 500k; and its humanoid configs also use lr 8e-5 (its
quadruped-run config keeps 1e-4). Quadruped tasks render from camera 2, as DrQ-v2 does.

LEAST on DMC (docs/design.md §4): start at 0.4M of a 1M-frame budget, K = 250, ω scale 0.5, γ_H = 0.1.
A DMC episode is 1000 env frames like a MuJoCo one, so the MuJoCo/TD3 early step and window carry
over in frames: ``e`` = half an episode (500 frames = 250 agent steps at action repeat 2), ``m`` =
50 episodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

__all__ = [
    "DMC_TASKS",
    "DMCTask",
    "LEAST_DMC",
    "PAPER_BUDGET_FRAMES",
    "dmc_task",
]

PAPER_BUDGET_FRAMES = 1_000_000
"""The budget, in env frames, LEAST's DMC start time is given for."""


@dataclass(frozen=True)
class DMCTask:
    """What the DrQ-v2 recipe needs to know about one DMC task.

    Attributes:
        domain, task: the ``dm_control.suite`` names.
        camera_id: the camera rendered.
        batch_size: mini-batch size.
        n_step: n of the returns.
        lr: Adam's learning rate (encoder, actor, critic).
        replay_buffer_size: replay capacity, in transitions.
        feature_dim: width of the actor's and critic's trunk.
        stddev_duration: agent steps of the linear std decay (DrQ-v2's unit).
        time_limit: the suite's episode length in env steps (physics control steps).
    """

    domain: str
    task: str
    camera_id: int = 0
    batch_size: int = 256
    n_step: int = 3
    lr: float = 1e-4
    replay_buffer_size: int = 1_000_000
    feature_dim: int = 50
    stddev_duration: int = 500_000
    time_limit: int = 1000


def _task(name: str, **kwargs) -> tuple[str, DMCTask]:
    domain, task = name.split("-", 1)
    if domain == "quadruped":
        kwargs.setdefault("camera_id", 2)
    return name, DMCTask(domain, task, **kwargs)


_WALKER = {"batch_size": 512, "n_step": 1}
_HUMANOID = {"feature_dim": 100, "stddev_duration": 2_000_000}

DMC_TASKS: MappingProxyType = MappingProxyType(
    dict(
        [
            _task("acrobot-swingup"),
            _task("ball_in_cup-catch"),
            _task("cartpole-balance"),
            _task("cartpole-balance_sparse"),
            _task("cartpole-swingup"),
            _task("cartpole-swingup_sparse"),
            _task("cheetah-run"),
            _task("finger-spin"),
            _task("finger-turn_easy"),
            _task("finger-turn_hard"),
            _task("hopper-hop"),
            _task("hopper-stand"),
            _task("humanoid-run", **_HUMANOID),
            _task("humanoid-stand", **_HUMANOID),
            _task("humanoid-walk", **_HUMANOID),
            _task("pendulum-swingup"),
            _task("quadruped-run", replay_buffer_size=100_000, lr=8e-5),
            _task("quadruped-walk"),
            _task("reacher-easy"),
            _task("reacher-hard"),
            _task("walker-run", **_WALKER),
            _task("walker-stand", **_WALKER),
            _task("walker-walk", **_WALKER),
        ]
    )
)
"""Every ``env.name`` the DrQ-v2 recipe accepts (DrQ-v2's DMC tasks)."""

LEAST_DMC = MappingProxyType(
    {
        "start_fraction": 400_000 / PAPER_BUDGET_FRAMES,  # 0.4M of 1M frames
        "omega_scale": 0.5,
        "early_step_fraction": 0.5,  # e / L
    }
)
"""LEAST's DMC values filled into ``null`` config keys (the rest are in ``config/drq.yaml``)."""


def dmc_task(name: str) -> DMCTask:
    """The preset of ``env.name``.

    Raises:
        ValueError: naming ``env.name`` and the valid names if ``name`` is unknown.

    Examples:
        >>> dmc_task("quadruped-run").camera_id, dmc_task("walker-walk").batch_size
        (2, 512)
    """
    try:
        return DMC_TASKS[name]
    except KeyError:
        raise ValueError(f"env.name: unknown DMC task {name!r}; valid names are {sorted(DMC_TASKS)}") from None
