"""Dead-end PointMazes: the motivating example of the paper (§3.1, Appendix "Maze").

A 2-D force-actuated ball (gymnasium-robotics ``PointMaze``) starts in the bottom-left cell and
must reach the top-right cell. The greedy direction, straight at the goal, leads into long
dead-end branches that end a wall away from the goal; the real path first turns away from it.
Dense rewards from the Euclidean distance therefore pull an agent into the dead ends, which is the
sunk-cost situation LEAST is meant to cut short.

The training reward is the Euclidean (L2) one, as in the paper; the evaluation score
(:func:`normalized_score`) uses the shortest-path distance through the maze, so a dead end close
to the goal as the crow flies scores as poorly as it deserves.
"""

from __future__ import annotations

import contextlib
import os
import tempfile

import gymnasium
import numpy as np
import torch
from torchrl.data import Categorical
from torchrl.envs import (
    CatTensors,
    Compose,
    DoubleToFloat,
    EnvBase,
    GymWrapper,
    RenameTransform,
    StepCounter,
    TransformedEnv,
    default_info_dict_reader,
)

from torchrl_least.envs.maze_layouts import (  # re-exported: the names of this module before the split
    DEAD_END_MAZES,
    DEFAULT_MAX_EPISODE_STEPS,
    MAZE_SIZES,
    _check_size,
    cell_center,
    find_cell,
    maze_distance,
    normalized_score,
    path_steps,
    position_to_cell,
)

__all__ = [
    "DEAD_END_MAZES",
    "DEFAULT_MAX_EPISODE_STEPS",
    "DEFAULT_FRAME_SKIP",
    "GOAL_KEY",
    "GYM_ENV_ID",
    "MAZE_SIZES",
    "OBSERVATION_KEY",
    "POSITION_KEY",
    "REWARD_TYPES",
    "SUCCESS_KEY",
    "cell_center",
    "find_cell",
    "make_dead_end_pointmaze",
    "maze_distance",
    "normalized_score",
    "path_steps",
    "position_to_cell",
]

GYM_ENV_ID = "PointMaze_UMaze-v3"
"""The registered gymnasium-robotics id the mazes are built from (its ``maze_map`` is replaced)."""

OBSERVATION_KEY = "observation"
"""Flat float32 ``(6,)`` policy input: ball ``x, y, vx, vy`` then the goal's ``x, y``."""
POSITION_KEY = "position"
"""The ball's ``(x, y)`` (gymnasium's ``achieved_goal``), kept for final-position heatmaps."""
GOAL_KEY = "goal"
"""The goal's ``(x, y)`` (gymnasium's ``desired_goal``): the goal cell's centre plus reset noise."""
SUCCESS_KEY = "success"
"""``True`` where the ball is within gymnasium-robotics' success radius (0.45) of the goal."""

REWARD_TYPES = ("dense", "l2", "sparse")
"""With ``d`` the L2 distance to the goal: ``dense`` is gymnasium-robotics' ``exp(-d)``, ``l2`` is
``-d``, ``sparse`` is ``1[d <= 0.45]``; each summed over the ``frame_skip`` MuJoCo steps of an env step."""

DEFAULT_FRAME_SKIP = 10
"""MuJoCo steps (of 0.01 s) per env step: a 10 Hz control, so a few tens of steps cross a maze."""

class _NegativeDistanceReward(gymnasium.Wrapper):
    """Replaces the reward by ``-|achieved_goal - desired_goal|``: the L2 reward, sign flipped.

    Why: gymnasium-robotics' ``dense`` reward, ``exp(-d)``, is positive, so with an episode that
    terminates at the goal, hovering just outside the goal radius earns more than reaching it.
    """

    def step(self, action):
        """Steps the maze and swaps the reward for the negative L2 distance to the goal."""
        obs, _, terminated, truncated, info = self.env.step(action)
        reward = -float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        return obs, reward, terminated, truncated, info


class _SuccessArray(gymnasium.Wrapper):
    """Stores ``info["success"]`` as a ``(1,)`` bool array, the form TorchRL's info reader takes."""

    def reset(self, **kwargs):
        """Resets the maze and wraps the success flag."""
        obs, info = self.env.reset(**kwargs)
        return obs, self._wrap(info)

    def step(self, action):
        """Steps the maze and wraps the success flag."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._wrap(info)

    @staticmethod
    def _wrap(info: dict) -> dict:
        """A copy of ``info`` with the success flag as an array."""
        return {**info, SUCCESS_KEY: np.array([bool(info[SUCCESS_KEY])])}


def _check_positive_int(name: str, value) -> None:
    """Raises a ValueError naming ``name`` unless ``value`` is an int >= 1 (bools excluded)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")


def _check_args(size, max_episode_steps, reward_type, frame_skip) -> None:
    """Raises a ValueError naming the first bad argument of :func:`make_dead_end_pointmaze`."""
    _check_size(size)
    _check_positive_int("max_episode_steps", max_episode_steps)
    if reward_type not in REWARD_TYPES:
        raise ValueError(f"reward_type must be one of {list(REWARD_TYPES)}, got {reward_type!r}")
    _check_positive_int("frame_skip", frame_skip)


def _make_gym_env(size, reward_type, continuing_task, gym_steps, from_pixels) -> gymnasium.Env:
    """The gymnasium-robotics maze, its own time limit set beyond the TorchRL one."""
    import gymnasium_robotics

    gymnasium.register_envs(gymnasium_robotics)
    env = gymnasium.make(
        GYM_ENV_ID,
        maze_map=[list(row) for row in DEAD_END_MAZES[size]],
        reward_type="sparse" if reward_type == "sparse" else "dense",
        continuing_task=continuing_task,
        max_episode_steps=gym_steps,
        render_mode="rgb_array" if from_pixels else None,
    )
    _remove_maze_xml(env)
    return _SuccessArray(_NegativeDistanceReward(env) if reward_type == "l2" else env)


def _remove_maze_xml(env: gymnasium.Env) -> None:
    """Delete the MJCF file gymnasium-robotics wrote for this maze (it never does).

    ``Maze.make_maze`` saves every maze it builds as ``<tmp>/ant_maze<time>.xml`` and leaves it
    there; MuJoCo has compiled the model by now, so the file is no longer needed. Without
    this a test run leaves hundreds of files in the temp folder.
    """
    path = getattr(getattr(env.unwrapped, "point_env", None), "fullpath", None)
    if path and os.path.basename(path).startswith("ant_maze") and os.path.dirname(path) == tempfile.gettempdir():
        with contextlib.suppress(OSError):
            os.remove(path)


def make_dead_end_pointmaze(
    size: str = "medium",
    max_episode_steps: int | None = None,
    continuing_task: bool = False,
    reward_type: str = "dense",
    seed: int | None = None,
    device: str | torch.device = "cpu",
    from_pixels: bool = False,
    frame_skip: int = DEFAULT_FRAME_SKIP,
) -> EnvBase:
    """A TorchRL env of a dead-end PointMaze, start bottom-left, goal top-right.

    Built from gymnasium-robotics' ``PointMaze_UMaze-v3`` with the maze of
    :data:`DEAD_END_MAZES`. Start and goal are the fixed ``"r"`` and ``"g"`` cells; only
    gymnasium-robotics' uniform noise of ±0.25 per axis moves them at reset. Each env step applies
    the action for ``frame_skip`` MuJoCo steps of 0.01 s and sums their rewards. A
    :class:`~torchrl.envs.StepCounter` writes ``step_count`` and truncates the episode after
    ``max_episode_steps`` env steps (gymnasium's own time limit is set never to fire first).

    Keys: :data:`OBSERVATION_KEY` (float32 ``(6,)``: ball position and velocity, then the goal
    position; the goal makes the reward a function of the observation, its reset noise included),
    :data:`POSITION_KEY` and :data:`GOAL_KEY` (float32 ``(2,)``), :data:`SUCCESS_KEY` (bool
    ``(1,)``), ``step_count``, and ``pixels`` if ``from_pixels``.

    Args:
        size: ``"small"``, ``"medium"`` or ``"large"`` (see :data:`DEAD_END_MAZES`).
        max_episode_steps: the time limit in env steps; ``None`` takes
            :data:`DEFAULT_MAX_EPISODE_STEPS` of ``size`` (the paper uses 50).
        continuing_task: if ``False`` the episode terminates when the ball is within 0.45 of the
            goal; if ``True`` it runs to the time limit (the goal stays where it is).
        reward_type: one of :data:`REWARD_TYPES`. ``"dense"`` is gymnasium-robotics' ``exp(-d)``
            of the L2 distance ``d``; note that with ``continuing_task=False`` its optimum is to
            hover just outside the goal radius, which ``"l2"`` (``-d``) does not reward.
        seed: seeds the env (its reset noise) if given.
        device: the device of the TorchRL tensors.
        from_pixels: also return rendered ``pixels`` (needs a MuJoCo GL backend, e.g.
            ``MUJOCO_GL=egl``).
        frame_skip: MuJoCo steps per env step (action repeat); the ball moves at most
            ``0.05 * frame_skip`` cells per env step.

    Returns:
        A :class:`~torchrl.envs.TransformedEnv`.

    Raises:
        ValueError: on an unknown ``size`` or ``reward_type``, or a ``max_episode_steps`` or
            ``frame_skip`` below 1.

    Examples:
        >>> env = make_dead_end_pointmaze("small", max_episode_steps=5, seed=0)
        >>> rollout = env.rollout(10)
        >>> rollout["observation"].shape, rollout["next", "step_count"][-1].item()
        (torch.Size([5, 6]), 5)
        >>> bool(rollout["next", "truncated"][-1])
        True
    """
    if max_episode_steps is None:
        max_episode_steps = DEFAULT_MAX_EPISODE_STEPS[_check_size(size)]
    _check_args(size, max_episode_steps, reward_type, frame_skip)
    gym_steps = frame_skip * max_episode_steps + 1  # never reached: StepCounter truncates first
    gym_env = _make_gym_env(size, reward_type, continuing_task, gym_steps, from_pixels)
    base = GymWrapper(
        gym_env, frame_skip=frame_skip, from_pixels=from_pixels, pixels_only=False, device=device
    )
    success_spec = Categorical(2, (1,), dtype=torch.bool)
    base.set_info_dict_reader(default_info_dict_reader([SUCCESS_KEY], spec=[success_spec]))
    env = TransformedEnv(
        base,
        Compose(
            DoubleToFloat(),
            CatTensors(["observation", "desired_goal"], OBSERVATION_KEY, del_keys=False, sort=False),
            RenameTransform(in_keys=["achieved_goal", "desired_goal"], out_keys=[POSITION_KEY, GOAL_KEY]),
            StepCounter(max_episode_steps),
        ),
    )
    if seed is not None:
        env.set_seed(seed)
    return env
