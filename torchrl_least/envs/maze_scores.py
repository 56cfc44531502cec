"""Scores of a maze end position beside the path-based one: the paper's L2 scale and the trap.

The path-based :func:`~torchrl_least.envs.normalized_score` measures progress along the maze; an
agent stuck in the dead end under the goal scores low on it. The paper's trapped vanilla agent
"maintains a 60 score", a figure that reads as straight-line (L2) progress, so
:func:`l2_score` gives that scale too: ``100 · clip(1 − d_L2(end, goal) / d_L2(start, goal), 0, 1)``
with the start and goal cells' centres. :func:`in_trap` names the dead end itself: free cells
that are close to the goal as the crow flies (under half the start's straight-line distance) but
far along the maze (at least half the start's path length). On the small maze these are the two
cells of row 3 under the goal's wall, where the L2 score is 60–65.
"""

from __future__ import annotations

import numpy as np

from torchrl_least.envs.pointmaze import DEAD_END_MAZES, cell_center, find_cell, path_steps, position_to_cell

__all__ = ["in_trap", "l2_score", "trap_cells"]


def l2_score(position, size: str) -> np.ndarray:
    """``100 · clip(1 − |end − goal| / |start − goal|, 0, 1)`` per ``(x, y)`` (straight-line distances).

    Examples:
        >>> l2_score([[2.0, 2.0], [-2.0, -2.0], [2.0, 0.0]], "small").round(1)
        array([100. ,   0. ,  64.6])
    """
    xy = np.asarray(position, dtype=np.float64)
    if xy.shape[-1:] != (2,):
        raise ValueError(f"position must have a last dimension of size 2, got shape {xy.shape}")
    goal = cell_center(size, find_cell(size, "g"))
    start = cell_center(size, find_cell(size, "r"))
    distance = np.linalg.norm(xy - goal, axis=-1)
    return 100.0 * np.clip(1.0 - distance / np.linalg.norm(start - goal), 0.0, 1.0)


def trap_cells(size: str) -> list[tuple[int, int]]:
    """The ``(row, col)`` of the maze's dead-end cells (module docstring).

    Examples:
        >>> trap_cells("small")
        [(3, 4), (3, 5)]
    """
    steps = path_steps(size)
    goal = cell_center(size, find_cell(size, "g"))
    start_cell = find_cell(size, "r")
    start_l2 = np.linalg.norm(cell_center(size, start_cell) - goal)
    start_path = steps[start_cell]
    cells = []
    for row, line in enumerate(DEAD_END_MAZES[size]):
        for col, cell in enumerate(line):
            if cell == 1 or steps[row, col] < 0:
                continue
            close = np.linalg.norm(cell_center(size, (row, col)) - goal) < 0.5 * start_l2
            if close and steps[row, col] >= 0.5 * start_path:
                cells.append((row, col))
    return cells


def in_trap(position, size: str) -> np.ndarray:
    """Whether each ``(x, y)`` lies in one of :func:`trap_cells` (bool array of the batch shape)."""
    cells = position_to_cell(size, position)
    trap = np.array(trap_cells(size)).reshape(-1, 2)
    return (cells[..., None, :] == trap).all(-1).any(-1)
