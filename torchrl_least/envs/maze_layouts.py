"""The dead-end mazes' layouts and geometry: cells, shortest paths through the maze, and the path score.

Pure NumPy / torch on ``(x, y)`` positions, apart from the gymnasium wrapper
(:mod:`torchrl_least.envs.pointmaze`), so the report and the analysis read them without building an env.
"""

from __future__ import annotations

import functools
from collections import deque

import numpy as np
import torch

__all__ = [
    "DEAD_END_MAZES",
    "DEFAULT_MAX_EPISODE_STEPS",
    "MAZE_SIZES",
    "cell_center",
    "find_cell",
    "maze_distance",
    "normalized_score",
    "path_steps",
    "position_to_cell",
]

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
