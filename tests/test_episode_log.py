"""train_episodes.csv: one row per finished training episode, in order, resumable."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_least import LEAST_KEYS
from torchrl_least.training import TRAIN_EPISODES_FILE, TrainingEpisodeLog, read_train_episodes


def make_batch(done, step_count, stopped=None, position=None, terminated=None) -> TensorDict:
    """A collector batch of shape ``done.shape`` (``(time,)`` or ``(envs, time)``) with the keys the log reads."""
    done = torch.as_tensor(done, dtype=torch.bool)
    shape = done.shape
    next_td = {
        "done": done.unsqueeze(-1),
        "terminated": (torch.zeros(shape, dtype=torch.bool) if terminated is None
                       else torch.as_tensor(terminated)).unsqueeze(-1),
        "step_count": torch.as_tensor(step_count).unsqueeze(-1),
        "episode_reward": -torch.as_tensor(step_count, dtype=torch.float32).unsqueeze(-1),
    }
    if stopped is not None:
        next_td[LEAST_KEYS.stopped] = torch.as_tensor(stopped, dtype=torch.bool).unsqueeze(-1)
    if position is not None:
        next_td["position"] = torch.as_tensor(position, dtype=torch.float32)
    return TensorDict({"next": TensorDict(next_td, shape)}, shape)


def test_rows_come_time_major_with_their_env_cut_and_position(tmp_path):
    # two envs, four steps: env 1 is cut at time 1 (step 2), env 0 ends at time 3 (step 4), env 1 terminates at 3
    done = [[False, False, False, True], [False, True, False, True]]
    steps = [[1, 2, 3, 4], [1, 2, 1, 2]]
    stopped = [[False] * 4, [False, True, False, False]]
    terminated = [[False] * 4, [False, False, False, True]]
    position = torch.arange(16, dtype=torch.float32).reshape(2, 4, 2)
    log = TrainingEpisodeLog(tmp_path)
    assert log.update(make_batch(done, steps, stopped, position, terminated), frames=8) == 3
    rows = read_train_episodes(tmp_path)
    assert rows["env"].tolist() == [1, 0, 1]  # in the order they ended: time 1, then time 3 (env 0, env 1)
    assert rows["length"].tolist() == [2, 4, 2]
    assert rows["cut"].tolist() == [True, False, False]
    assert rows["terminated"].tolist() == [False, False, True]
    assert rows["return"].tolist() == [-2.0, -4.0, -2.0]
    np.testing.assert_array_equal(np.stack([rows["x"], rows["y"]], 1), [[10, 11], [6, 7], [14, 15]])
    assert rows["frames"].tolist() == [8, 8, 8]


def test_a_vanilla_run_without_positions_logs_no_cuts_and_empty_positions(tmp_path):
    log = TrainingEpisodeLog(tmp_path)
    assert log.update(make_batch([False, True, False], [1, 2, 1]), frames=3) == 1
    assert log.update(make_batch([False, False, False], [2, 3, 4]), frames=6) == 0
    rows = read_train_episodes(tmp_path)
    assert rows["cut"].tolist() == [False] and np.isnan(rows["x"]).all() and np.isnan(rows["y"]).all()


def test_resume_drops_the_rows_after_the_checkpoint_and_a_fresh_start_removes_them(tmp_path):
    log = TrainingEpisodeLog(tmp_path)
    for frames in (100, 200, 300):
        log.update(make_batch([True], [frames // 100]), frames=frames)
    resumed = TrainingEpisodeLog(tmp_path, frames_done=200)  # resumed from the 200-frame checkpoint
    assert read_train_episodes(tmp_path)["frames"].tolist() == [100, 200, 300]  # untouched until it runs
    resumed.update(make_batch([True], [4]), frames=250)
    assert read_train_episodes(tmp_path)["frames"].tolist() == [100, 200, 250]
    TrainingEpisodeLog(tmp_path, frames_done=0).update(make_batch([False], [1]), frames=50)
    assert not (tmp_path / TRAIN_EPISODES_FILE).exists() and read_train_episodes(tmp_path) is None


def test_no_log_dir_is_a_no_op_and_bad_frames_are_refused(tmp_path):
    assert TrainingEpisodeLog(None).update(make_batch([True], [1]), frames=1) == 0
    with pytest.raises(ValueError, match="frames_done"):
        TrainingEpisodeLog(tmp_path, frames_done=-1)
