"""benchmarks/breakdown.py: py-spy's samples parsed, filed under the right concern, and turned into ms per frame.

No timing is asserted: the figures live in benchmarks/README.md.
"""

from __future__ import annotations

import inspect
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import breakdown  # noqa: E402
import plain_loop  # noqa: E402
from breakdown import Frame  # noqa: E402

TD3 = ROOT / "recipes" / "td3_least.py"


def _frame(file: str, line: int = 1, function: str = "f") -> Frame:
    return Frame(function, file, line)


def test_raw_lines_parse_into_stack_counts():
    text = ("<module> (td3_least.py:231);main (td3_least.py:201);sample (torchrl/data/replay_buffers/rb.py:10) 7\n"
            "<module> (td3_least.py:231);main (td3_least.py:201) 2\n"
            "(:0) 1\n"
            "<module> (td3_least.py:231);main (td3_least.py:201) 3\n")
    stacks = breakdown.parse_raw(text)
    assert stacks[(Frame("<module>", "td3_least.py", 231), Frame("main", "td3_least.py", 201))] == 5
    assert sum(stacks.values()) == 13 and len(stacks) == 3
    assert (Frame("(:0)", "", 0),) in stacks  # a frame without file and line is kept, not guessed
    with pytest.raises(ValueError, match="no sample count"):
        breakdown.parse_raw("main (x.py:1)\n")


@pytest.mark.parametrize("recipe", ["td3_least.py", "sac_least.py"])
def test_the_recipes_have_one_replay_write_line_and_one_sample_for_update_line(recipe):
    lines = breakdown.recipe_lines(ROOT / "recipes" / recipe)
    text = (ROOT / "recipes" / recipe).read_text().splitlines()
    assert "replay_buffer.extend(" in text[lines["write"] - 1]
    assert "update(replay_buffer.sample()" in text[lines["update"] - 1]


def test_a_recipe_without_the_lines_is_refused(tmp_path):
    recipe = tmp_path / "mine.py"
    recipe.write_text("replay_buffer.extend(batch)\n")
    with pytest.raises(ValueError, match="mine.py: expected one line with 'update"):
        breakdown.recipe_lines(recipe)


def test_each_sample_goes_to_the_innermost_of_our_concerns():
    rules = breakdown.ours_rules(TD3)
    lines = breakdown.recipe_lines(TD3)
    main = _frame("td3_least.py", 186, "main")  # the collector loop
    update_line = _frame("td3_least.py", lines["update"], "main")
    envs, collector = _frame("torchrl/envs/common.py"), _frame("torchrl/collectors/_single.py")
    cases = {
        "LEAST value hook": (main, collector, envs, _frame("torchrl_least/transforms/least.py"),
                             _frame("torchrl_least/modules/value_hook.py"), _frame("torch/nn/functional.py")),
        "LEAST transform": (main, collector, envs, _frame("torchrl_least/transforms/least.py")),
        "env step (gymnasium + MuJoCo)": (main, collector, envs, _frame("gymnasium/wrappers/common.py")),
        "replay sample": (update_line, _frame("torchrl/data/replay_buffers/replay_buffers.py", 5, "sample")),
        "replay write": (_frame("td3_least.py", lines["write"], "main"), _frame("tensordict/base.py")),
        "update": (update_line, _frame("td3_least.py", 104, "make_update.<locals>.update"), _frame("torch/optim/adam.py")),
        "policy forward": (main, collector, _frame("tensordict/nn/common.py"), _frame("torchrl_least/modules/noise.py")),
        "TorchRL env wrapper + transforms": (main, collector, envs, _frame("torchrl/envs/transforms/transforms.py")),
        "collector + tensordict glue": (main, collector, _frame("tensordict/_td.py")),
        "bookkeeping (metrics, logs, tqdm)": (_frame("td3_least.py", 191), _frame("torchrl_least/training/batch_metrics.py")),
        "other": (_frame("td3_least.py", 10), _frame("torch/serialization.py")),
    }
    counts = breakdown.categorise(Counter({stack: 1 for stack in cases.values()}), rules)
    assert counts == Counter({name: 1 for name in cases})


def _line_in(function) -> int:
    return inspect.getsourcelines(inspect.unwrap(function))[1] + 1


def test_the_plain_loops_samples_go_by_the_function_they_are_in():
    """``act`` runs under ``torch.no_grad``: its frames are found by the loop's own lines, not the wrapper's."""
    train = _frame("plain_loop.py", _line_in(plain_loop.train) + 20, "train")
    cases = {
        "policy forward": (train, _frame("torch/utils/_contextlib.py", 124),
                           _frame("plain_loop.py", _line_in(plain_loop.TD3.act) + 1, "TD3.act")),
        "update": (train, _frame("plain_loop.py", _line_in(plain_loop.SAC.update), "SAC.update"),
                   _frame("plain_loop.py", _line_in(plain_loop.SAC.sample), "SAC.sample")),
        "replay sample": (train, _frame("plain_loop.py", _line_in(plain_loop.Replay.sample), "Replay.sample")),
        "replay write": (train, _frame("plain_loop.py", _line_in(plain_loop.Replay.add), "Replay.add")),
        "env step (gymnasium + MuJoCo)": (train, _frame("gymnasium/envs/mujoco/half_cheetah_v5.py")),
        "the loop itself": (train, _frame("torch/_tensor.py")),
        "other": (_frame("torch/optim/adam.py"),),  # a stack py-spy caught without its root
    }
    counts = breakdown.categorise(Counter({stack: 1 for stack in cases.values()}), breakdown.PLAIN_RULES)
    assert counts == Counter({name: 1 for name in cases})


def test_the_window_rate_uses_the_readings_inside_it():
    readings = [(0.0, 1000), (1.0, 1200), (3.0, 1600), (5.0, 2000), (9.0, 2800)]
    assert breakdown.window_rate(readings, 0.5, 5.5) == pytest.approx(800 / 4.0)
    with pytest.raises(RuntimeError, match="1 progress reading"):
        breakdown.window_rate(readings, 4.5, 8.0)


def test_the_table_splits_each_runs_ms_per_frame_by_its_samples():
    profiles = {"off": breakdown.Profile(50.0, Counter({"update": 75, "env step (gymnasium + MuJoCo)": 25})),
                "plain": breakdown.Profile(100.0, Counter({"update": 90, "other": 10}))}
    assert profiles["off"].ms_per_frame("update") == pytest.approx(15.0)
    text = breakdown.table(profiles, ["env step (gymnasium + MuJoCo)", "update", "replay sample"])
    assert "| ms per frame | ours, LEAST off | plain loop |" in text
    assert "| update | 15.00 | 9.00 |" in text and "| env step (gymnasium + MuJoCo) | 5.00 | — |" in text
    assert "| other | — | 1.00 |" in text and "| **total** | **20.00** | **10.00** |" in text
    assert "replay sample" not in text  # no run has a sample in it


def test_progress_is_read_from_tqdm_and_from_the_plain_loop():
    script = ("import sys, time\n"
              "for n in (200, 400, 600):\n"
              "    sys.stderr.write(f'\\rTD3 HalfCheetah-v5:  10%|#  | {n}/3000 [00:01<00:10, 9.9it/s]'); sys.stderr.flush()\n"
              "sys.stderr.write('\\n[plain_loop] frames 50\\n')\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE)
    tqdm_progress = breakdown._Progress(proc, breakdown.TQDM_PROGRESS)
    proc.wait()
    tqdm_progress._thread.join(timeout=10)
    assert [frames for _, frames in tqdm_progress.readings] == [200, 400, 600]
    assert breakdown.PLAIN_PROGRESS.search("[plain_loop] frames 50")[1] == "50"


def test_breakdown_rejects_bad_arguments():
    for argv in (["--duration", "2"], ["--rate", "0"], ["--warmup-frames", "500"], ["--warmup-frames", "1100"],
                 ["--num-envs", "3"], ["--num-envs", "8", "--frames-per-batch", "1000"]):  # 3 ∤ 200; plain at 8 envs
        with pytest.raises(SystemExit):
            breakdown.parse_args(argv)
    args = breakdown.parse_args(["--num-envs", "8", "--frames-per-batch", "1000", "--warmup-frames", "8000",
                                 "--runs", "off", "on"])
    command = breakdown.throughput.recipe_command("td3", True, args, Path("log"), threads=args.threads)
    assert "collector.num_envs=8" in command and "least.init_episodes=8" in command


def test_plain_loop_progress_every_must_not_be_negative():
    with pytest.raises(ValueError, match="progress_every must be >= 0"):
        plain_loop.train("td3", "HalfCheetah-v5", warmup_frames=256, train_frames=10, seed=0, progress_every=-1)


@pytest.mark.slow
def test_py_spy_profiles_the_plain_loop_into_categories(tmp_path):
    """The real thing, briefly: py-spy attaches after the warm-up and the update takes most samples."""
    args = breakdown.parse_args(["--algorithm", "td3", "--runs", "plain", "--duration", "5", "--train-frames", "5000"])
    profile = breakdown.profile_run("plain", args, tmp_path)
    assert profile.fps > 0 and (tmp_path / "td3_plain.txt").stat().st_size > 0
    assert profile.counts["update"] > sum(profile.counts.values()) / 2
    assert profile.counts["env step (gymnasium + MuJoCo)"] > 0
