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
import functools
import os
import tempfile
from collections import deque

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

_WALL, _FREE, _START, _GOAL = "#", ".", "S", "G"
_CELL_CODES = {_WALL: 1, _FREE: 0, _START: "r", _GOAL: "g"}

# Row 0 is the top of the maze (gymnasium-robotics' convention: +y is up, +x is right).
_ASCII_MAZES = {
    # Greedy: right, up the shaft at column 3, right along row 3 into the pocket under the goal.
    # Real path: left along row 3, up column 1, right along row 1.
    "small": (
        "#######",
        "#....G#",
        "#.#####",
        "#.....#",
        "###.#.#",
        "#S..#.#",
        "#######",
    ),
    # Greedy: staircase up to column 3, up to row 3, right into the pocket under the goal; two
    # long arms hang below that corridor. Real path: left along row 4, up column 1, along row 1.
    "medium": (
        "#########",
        "#......G#",
        "#.#######",
        "#.#.....#",
        "#...#.#.#",
        "###.#.#.#",
        "##..#.#.#",
        "#S.##.#.#",
        "#########",
    ),
    # Two traps. Greedy: up column 3 to row 3, right into the pocket at (3, 5), the head of a long
    # snake of dead ends. Real path: left along row 7, up column 1, right along row 1 to the second
    # pocket at (1, 7), next to the goal; from there down column 7, right, up column 9.
    "large": (
        "###########",
        "#.......#G#",
        "#.#####.#.#",
        "#.#...#.#.#",
        "#.#.#.#.#.#",
        "#.#.#.#...#",
        "#.#.#.#####",
        "#...#.....#",
        "###.#####.#",
        "#S..#.....#",
        "###########",
    ),
}

DEAD_END_MAZES: dict[str, list[list[int | str]]] = {
    size: [[_CELL_CODES[char] for char in row] for row in rows] for size, rows in _ASCII_MAZES.items()
}
"""The gymnasium-robotics ``maze_map`` of each size: 1 wall, 0 free, ``"r"`` start, ``"g"`` goal.

Each is walled all round, so every free cell has four neighbours inside the map.
"""

MAZE_SIZES = tuple(DEAD_END_MAZES)

DEFAULT_MAX_EPISODE_STEPS = {"small": 50, "medium": 50, "large": 100}
"""Time limit per size, in env steps: the paper's 50, doubled for the large maze's 28-cell path.

At :data:`DEFAULT_FRAME_SKIP` a path-following controller needs about 2 steps per cell of the
shortest path (12, 16 and 28 cells): some 28, 37 and 62 steps.
"""

_STEPS = ((-1, 0), (1, 0), (0, -1), (0, 1))


def _check_size(size: str) -> str:
    """Returns ``size`` if it names a maze, else raises a ValueError listing the valid names."""
    if size not in DEAD_END_MAZES:
        raise ValueError(f"size must be one of {list(MAZE_SIZES)}, got {size!r}")
    return size


def find_cell(size: str, code: str) -> tuple[int, int]:
    """The ``(row, col)`` of the unique cell marked ``code`` (``"r"`` start, ``"g"`` goal)."""
    maze = DEAD_END_MAZES[_check_size(size)]
    cells = [(i, j) for i, row in enumerate(maze) for j, value in enumerate(row) if value == code]
    if len(cells) != 1:
        raise ValueError(f"code must mark exactly one cell of the {size!r} maze, got {code!r}")
    return cells[0]


def cell_center(size: str, cell: tuple[int, int]) -> np.ndarray:
    """The ``(x, y)`` centre of ``cell = (row, col)``, as gymnasium-robotics places it (unit cells)."""
    maze = DEAD_END_MAZES[_check_size(size)]
    rows, cols = len(maze), len(maze[0])
    return np.array([cell[1] + 0.5 - cols / 2, rows / 2 - cell[0] - 0.5])


def position_to_cell(size: str, position) -> np.ndarray:
    """The integer ``(row, col)`` of the cell holding each ``(x, y)``; shape ``(*batch, 2)``."""
    maze = DEAD_END_MAZES[_check_size(size)]
    rows, cols = len(maze), len(maze[0])
    xy = np.asarray(position, dtype=np.float64)
    row = np.floor(rows / 2 - xy[..., 1]).astype(np.int64).clip(0, rows - 1)
    col = np.floor(xy[..., 0] + cols / 2).astype(np.int64).clip(0, cols - 1)
    return np.stack([row, col], axis=-1)


@functools.cache
def _path_steps(size: str) -> np.ndarray:
    """BFS from the goal cell: steps to the goal per cell, -1 on walls and unreachable cells."""
    maze = DEAD_END_MAZES[size]
    steps = np.full((len(maze), len(maze[0])), -1, dtype=np.int64)
    goal = find_cell(size, "g")
    steps[goal] = 0
    queue = deque([goal])
    while queue:
        i, j = queue.popleft()
        for di, dj in _STEPS:
            n = (i + di, j + dj)
            if maze[n[0]][n[1]] != 1 and steps[n] < 0:
                steps[n] = steps[i, j] + 1
                queue.append(n)
    steps.setflags(write=False)
    return steps


def path_steps(size: str) -> np.ndarray:
    """Cells to the goal along the shortest path through the maze (BFS), per cell; -1 on walls.

    Args:
        size: one of :data:`MAZE_SIZES`.

    Returns:
        A read-only ``(rows, cols)`` int64 array; 0 on the goal cell.
    """
    return _path_steps(_check_size(size))


@functools.cache
def _next_centers(size: str) -> np.ndarray:
    """Per cell, the centres of its neighbours one step closer to the goal, padded with NaN."""
    steps = _path_steps(size)
    centers = np.full((*steps.shape, len(_STEPS), 2), np.nan)
    for i, j in np.argwhere(steps > 0):
        for k, (di, dj) in enumerate(_STEPS):
            if steps[i + di, j + dj] == steps[i, j] - 1:  # in the map: the mazes are walled all round
                centers[i, j, k] = cell_center(size, (i + di, j + dj))
    centers.setflags(write=False)
    return centers


def _nearest_free_cell(size: str, xy: np.ndarray) -> np.ndarray:
    """The free cell whose centre is closest to each ``(x, y)``: for points on or in a wall."""
    steps = _path_steps(size)
    free = np.argwhere(steps >= 0)
    centers = np.stack([cell_center(size, tuple(cell)) for cell in free])
    nearest = np.linalg.norm(xy[..., None, :] - centers, axis=-1).argmin(axis=-1)
    return free[nearest]


def maze_distance(position, size: str) -> torch.Tensor:
    """Shortest-path distance through the maze from each ``(x, y)`` to the goal cell's centre.

    Why: the Euclidean distance calls a dead end one wall away from the goal "close"; this one
    counts the way round. For a point ``p`` in free cell ``c`` that is ``n(c)`` BFS steps from the
    goal cell (unit cells)::

        d(p) = |p - centre(goal)|                                   if c is the goal cell
        d(p) = (n(c) - 1) + min_m |p - centre(m)|                   otherwise,

    with ``m`` over the neighbours of ``c`` one step closer to the goal: the way to the next cell
    of the path, then the path's length from there. At a cell's centre ``d = n(c)``. A point that
    falls in a wall cell (the ball touching a wall) is assigned the nearest free cell.

    Args:
        position: ``(*batch, 2)`` positions (tensor, array or nested sequence).
        size: one of :data:`MAZE_SIZES`.

    Returns:
        A float32 tensor of shape ``(*batch,)``.
    """
    _check_size(size)
    xy = torch.as_tensor(position, dtype=torch.float64).cpu().numpy()
    if xy.shape[-1:] != (2,):
        raise ValueError(f"position must have a last dimension of size 2, got shape {tuple(xy.shape)}")
    batch, xy = xy.shape[:-1], xy.reshape(-1, 2)
    steps = _path_steps(size)
    cell = position_to_cell(size, xy)
    in_wall = steps[cell[:, 0], cell[:, 1]] < 0
    if in_wall.any():
        cell[in_wall] = _nearest_free_cell(size, xy[in_wall])
    n = steps[cell[:, 0], cell[:, 1]]
    next_centers = _next_centers(size)[cell[:, 0], cell[:, 1]]
    to_next = np.linalg.norm(xy[:, None, :] - next_centers, axis=-1)
    on_path = n - 1 + np.nanmin(np.where(n[:, None] == 0, 0.0, to_next), axis=-1)
    to_goal = np.linalg.norm(xy - cell_center(size, find_cell(size, "g")), axis=-1)
    distance = np.where(n == 0, to_goal, on_path)
    return torch.as_tensor(distance.reshape(batch), dtype=torch.float32)


def normalized_score(final_distance, size: str) -> torch.Tensor:
    """The paper's 0–100 score of an episode from the ball's final maze distance to the goal.

    ``score = 100 * clip(1 - d_final / d_start, 0, 1)``, with ``d`` the shortest-path distance of
    :func:`maze_distance` and ``d_start`` its value at the start cell's centre (the BFS path
    length, in cells). 100 at the goal, 0 at the start or anywhere at least as far away.

    Args:
        final_distance: ``maze_distance`` of the final positions (tensor, array or float), >= 0.
        size: one of :data:`MAZE_SIZES`.

    Returns:
        A float32 tensor of the same shape.

    Examples:
        >>> normalized_score([0.0, 8.0, 16.0, 30.0], "medium")
        tensor([100.,  50.,   0.,   0.])
    """
    start = float(path_steps(size)[find_cell(size, "r")])
    distance = torch.as_tensor(final_distance, dtype=torch.float32)
    if (distance < 0).any():
        raise ValueError(f"final_distance must be >= 0, got {distance.min().item()}")
    return 100.0 * (1.0 - distance / start).clamp(0.0, 1.0)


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
