"""Tests of the dead-end PointMazes: layouts, specs, the trap, the score and argument checks."""

from __future__ import annotations

import functools
import os

import numpy as np
import pytest
import torch
from tensordict import TensorDictBase
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_least.envs import (
    DEAD_END_MAZES,
    DEFAULT_FRAME_SKIP,
    DEFAULT_MAX_EPISODE_STEPS,
    GOAL_KEY,
    MAZE_SIZES,
    OBSERVATION_KEY,
    POSITION_KEY,
    REWARD_TYPES,
    SUCCESS_KEY,
    cell_center,
    find_cell,
    make_dead_end_pointmaze,
    maze_distance,
    normalized_score,
    path_steps,
    position_to_cell,
)

# The dead-end corridor the greedy controller slides into and stays in, per maze: it ends one wall
# under the goal (small, medium) or below-left of it (large); the ball rests or rocks in it.
TRAP_CELLS = {
    "small": {(3, 4), (3, 5)},
    "medium": {(3, 4), (3, 5), (3, 6), (3, 7)},
    "large": {(3, 4), (3, 5)},
}
SEEDS = (0, 1, 2)


def greedy_policy(td: TensorDictBase) -> TensorDictBase:
    """Pushes straight at the goal, walls ignored: the clipped unit vector towards it."""
    direction = td[GOAL_KEY] - td[POSITION_KEY]
    td["action"] = (direction / direction.norm()).clamp(-1.0, 1.0)
    return td


def _neighbours(cell: tuple[int, int]) -> list[tuple[int, int]]:
    """The four cells next to ``cell``."""
    return [(cell[0] + di, cell[1] + dj) for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1))]


def make_path_policy(size: str, gain: float = 2.0, damping: float = 0.3):
    """A PD controller towards the next cell of the BFS shortest path, then onto the goal itself."""
    steps = path_steps(size)

    def next_cell(cell: tuple[int, int]) -> tuple[int, int]:
        return next(n for n in _neighbours(cell) if steps[n] == steps[cell] - 1)

    def policy(td: TensorDictBase) -> TensorDictBase:
        position, velocity = td[POSITION_KEY].numpy(), td[OBSERVATION_KEY][2:4].numpy()
        cell = tuple(position_to_cell(size, position).tolist())
        target = td[GOAL_KEY].numpy() if steps[cell] == 0 else cell_center(size, next_cell(cell))
        action = gain * (target - position) - damping * velocity
        td["action"] = torch.as_tensor(action, dtype=torch.float32).clamp(-1.0, 1.0)
        return td

    return policy


def shortest_path(size: str) -> list[tuple[int, int]]:
    """The cells of the BFS shortest path, start to goal."""
    steps = path_steps(size)
    cell, path = find_cell(size, "r"), [find_cell(size, "r")]
    while steps[cell] > 0:
        cell = next(n for n in _neighbours(cell) if steps[n] == steps[cell] - 1)
        path.append(cell)
    return path


def run_episode(size: str, policy, seed: int, **kwargs) -> TensorDictBase:
    """One episode of ``policy`` in a fresh, seeded maze, up to its time limit."""
    env = make_dead_end_pointmaze(size, seed=seed, **kwargs)
    return env.rollout(10_000, policy=policy)


def final_cell(rollout: TensorDictBase, size: str) -> tuple[int, int]:
    """The maze cell the episode ended in."""
    return tuple(position_to_cell(size, rollout["next", POSITION_KEY][-1].numpy()).tolist())


# --- layouts -----------------------------------------------------------------------------------


@pytest.mark.parametrize("size", MAZE_SIZES)
def test_start_bottom_left_goal_top_right(size):
    maze = np.array(DEAD_END_MAZES[size], dtype=object)
    rows, cols = maze.shape
    assert find_cell(size, "r") == (rows - 2, 1)
    assert find_cell(size, "g") == (1, cols - 2)
    border = np.concatenate([maze[0], maze[-1], maze[:, 0], maze[:, -1]])
    assert (border == 1).all()
    start, goal = cell_center(size, find_cell(size, "r")), cell_center(size, find_cell(size, "g"))
    assert start[0] < 0 < goal[0] and start[1] < 0 < goal[1]


@pytest.mark.parametrize("size", MAZE_SIZES)
def test_maze_is_connected_and_the_path_is_long(size):
    maze = np.array(DEAD_END_MAZES[size], dtype=object)
    steps = path_steps(size)
    free = maze != 1
    assert (steps[free] >= 0).all(), "every free cell must be reachable from the goal"
    assert (steps[~free] == -1).all()
    start = find_cell(size, "r")
    manhattan = abs(start[0] - 1) + abs(start[1] - (maze.shape[1] - 2))
    assert steps[start] > manhattan, "the real path must detour, away from the goal"


@pytest.mark.parametrize("size", MAZE_SIZES)
def test_check_env_specs_and_keys(size):
    env = make_dead_end_pointmaze(size, max_episode_steps=4, seed=0)
    check_env_specs(env)
    rollout = env.rollout(10)
    assert rollout.batch_size == (4,)
    assert rollout[OBSERVATION_KEY].dtype == torch.float32
    assert rollout[OBSERVATION_KEY].shape == (4, 6)
    torch.testing.assert_close(rollout[OBSERVATION_KEY][:, :2], rollout[POSITION_KEY])
    torch.testing.assert_close(rollout[OBSERVATION_KEY][:, 4:], rollout[GOAL_KEY])
    assert rollout["next", "step_count"].squeeze(-1).tolist() == [1, 2, 3, 4]
    assert rollout["next", "truncated"].squeeze(-1).tolist() == [False, False, False, True]
    assert not rollout["next", "terminated"].any()
    assert rollout["next", SUCCESS_KEY].dtype == torch.bool


def test_check_env_specs_batched():
    env = SerialEnv(2, functools.partial(make_dead_end_pointmaze, "small", max_episode_steps=3))
    env.set_seed(0)
    check_env_specs(env)
    assert env.rollout(5).batch_size == (2, 3)


@pytest.mark.skipif(os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"), reason="needs a headless MuJoCo GL")
def test_from_pixels_adds_rendered_frames():
    env = make_dead_end_pointmaze("small", max_episode_steps=2, seed=0, from_pixels=True)
    check_env_specs(env)
    rollout = env.rollout(2)
    assert rollout["pixels"].dtype == torch.uint8 and rollout["pixels"].shape[-1] == 3
    assert rollout[OBSERVATION_KEY].shape == (2, 6)


@pytest.mark.parametrize("size", MAZE_SIZES)
def test_start_and_goal_are_fixed_cells_up_to_reset_noise(size):
    env = make_dead_end_pointmaze(size, seed=0)
    start, goal = cell_center(size, find_cell(size, "r")), cell_center(size, find_cell(size, "g"))
    resets = [env.reset() for _ in range(5)]
    for td in resets:
        assert np.abs(td[POSITION_KEY].numpy() - start).max() <= 0.25 + 1e-6
        assert np.abs(td[GOAL_KEY].numpy() - goal).max() <= 0.25 + 1e-6
        assert td[OBSERVATION_KEY][2:4].abs().max() == 0.0
    assert len({tuple(td[POSITION_KEY].tolist()) for td in resets}) > 1, "the reset noise is kept"


def test_seed_makes_resets_reproducible():
    first = make_dead_end_pointmaze("small", seed=3).reset()
    again = make_dead_end_pointmaze("small", seed=3).reset()
    other = make_dead_end_pointmaze("small", seed=4).reset()
    torch.testing.assert_close(first[POSITION_KEY], again[POSITION_KEY])
    assert not torch.equal(first[POSITION_KEY], other[POSITION_KEY])


# --- the trap ----------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("size", MAZE_SIZES)
def test_greedy_controller_ends_in_a_dead_end(size, seed):
    rollout = run_episode(size, greedy_policy, seed)
    assert len(rollout) == DEFAULT_MAX_EPISODE_STEPS[size], "greedy must never reach the goal"
    assert not rollout["next", SUCCESS_KEY].any()
    assert final_cell(rollout, size) in TRAP_CELLS[size]
    assert final_cell(rollout, size) not in shortest_path(size), "a dead end is off the real path"
    start, end = rollout[POSITION_KEY][0], rollout["next", POSITION_KEY][-1]
    goal = rollout[GOAL_KEY][0]
    assert (end - goal).norm() < 0.5 * (start - goal).norm(), "the dead end must look close to the goal"
    assert (end - goal).norm() > 1.0
    assert normalized_score(maze_distance(end, size), size) < 30.0


PATH_FOLLOWER_STEPS = {"small": (22, 30), "medium": (30, 38), "large": (55, 66)}
PATH_FOLLOWER_MIN_SCORE = {"small": 94.0, "medium": 95.0, "large": 97.0}


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("size", MAZE_SIZES)
def test_path_following_controller_reaches_the_goal(size, seed):
    rollout = run_episode(size, make_path_policy(size), seed)
    assert len(rollout) < DEFAULT_MAX_EPISODE_STEPS[size], "the default time limit must leave a margin"
    # Measured (seeds 0-2): small 25-27 steps, score 95.5-98.4; medium 33-35, 96.9-98.7; large 59-62,
    # 98.4-99.3. The bounds leave a few steps and points for the reset noise.
    low, high = PATH_FOLLOWER_STEPS[size]
    assert low <= len(rollout) <= high
    assert rollout["next", "terminated"][-1].item() and rollout["next", SUCCESS_KEY][-1].item()
    assert not rollout["next", "truncated"].any()
    end = rollout["next", POSITION_KEY][-1]
    assert final_cell(rollout, size) in {find_cell(size, "g"), *_neighbours(find_cell(size, "g"))}
    assert normalized_score(maze_distance(end, size), size) > PATH_FOLLOWER_MIN_SCORE[size]


def test_large_maze_traps_greedy_again_after_the_first_detour():
    size, follow_path = "large", make_path_policy("large")

    def detour_then_greedy(td: TensorDictBase) -> TensorDictBase:
        cell = tuple(position_to_cell(size, td[POSITION_KEY].numpy()).tolist())
        detour_then_greedy.greedy |= cell == (2, 1)  # up column 1, past the first trap
        return greedy_policy(td) if detour_then_greedy.greedy else follow_path(td)

    detour_then_greedy.greedy = False
    rollout = run_episode(size, detour_then_greedy, 0)
    assert len(rollout) == DEFAULT_MAX_EPISODE_STEPS[size] and not rollout["next", SUCCESS_KEY].any()
    assert final_cell(rollout, size) in {(1, 7), (2, 7)}  # the pocket beside the goal, a wall between
    score = normalized_score(maze_distance(rollout["next", POSITION_KEY][-1], size), size)
    assert 40.0 < score < 80.0


def test_continuing_task_keeps_the_ball_at_the_goal_until_the_time_limit():
    rollout = run_episode("small", make_path_policy("small"), 0, continuing_task=True, max_episode_steps=45)
    assert len(rollout) == 45
    assert not rollout["next", "terminated"].any() and rollout["next", "truncated"][-1].item()
    assert rollout["next", SUCCESS_KEY][-10:].all()


# --- rewards -----------------------------------------------------------------------------------


def test_reward_types_follow_the_l2_distance():
    rollouts = {kind: run_episode("small", greedy_policy, 0, reward_type=kind) for kind in REWARD_TYPES}
    dense, l2 = rollouts["dense"]["next", "reward"], rollouts["l2"]["next", "reward"]
    distance = (rollouts["l2"]["next", POSITION_KEY] - rollouts["l2"][GOAL_KEY]).norm(dim=-1, keepdim=True)
    assert (l2 < 0).all() and (dense > 0).all() and (dense <= DEFAULT_FRAME_SKIP).all()
    # the reward sums the skipped frames; the last frame's distance sets the scale
    torch.testing.assert_close(l2[-5:], -DEFAULT_FRAME_SKIP * distance[-5:], rtol=1e-2, atol=1e-2)
    expected_dense = DEFAULT_FRAME_SKIP * torch.exp(-distance[-5:])
    torch.testing.assert_close(dense[-5:], expected_dense, rtol=1e-2, atol=1e-3)
    assert (rollouts["sparse"]["next", "reward"] == 0).all()
    assert dense[-1] > dense[0] and l2[-1] > l2[0], "greedy gets closer as the crow flies"


# --- score and distance ------------------------------------------------------------------------


@pytest.mark.parametrize("size", MAZE_SIZES)
def test_maze_distance_at_cell_centres_is_the_bfs_path_length(size):
    steps = path_steps(size)
    cells = np.argwhere(steps >= 0)
    centres = np.stack([cell_center(size, tuple(cell)) for cell in cells])
    distance = maze_distance(centres, size)
    assert distance.shape == (len(cells),)
    torch.testing.assert_close(distance, torch.as_tensor(steps[steps >= 0], dtype=torch.float32))


@pytest.mark.parametrize("size", MAZE_SIZES)
def test_normalized_score_known_values(size):
    start, goal = find_cell(size, "r"), find_cell(size, "g")
    length = float(path_steps(size)[start])
    assert normalized_score(0.0, size).item() == 100.0
    assert normalized_score(maze_distance(cell_center(size, goal), size), size).item() == 100.0
    assert normalized_score(maze_distance(cell_center(size, start), size), size).item() == 0.0
    assert normalized_score(length / 4, size).item() == pytest.approx(75.0)
    assert normalized_score(2 * length, size).item() == 0.0


@pytest.mark.parametrize("size", MAZE_SIZES)
def test_normalized_score_rises_along_the_shortest_path(size):
    path = shortest_path(size)
    centres = [cell_center(size, c) for c in path]
    # each centre, then the halfway point to the next one, so the continuous part is exercised too
    points = [p for a, b in zip(centres[:-1], centres[1:]) for p in (a, (a + b) / 2)] + [centres[-1]]
    scores = normalized_score(maze_distance(np.stack(points), size), size)
    assert scores[0] == 0.0 and scores[-1] == 100.0
    assert (scores.diff() > 0).all()


def test_dead_end_scores_by_path_not_as_the_crow_flies():
    below_goal = cell_center("medium", (3, 7))  # one wall under the goal
    start = cell_center("medium", find_cell("medium", "r"))
    goal = cell_center("medium", find_cell("medium", "g"))
    assert np.linalg.norm(below_goal - goal) < 0.3 * np.linalg.norm(start - goal)
    assert normalized_score(maze_distance(below_goal, "medium"), "medium").item() == 0.0


def test_maze_distance_keeps_batch_shape_and_handles_walls():
    centre = cell_center("medium", find_cell("medium", "g"))
    batch = torch.as_tensor(np.broadcast_to(centre, (3, 4, 2)).copy())
    assert maze_distance(batch, "medium").shape == (3, 4)
    assert maze_distance(centre, "medium").shape == ()
    # a point inside the wall above the goal counts as the goal cell
    in_wall = centre + np.array([0.0, 0.55])
    assert maze_distance(in_wall, "medium").item() == pytest.approx(0.55, abs=1e-5)


# --- argument checks ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"size": "huge"}, "size"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
        ({"max_episode_steps": -5}, "max_episode_steps"),
        ({"max_episode_steps": 2.5}, "max_episode_steps"),
        ({"max_episode_steps": True}, "max_episode_steps"),
        ({"reward_type": "shaped"}, "reward_type"),
        ({"frame_skip": 0}, "frame_skip"),
    ],
)
def test_bad_factory_arguments_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        make_dead_end_pointmaze(**kwargs)


def test_unknown_size_lists_the_valid_ones():
    with pytest.raises(ValueError, match="small.*medium.*large"):
        make_dead_end_pointmaze("tiny")
    with pytest.raises(ValueError, match="size"):
        normalized_score(1.0, "tiny")
    with pytest.raises(ValueError, match="size"):
        maze_distance([0.0, 0.0], "tiny")


def test_bad_score_and_distance_inputs_raise():
    with pytest.raises(ValueError, match="final_distance"):
        normalized_score(-1.0, "small")
    with pytest.raises(ValueError, match="position"):
        maze_distance([0.0, 0.0, 0.0], "small")


def test_building_a_maze_leaves_no_file_in_the_temp_folder():
    import glob
    import tempfile

    pattern = f"{tempfile.gettempdir()}/ant_maze*.xml"
    before = set(glob.glob(pattern))
    env = make_dead_end_pointmaze("small", seed=0)
    env.rollout(3)  # the compiled model still works without its file
    env.close()
    assert set(glob.glob(pattern)) - before == set()


def test_l2_score_and_the_trap_against_the_layout():
    """The L2 score is straight-line progress; the trap is the dead end the greedy walk ends in."""
    import numpy as np

    from torchrl_least.envs import cell_center
    from torchrl_least.envs.maze_scores import in_trap, l2_score, trap_cells

    start, goal = np.array([-2.0, -2.0]), np.array([2.0, 2.0])  # the small maze's S and G centres
    points = np.array([[2.0, 2.0], [-2.0, -2.0], [2.0, 0.0], [0.0, 0.0], [-2.0, 2.0], [5.0, -5.0]])
    expected = 100 * np.clip(1 - np.linalg.norm(points - goal, axis=1) / np.linalg.norm(start - goal), 0, 1)
    np.testing.assert_allclose(l2_score(points, "small"), expected)
    assert l2_score(points, "small")[-1] == 0.0  # farther than the start: clipped at 0
    # the pocket under the goal's wall: 60-65 on the L2 scale, the paper's "maintains a 60 score"
    pocket = np.array([cell_center("small", cell) for cell in trap_cells("small")])
    assert trap_cells("small") == [(3, 4), (3, 5)] and (l2_score(pocket, "small").round() == [60, 65]).all()
    assert in_trap(pocket, "small").all() and not in_trap(np.stack([start, goal]), "small").any()
    assert in_trap(np.zeros((3, 4, 2)), "small").shape == (3, 4)
    with pytest.raises(ValueError, match="last dimension of size 2"):
        l2_score([1.0, 2.0, 3.0], "small")
