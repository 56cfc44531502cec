"""The recipes end to end (subprocess smoke runs) and the config / preset / checkpoint machinery.

Smoke runs use tiny budgets with LEAST forced active early (a few short episodes in the
reflection set, an early start) and small networks, so that cuts, evaluations, checkpoints and
resumes all happen within seconds of training.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import hydra
import numpy as np
import pytest
import torch
from factories import readme_smoke_overrides

from torchrl_least.training import (
    STOP_STEPS_FILE,
    find_checkpoint,
    find_start_set,
    load_checkpoint,
    make_env,
    read_stop_steps,
    read_train_episodes,
    resolve_config,
    save_checkpoint,
    truncate_csv_scalars,
)

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
CONFIG_DIR = RECIPES / "config"
TIMEOUT = 300  # seconds per recipe process: generous, the machine may be shared

# Tiny budgets; LEAST active from frame 300 (after 2 stored episodes of <= 50 steps).
SMOKE = [
    "collector.total_frames=1000",
    "collector.init_random_frames=300",
    "collector.frames_per_batch=100",
    "env.max_episode_steps=50",
    "least.start_frames=300",
    "least.init_episodes=2",
    "network.hidden_sizes=[32,32]",
    "optim.batch_size=32",
    "optim.utd_ratio=0.2",
    "logger.log_every=1",
    "logger.eval_every=500",
    "logger.eval_episodes=1",
    "checkpoint.every=500",
]

TRAIN_METRICS = [
    "train/episode_return",
    "train/episode_length",
    "train/sigma",
    "train/loss_qvalue",
    "train/loss_actor",
    "time/fps",
    "eval/episode_return",
    "eval/episode_length",
]
LEAST_METRICS = [
    "least/cuts",
    "least/num_cuts",
    "least/stop_rate",
    "least/threshold",
    "least/frames_to_time_limit",
    "least/cut_fraction",
    "eval/would_cut_fraction",
    "least/active_size",
]


# -- helpers ------------------------------------------------------------------------------------
def recipe_command(algorithm: str, *overrides: str) -> list[str]:
    return [sys.executable, str(RECIPES / f"{algorithm}_least.py"), *overrides]


def recipe_env() -> dict[str, str]:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), WANDB_MODE="offline", WANDB_SILENT="true")
    # One intra-op thread: the smoke runs' networks are tiny, and on a busy 2-core machine a
    # two-thread torch pool waiting on a descheduled thread can make a run many times slower.
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def run_recipe(algorithm: str, *overrides: str, cwd: Path, expect_ok: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        recipe_command(algorithm, *overrides), cwd=cwd, env=recipe_env(), capture_output=True, text=True,
        timeout=TIMEOUT,
    )
    if expect_ok and proc.returncode != 0:
        raise AssertionError(f"{algorithm} failed ({proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    return proc


def scalars(log_dir: Path, name: str) -> list[tuple[int, float]]:
    """The rows of ``<log_dir>/<exp_name>/scalars/<name>.csv`` (the CSV logger's layout)."""
    files = list(log_dir.glob(f"*/scalars/{name}.csv"))
    assert len(files) == 1, f"expected one {name}.csv under {log_dir}, found {files}"
    with open(files[0]) as file:
        return [(int(step), float(value)) for step, value in csv.reader(file)]


def checkpoints(log_dir: Path) -> list[Path]:
    return sorted((log_dir / "checkpoints").glob("ckpt_*.pt"))


def least_state(path: Path) -> dict:
    return load_checkpoint(path)["state_dicts"]["least"]["_extra_state"]


def resumed_least_state(output: str) -> tuple[int, dict]:
    """The frames and LEAST counters a resumed run reports having restored."""
    match = re.search(r"resumed \S+ at (\d+) frames; LEAST state (\{.*?\})", output)
    assert match, f"no resume line in the output:\n{output[-3000:]}"
    return int(match.group(1)), json.loads(match.group(2))


def compose(algorithm: str, *overrides: str):
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        return hydra.compose(config_name=algorithm, overrides=list(overrides))


def resolve(algorithm: str, *overrides: str):
    return resolve_config(compose(algorithm, *overrides), algorithm, overrides=list(overrides))


def assert_run_is_consistent(log_dir: Path, total: int = 1000, max_steps: int = 50, start: int = 300,
                             random_frames: int = 300) -> None:
    """What a smoke run logged agrees with itself and with its config, beyond being there.

    Cuts per batch add up to the final count and to the cut-step histogram; lengths, shares and
    steps stay in their ranges; losses appear only after the warm-up; LEAST is off before its
    start and on after it; the last row is at the budget.
    """
    cuts = scalars(log_dir, "least/cuts")
    num_cuts = scalars(log_dir, "least/num_cuts")
    assert sum(value for _, value in cuts) == num_cuts[-1][1] > 0  # logger.log_every=1: every batch
    assert read_stop_steps(log_dir / STOP_STEPS_FILE).sum() == num_cuts[-1][1]
    assert all(1 <= value <= max_steps for _, value in scalars(log_dir, "train/episode_length"))
    assert all(0.0 <= value <= 1.0 for _, value in scalars(log_dir, "least/cut_fraction"))
    assert all(0 <= value < max_steps for _, value in scalars(log_dir, "least/median_cut_step"))
    losses = scalars(log_dir, "train/loss_qvalue")
    assert losses[0][0] >= random_frames and all(np.isfinite(value) for _, value in losses)
    active = scalars(log_dir, "least/active")
    assert all(value == 0.0 for step, value in active if step < start) and active[-1][1] == 1.0
    assert num_cuts[-1][0] == total and [step for step, _ in num_cuts] == sorted({step for step, _ in num_cuts})
    # train_episodes.csv: one row per finished episode, its cuts those the transform counted
    episodes = read_train_episodes(log_dir)
    assert len(episodes["length"]) == sum(value for _, value in scalars(log_dir, "train/episodes"))
    assert episodes["cut"].sum() == num_cuts[-1][1]
    assert ((episodes["length"] >= 1) & (episodes["length"] <= max_steps)).all()
    assert (np.diff(episodes["frames"]) >= 0).all() and episodes["frames"][-1] <= total
    # a cut is a truncation, never a termination, and a natural end (a fall) is never a cut
    assert not (episodes["cut"] & episodes["terminated"]).any()


# -- smoke runs ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_td3_smoke_logs_cuts_eval_checkpoints_and_resumes(tmp_path):
    """On Hopper, which terminates (falls), so that "never cut and terminated" can fail."""
    log_dir = tmp_path / "run"
    # The README's smoke command: SMOKE on Hopper with a narrow band near the median, so that it cuts
    # at many steps, and falls have the lowest Q̂ of all.
    readme = readme_smoke_overrides()
    assert sorted(readme) == sorted([*SMOKE, "env.name=Hopper-v5", "least.omega_band=[0.9,0.95]", "num_threads=1"])
    proc = run_recipe("td3", *readme, "checkpoint.keep=2", "logger.backend=csv", f"logger.log_dir={log_dir}",
                      cwd=tmp_path)
    last = proc.stdout.strip().splitlines()[-2:]  # the run's end: its folder and the report command
    assert last[0].endswith(f"run folder: {log_dir}"), last
    assert last[1] == f"report: python -m torchrl_least.report {log_dir} --out {log_dir / 'report'}", last
    episodes = read_train_episodes(log_dir)
    active_from = next(step for step, value in scalars(log_dir, "least/active") if value == 1.0)
    falls_once_active = episodes["terminated"] & (episodes["frames"] > active_from)
    assert falls_once_active.sum() >= 5, "the run must fall while LEAST is active for the check to bite"

    for name in TRAIN_METRICS + LEAST_METRICS:
        assert scalars(log_dir, name), name
    assert scalars(log_dir, "least/num_cuts")[-1][1] > 0, "LEAST never cut"
    assert max(value for _, value in scalars(log_dir, "least/cuts")) > 0
    assert_run_is_consistent(log_dir)
    # The cut diagnostics: the histogram counts every cut, the start set holds the active episodes,
    # and the shadow evaluation judged the evaluation episodes.
    stop_steps = read_stop_steps(log_dir / STOP_STEPS_FILE)
    assert stop_steps.sum() == scalars(log_dir, "least/num_cuts")[-1][1] and len(stop_steps) == 50
    assert torch.equal(torch.from_numpy(stop_steps), load_checkpoint(checkpoints(log_dir)[-1])["state_dicts"]["least"]
                       ["stop_step_counts"])
    start_set = find_start_set(log_dir)
    assert start_set is not None and int(start_set.stem.rsplit("_", 1)[1]) >= 300  # least.start_frames
    with np.load(start_set) as data:
        assert data["q"].shape[1] == 50 and len(data["lengths"]) == len(data["returns"]) >= 2
        assert np.isfinite(data["returns"]).all()
    would_cut = [value for _, value in scalars(log_dir, "eval/would_cut_fraction")]
    assert len(would_cut) == 2 and all(0.0 <= value <= 1.0 for value in would_cut)
    assert [step for step, _ in scalars(log_dir, "eval/episode_return")] == [500, 1000]
    assert [step for step, _ in scalars(log_dir, "train/sigma")][-1] == 1000
    saved = checkpoints(log_dir)
    assert [path.name for path in saved] == ["ckpt_0000000500.pt", "ckpt_0000001000.pt"]
    final = load_checkpoint(saved[-1])
    assert final["counters"]["frames"] == 1000
    assert set(final["state_dicts"]) == {"loss_module", "optimizer_actor", "optimizer_critic", "noise", "least"}
    assert final["state_dicts"]["optimizer_critic"]["state"] and final["state_dicts"]["optimizer_actor"]["state"]
    assert least_state(saved[-1])["frames_seen"] == 1000
    assert final["replay_buffer"]["_storage"]["_len"] == 1000
    # the replay holds what TD3's loss reads, nothing of the episode counters, the collector or LEAST
    assert set(final["replay_buffer"]["_storage"]["_storage"]) == {
        "observation", "action", "next.observation", "next.reward", "next.done", "next.terminated"}

    # Resume a copy of the run folder and extend it: LEAST continues from its saved state, in the
    # copy (its saved config names the original folder, which stays as it was).
    before = least_state(saved[-1])
    original, log_dir = log_dir, tmp_path / "copy"
    shutil.copytree(original, log_dir)
    original_files = {path: path.read_bytes() for path in original.rglob("*") if path.is_file()}
    proc = run_recipe("td3", f"resume={log_dir}", "collector.total_frames=1500", cwd=tmp_path)
    assert {path: path.read_bytes() for path in original.rglob("*") if path.is_file()} == original_files
    assert f"continues in {log_dir}" in proc.stdout + proc.stderr
    frames, restored = resumed_least_state(proc.stdout + proc.stderr)
    assert frames == 1000
    assert restored["least/num_cuts"] == before["num_cuts"]
    assert restored["least/episodes"] == before["episodes_seen"]
    after = load_checkpoint(checkpoints(log_dir)[-1])
    assert after["counters"]["frames"] == 1500
    state = after["state_dicts"]["least"]["_extra_state"]
    assert state["frames_seen"] == 1500  # 1000 restored + 500 collected after the resume
    assert state["num_cuts"] >= before["num_cuts"] and state["episodes_seen"] > before["episodes_seen"]
    assert after["replay_buffer"]["_storage"]["_len"] == 1500  # the saved buffer was restored, then extended
    steps = [step for step, _ in scalars(log_dir, "least/num_cuts")]
    assert steps == sorted(set(steps)) and steps[-1] == 1500


@pytest.mark.slow
def test_td3_vanilla_baseline_has_no_least(tmp_path):
    log_dir = tmp_path / "run"
    run_recipe(
        "td3", *SMOKE, "least.enabled=false", "collector.total_frames=500", "logger.backend=csv",
        f"logger.log_dir={log_dir}", cwd=tmp_path,
    )
    assert not list(log_dir.glob("*/scalars/least"))
    sigmas = [value for _, value in scalars(log_dir, "train/sigma")]
    assert sigmas and all(value == pytest.approx(0.1) for value in sigmas)  # TD3's own noise, never raised
    assert "least" not in load_checkpoint(checkpoints(log_dir)[-1])["state_dicts"]
    assert list(log_dir.glob("*_vanilla_seed0"))


@pytest.mark.slow
def test_sac_droq_wandb_offline(tmp_path):
    log_dir = tmp_path / "run"
    run_recipe(
        "sac", *SMOKE, "preset=droq", "logger.backend=wandb", "logger.mode=offline", f"logger.log_dir={log_dir}",
        cwd=tmp_path,
    )
    runs = list((log_dir / "wandb").glob("offline-run-*"))
    assert len(runs) == 1
    assert list(runs[0].glob("*.wandb")) and (runs[0] / "files").is_dir()
    final = load_checkpoint(checkpoints(log_dir)[-1])
    config = final["config"]
    assert config["network"]["critic_dropout"] == 0.01 and config["network"]["critic_layer_norm"] is True
    assert config["optim"]["utd_ratio"] == 0.2  # given on the command line: the preset does not override it
    assert final["state_dicts"]["least"]["_extra_state"]["num_cuts"] > 0
    assert final["extra"]["logger"]["wandb_id"]
    assert len(final["state_dicts"]["optimizer"]["param_groups"]) == 3 and final["state_dicts"]["optimizer"]["state"]


@pytest.mark.slow
def test_redq_smoke_batched_envs(tmp_path):
    log_dir = tmp_path / "run"
    run_recipe(
        "redq", *SMOKE, "network.num_qvalue_nets=4", "collector.num_envs=2", "logger.backend=csv",
        f"logger.log_dir={log_dir}", cwd=tmp_path,
    )
    for name in TRAIN_METRICS + LEAST_METRICS + ["train/alpha", "train/loss_alpha"]:
        assert scalars(log_dir, name), name
    assert_run_is_consistent(log_dir)
    alphas = [value for _, value in scalars(log_dir, "train/alpha")]
    assert all(value > 0 for value in alphas) and alphas[-1] != alphas[0]  # α is learned: it moved
    assert alphas[0] != load_checkpoint(checkpoints(log_dir)[-1])["config"]["optim"]["alpha_init"]
    assert least_state(checkpoints(log_dir)[-1])["frames_seen"] == 1000
    # A resume of the two serial envs (REDQ's loss registers a buffer lazily: it must load too).
    proc = run_recipe("redq", f"resume={log_dir}", "collector.total_frames=1200", cwd=tmp_path)
    assert "starts new episodes" not in proc.stdout + proc.stderr  # the envs' state was restored
    assert least_state(checkpoints(log_dir)[-1])["frames_seen"] == 1200


@pytest.mark.slow
def test_sac_pointmaze_parallel_envs(tmp_path):
    log_dir = tmp_path / "run"
    overrides = [o for o in SMOKE if not o.startswith("env.max_episode_steps")]
    run_recipe(
        "sac", *overrides, "env.name=pointmaze-small", "collector.num_envs=2", "collector.env_backend=parallel",
        "logger.backend=csv", f"logger.log_dir={log_dir}", cwd=tmp_path,
    )
    scores = scalars(log_dir, "eval/normalized_score")
    assert scores and all(0.0 <= value <= 100.0 for _, value in scores)
    assert scalars(log_dir, "eval/success")
    assert_run_is_consistent(log_dir)
    config = load_checkpoint(checkpoints(log_dir)[-1])["config"]
    assert config["optim"]["gamma"] == 0.95 and config["env"]["max_episode_steps"] == 50
    assert config["least"]["early_step"] == 20  # 0.4 L for SAC
    # The maze's episodes end at a position inside the maze, a cut one where LEAST cut it
    episodes = read_train_episodes(log_dir)
    assert np.isfinite(episodes["x"]).all() and np.isfinite(episodes["y"]).all()
    assert set(episodes["env"].tolist()) == {0, 1}
    assert (np.abs(episodes["x"]) < 4).all() and (np.abs(episodes["y"]) < 4).all()


def _logged(log_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar a run logged except wall-clock times (``time/*``, ``eval/time``)."""
    out = {}
    for path in sorted(log_dir.glob("*/scalars/**/*.csv")):
        name = path.relative_to(next(log_dir.glob("*/scalars"))).with_suffix("").as_posix()
        if not name.startswith("time/") and name != "eval/time":
            out[name] = scalars(log_dir, name)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Hopper-v5", "pointmaze-small"])
def test_same_seed_same_decisions_and_scalars_bit_for_bit(tmp_path, task):
    """Two SAC+LEAST runs of one seed (one thread each, side by side): the same cuts, sets and scalars."""
    overrides = [*SMOKE, f"env.name={task}", "seed=3", "num_threads=1", "logger.backend=csv",
                 "checkpoint.every=0"]
    procs = [subprocess.Popen(recipe_command("sac", *overrides, f"logger.log_dir={tmp_path / run}",
                                             f"hydra.run.dir={tmp_path / ('hydra_' + run)}"),
                              cwd=tmp_path, env=recipe_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for run in ("a", "b")]
    for proc in procs:
        _, err = proc.communicate(timeout=TIMEOUT)
        assert proc.returncode == 0, err[-3000:]
    a, b = _logged(tmp_path / "a"), _logged(tmp_path / "b")
    assert a.keys() == b.keys() and {"train/loss_qvalue", "least/num_cuts", "eval/episode_return"} <= a.keys()
    for name in a:
        assert a[name] == b[name], name
    assert a["least/num_cuts"][-1][1] > 0  # LEAST was active and cut
    final = [load_checkpoint(checkpoints(tmp_path / run)[-1])["state_dicts"]["least"] for run in ("a", "b")]
    for key, value in final[0].items():
        if torch.is_tensor(value):
            torch.testing.assert_close(final[1][key], value, rtol=0, atol=0, equal_nan=True, msg=key)
        else:
            assert final[1][key] == value, key
    assert (tmp_path / "a" / STOP_STEPS_FILE).read_text() == (tmp_path / "b" / STOP_STEPS_FILE).read_text()


@pytest.mark.slow
def test_a_sac_pair_of_one_seed_is_one_run_until_least_starts(tmp_path):
    """SAC and SAC+LEAST of one seed log the same losses and evaluations until LEAST is active.

    SAC's σ* is 0: before LEAST has cut anything its noise module must add exactly nothing
    (the paper's sigmoid alone gives 0.0013), or the pair parts at the first policy action.
    """
    start = 700
    overrides = [*[o for o in SMOKE if not o.startswith(("least.start_frames", "logger.eval_every"))],
                 "env.name=Hopper-v5", f"least.start_frames={start}", "logger.eval_every=250", "seed=5",
                 "num_threads=1", "logger.backend=csv", "checkpoint.every=0"]
    runs = _run_side_by_side(tmp_path, "sac", overrides, {"vanilla": ["least.enabled=false"], "least": []})
    vanilla, least = runs["vanilla"], runs["least"]
    assert [step for step, value in least["least/active"] if value == 1.0][0] > start - 100
    for name in ("train/loss_qvalue", "train/loss_actor", "train/alpha", "eval/episode_return", "train/episode_return"):
        before_start = [row for row in vanilla[name] if row[0] <= start]
        assert len(before_start) >= 2, name
        assert [row for row in least[name] if row[0] <= start] == before_start, name
    assert all(value == 0.0 for step, value in least["train/sigma"] if step <= start)


def _run_side_by_side(tmp_path: Path, algorithm: str, common: list[str], arms: dict[str, list[str]]) -> dict:
    """Runs ``arms`` (name: overrides) two at a time, one thread each; their logged scalars by name."""
    names = list(arms)
    for pair in (names[i:i + 2] for i in range(0, len(names), 2)):
        procs = [subprocess.Popen(recipe_command(algorithm, *common, *arms[run], f"logger.log_dir={tmp_path / run}",
                                                 f"hydra.run.dir={tmp_path / ('hydra_' + run)}"),
                                  cwd=tmp_path, env=recipe_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True)
                 for run in pair]
        for proc in procs:
            _, err = proc.communicate(timeout=TIMEOUT)
            assert proc.returncode == 0, err[-3000:]
    return {run: _logged(tmp_path / run) for run in names}


@pytest.mark.slow
def test_the_four_arms_of_a_seed_are_one_run_until_least_starts(tmp_path):
    """TD3, TD3+LEAST, cuts only (σ̄ = σ*) and noise only (would-cuts drive β): one run until the start.

    After it, the cuts-only arm cuts with σ at TD3's 0.1, and the noise-only arm cuts nothing
    while its σ rises with the would-cuts.
    """
    start = 500
    common = [*[o for o in SMOKE if not o.startswith(("least.start_frames", "logger.eval_every"))],
              "env.name=Hopper-v5", f"least.start_frames={start}", "logger.eval_every=250", "seed=2",
              "least.omega_band=[0.9,0.95]", "num_threads=1", "logger.backend=csv", "checkpoint.every=0",
              "noise.offset=1"]  # σ rises above σ* from β ≈ 0.05, within this short run
    logged = _run_side_by_side(tmp_path, "td3", common, {
        "vanilla": ["least.enabled=false"], "least": [], "cuts": ["noise.sigma_max=0.1"],
        "noise": ["least.noise_only=true"],
    })
    for name in ("train/loss_qvalue", "train/loss_actor", "eval/episode_return", "train/episode_return"):
        before_start = [row for row in logged["vanilla"][name] if row[0] <= start]
        assert len(before_start) >= 2, name
        for arm in ("least", "cuts", "noise"):
            assert [row for row in logged[arm][name] if row[0] <= start] == before_start, (arm, name)
    cuts, noise = logged["cuts"], logged["noise"]
    assert cuts["least/num_cuts"][-1][1] > 0 and all(value == pytest.approx(0.1) for _, value in cuts["train/sigma"])
    assert noise["least/num_cuts"][-1][1] == 0 and noise["least/num_would_cut"][-1][1] > 0
    assert max(value for _, value in noise["train/sigma"]) > 0.1 and max(value for _, value in noise["least/stop_rate"]) > 0
    assert "least/num_would_cut" not in logged["least"]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("algorithm", "task", "env_overrides"),
    [
        ("sac", "Pendulum-v1", ["env.name=Pendulum-v1"]),  # gymnasium, no preset, actions in [-2, 2]
        ("td3", "cartpole-swingup", ["env.library=dm_control", "env.name=cartpole", "env.task=swingup"]),
        ("redq", "MountainCarContinuous-v0", ["env.name=MountainCarContinuous-v0", "network.num_qvalue_nets=3"]),
    ],
)
def test_any_task_trains_with_least_and_logs_its_derived_defaults(tmp_path, algorithm, task, env_overrides):
    """Tasks without a preset: the derived defaults are logged in one line, and LEAST runs active."""
    log_dir = tmp_path / "run"
    smoke = [o for o in SMOKE if not o.startswith("least.start_frames")]  # derived: the paper's fraction
    proc = run_recipe(algorithm, *smoke, *env_overrides, "logger.backend=csv", f"logger.log_dir={log_dir}",
                      cwd=tmp_path)
    fraction = {"td3": 0.6, "sac": 0.5, "redq": 0.5}[algorithm]
    line = next(line for line in (proc.stdout + proc.stderr).splitlines() if "has no preset" in line)
    assert f"{task} has no preset" in line
    assert f"least.start_frames={int(fraction * 1000)}" in line and "least.omega_scale=0.5" in line
    assert "least.init_episodes=2" in line and "optim.gamma=0.99" in line
    assert "env.max_episode_steps" not in line  # given on the command line: not derived
    # Active after its start: the reflection sets hold at least K episodes and τ is finite there.
    start = int(fraction * 1000)
    assert scalars(log_dir, "least/active")[-1][1] == 1.0
    assert [size for step, size in scalars(log_dir, "least/active_size") if step > start][-1] >= 2
    thresholds = [tau for step, tau in scalars(log_dir, "least/threshold") if step > start]
    assert thresholds and np.isfinite(thresholds).all()
    assert scalars(log_dir, "eval/episode_return")
    assert list(log_dir.glob(f"{algorithm}_{task}_least_seed0"))
    checkpoint = load_checkpoint(checkpoints(log_dir)[-1])
    config = checkpoint["config"]
    assert config["least"]["start_frames"] == int(fraction * 1000) and config["least"]["early_step"] >= 1
    # It trained: finite losses from the first update after the warm-up on, and actions (warm-up and
    # policy alike, from the saved replay buffer) inside the task's own bounds
    for name in ("train/loss_qvalue", "train/loss_actor"):
        losses = scalars(log_dir, name)
        assert losses and losses[0][0] >= 300 and all(np.isfinite(value) for _, value in losses), name
    storage = checkpoint["replay_buffer"]["_storage"]
    actions = storage["_storage"]["action"][: storage["_len"]]
    bound = {"Pendulum-v1": 2.0}.get(task, 1.0)
    assert len(actions) == 1000 and actions.abs().max() <= bound and actions[300:].std() > 0


def test_derived_defaults_follow_the_budget_and_the_task():
    pendulum = resolve("sac", "env.name=Pendulum-v1", "collector.total_frames=100000")
    assert pendulum.env.max_episode_steps == 200  # gymnasium's registered limit
    assert pendulum.least.start_frames == 50_000 and pendulum.least.early_step == 80  # 0.5 budget, 0.4 L
    assert pendulum.least.omega_scale == 0.5 and pendulum.least.init_episodes == 150
    assert pendulum.optim.gamma == 0.99 and pendulum.replay_buffer.size == 1_000_000
    cartpole = resolve("td3", "env.library=dm_control", "env.name=cartpole", "env.task=swingup")
    assert cartpole.env.max_episode_steps == 1000 and cartpole.least.early_step == 500
    assert cartpole.least.start_frames == 600_000 and cartpole.logger.exp_name == "td3_cartpole-swingup_least_seed0"
    # A preset keeps its values, whatever the library key says.
    assert resolve("td3", "env.library=gymnasium", "env.name=Ant-v5").least.start_frames == 750_000


def test_any_task_env_has_one_observation_vector_and_the_tasks_bounds():
    from torchrl.envs.utils import check_env_specs

    for overrides, dim, high in [
        (["env.name=Pendulum-v1"], 3, 2.0),
        (["env.library=dm_control", "env.name=walker", "env.task=walk"], 24, 1.0),
    ]:
        env = make_env(resolve("sac", *overrides, "env.max_episode_steps=20"))
        check_env_specs(env)
        assert env.observation_spec["observation"].shape == (dim,)
        assert env.observation_spec["observation"].dtype == torch.float32
        assert env.action_spec.dtype == torch.float32 and float(env.action_spec.space.high.max()) == high
        assert env.rollout(50).shape == (20,)  # the time limit of the config, not the task's
        env.close()


@pytest.mark.slow
def test_bad_config_fails_before_training(tmp_path):
    proc = run_recipe("sac", "env.name=NoSuchEnv-v0", cwd=tmp_path, expect_ok=False)
    assert proc.returncode != 0
    assert "env.name" in proc.stderr and "HalfCheetah-v5" in proc.stderr
    assert not list(tmp_path.glob("**/checkpoints"))


# -- config, presets ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("algorithm", "overrides", "key"),
    [
        ("td3", ["env.name=Pong-v5"], "env.name"),
        ("sac", ["env.name=CartPole-v1"], "Discrete action space"),
        ("sac", ["env.library=brax"], "env.library"),
        ("sac", ["env.task=walk"], "env.task"),
        ("td3", ["env.library=dm_control", "env.name=walker", "env.task=fly"], "env.task"),
        ("td3", ["env.library=dm_control", "env.name=no_such_domain", "env.task=walk"], "env.name"),
        ("td3", ["env.library=dm_control", "env.name=Hopper-v5"], "env.library"),
        ("sac", ["env.maze_reward_type=binary"], "env.maze_reward_type"),
        ("sac", ["env.maze_continuing_task=maybe"], "env.maze_continuing_task"),
        ("sac", ["env.max_episode_steps=-5", "least.enabled=false"], "env.max_episode_steps"),
        ("sac", ["least.start_frames=2000000"], "least.start_frames"),
        ("sac", ["collector.total_frames=1000", "collector.init_random_frames=100", "least.start_frames=5000"],
         "least.start_frames"),
        ("td3", ["env.max_episode_steps=0"], "time limit"),
        ("redq", ["least.init_episodes=10", "least.max_episodes=5"], "least.init_episodes"),
        ("td3", ["collector.frames_per_batch=1001", "collector.num_envs=2"], "collector.num_envs"),
        ("td3", ["collector.frames_per_batch=300"], "collector.frames_per_batch"),
        ("sac", ["collector.init_random_frames=2000000"], "collector.init_random_frames"),
        ("td3", ["noise.sigma_min=0.5"], "noise.sigma_min"),
        ("td3", ["preset=droq"], "preset"),
        ("sac", ["preset=fast"], "preset"),
        ("sac", ["least.omega_scale=-1"], "least.omega_scale"),
        ("sac", ["least.q_reduction=max"], "least.q_reduction"),
        ("td3", ["least.clip=median"], "least.clip"),
        ("td3", ["least.noise_only=true", "least.enabled=false"], "least.noise_only"),
        ("td3", ["least.noise_only=sometimes"], "least.noise_only"),
        ("td3", ["least.enabled=off"], "least.enabled must be true or false, got 'off'"),
        ("sac", ["least.enabled=0"], "least.enabled must be true or false, got 0"),
        ("redq", ["least.use_td_weight=no"], "least.use_td_weight"),
        ("sac", ["compile.compile=yes"], "compile.compile"),
        ("sac", ["least.omega_band=[0.8,0.2]"], "least.omega_band"),
        ("redq", ["least.omega_band=[0,0.75]"], "least.omega_band"),
        ("td3", ["least.omega_band=0.5"], "least.omega_band"),
        ("td3", ["logger.backend=paper"], "logger.backend"),
        ("td3", ["optim.utd_ratio=0"], "optim.utd_ratio"),
        ("redq", ["optim.sub_sample_len=20"], "optim.sub_sample_len"),
        ("sac", ["resume=/no/such/run"], "resume"),
    ],
)
def test_config_errors_name_the_key(algorithm, overrides, key):
    with pytest.raises(ValueError, match=re.escape(key)):
        resolve(algorithm, *overrides)


@pytest.mark.parametrize("config_name", ["td3", "sac", "redq", "drq"])
def test_every_true_false_key_of_a_recipe_is_checked(config_name):
    """A new switch in a recipe's yaml must join validation's list, or ``key=off`` would pass as true."""
    from torchrl_least.training.resume import flatten_config
    from torchrl_least.training.validation import _SWITCHES

    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        defaults = flatten_config(hydra.compose(config_name=config_name))
    switches = {key for key, value in defaults.items() if isinstance(value, bool)}
    assert switches and switches <= set(_SWITCHES), sorted(switches - set(_SWITCHES))


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error raised where CUDA is missing")
def test_cuda_device_without_gpu_is_a_config_error():
    with pytest.raises(ValueError, match="device"):
        resolve("sac", "device=cuda")


def test_defaults_are_the_papers():
    cfg = resolve("sac")  # python recipes/sac_least.py with no arguments
    assert cfg.env.name == "HalfCheetah-v5" and cfg.collector.total_frames == 1_000_000
    assert cfg.least.enabled and cfg.least.start_frames == 250_000 and cfg.least.omega_scale == 0.6
    assert cfg.least.init_episodes == 150 and cfg.least.noise_window == 50 and cfg.least.early_step == 400
    assert cfg.least.entropy_gamma == 0.05 and cfg.noise.sigma_max == 0.2 and cfg.noise.sigma_min == 0.0
    assert cfg.env.max_episode_steps == 1000 and cfg.optim.gamma == 0.99 and cfg.replay_buffer.size == 1_000_000
    assert list(cfg.network.hidden_sizes) == [256, 256]

    td3 = resolve("td3", "env.name=Ant-v5")
    assert td3.least.start_frames == 750_000 and td3.least.early_step == 500 and td3.noise.sigma_max == 0.3
    assert td3.noise.sigma_min == 0.1 and td3.optim.actor_lr == td3.optim.critic_lr == 3e-4
    assert resolve("td3", "env.name=Ant-v5", "collector.total_frames=100000").least.start_frames == 75_000
    assert resolve("redq", "env.name=Humanoid-v5").least.omega_scale == 0.7
    assert resolve("redq", "env.name=HalfCheetah-v5").least.omega_scale == 0.5
    assert resolve("redq").least.q_reduction == "mean"
    assert resolve("td3", "env.name=Humanoid-v5").least.omega_scale == 0.5
    assert resolve("sac", "env.name=Walker2d-v5").least.start_frames == 500_000
    assert resolve("sac", "least.start_frames=123").least.start_frames == 123  # explicit beats preset


def test_pointmaze_preset():
    cfg = resolve("sac", "env.name=pointmaze-medium")
    assert cfg.optim.gamma == 0.95 and cfg.env.max_episode_steps == 50 and cfg.replay_buffer.size == 100_000
    assert cfg.least.early_step == 20 and cfg.least.start_frames == 500_000
    assert resolve("sac", "env.name=pointmaze-large").env.max_episode_steps == 100
    assert resolve("sac", "env.name=pointmaze-small", "optim.gamma=0.99").optim.gamma == 0.99


def test_backbone_presets_yield_to_the_command_line():
    paper = resolve("td3", "preset=paper")
    assert list(paper.network.hidden_sizes) == [256, 128]
    assert paper.optim.actor_lr == 1e-4 and paper.optim.critic_lr == 1e-3 and paper.optim.batch_size == 128
    assert resolve("td3", "preset=paper", "optim.batch_size=64").optim.batch_size == 64
    sac = resolve("sac", "preset=paper")
    assert sac.collector.init_random_frames == 5000 and list(sac.network.hidden_sizes) == [256, 256]
    droq = resolve("sac", "preset=droq")
    assert droq.network.critic_dropout == 0.01 and droq.network.critic_layer_norm and droq.optim.utd_ratio == 20
    assert resolve("redq", "preset=paper").network.num_qvalue_nets == 10


def test_eval_env_is_built_without_least():
    cfg = resolve("td3", "env.max_episode_steps=10")
    env = make_env(cfg)
    try:
        assert "least" not in env.observation_spec.keys()
        assert env.rollout(20).shape[-1] == 10  # the time limit holds without LEAST
    finally:
        env.close()


# -- checkpoints --------------------------------------------------------------------------------
def test_the_replay_buffer_stores_only_what_the_loss_reads():
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.data import Bounded
    from torchrl.modules import MLP, TanhModule, ValueOperator
    from torchrl.objectives import TD3Loss

    from torchrl_least import LEAST_KEYS
    from torchrl_least.training import replay_keys

    spec = Bounded(-1, 1, (2,))
    actor = TensorDictSequential(TensorDictModule(MLP(in_features=3, out_features=2, num_cells=[4]), ["observation"],
                                                  ["param"]), TanhModule(["param"], ["action"], spec=spec))
    critic = ValueOperator(MLP(in_features=5, out_features=1, num_cells=[4]), in_keys=["observation", "action"])
    keys = replay_keys(TD3Loss(actor, critic, action_spec=spec))
    assert set(keys) == {"observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
                         ("next", "terminated")}
    batch = TensorDict({"observation": torch.zeros(4, 3), "action": torch.zeros(4, 2), "param": torch.zeros(4, 2),
                        "step_count": torch.zeros(4, 1), LEAST_KEYS.q: torch.zeros(4, 1),
                        "next": {"observation": torch.zeros(4, 3), "reward": torch.zeros(4, 1),
                                 "done": torch.zeros(4, 1, dtype=torch.bool),
                                 "terminated": torch.zeros(4, 1, dtype=torch.bool), LEAST_KEYS.q: torch.zeros(4, 1)}},
                       [4])
    assert set(batch.select(*keys).keys(True, True)) == set(keys)

    class ReadsNothing(torch.nn.Module):
        in_keys: list = []

    with pytest.raises(ValueError, match="ReadsNothing reads no in_keys"):
        replay_keys(ReadsNothing())


def test_a_checkpoint_holds_only_the_stored_rows_of_the_replay_buffer(tmp_path):
    """Its size grows with the frames, not with the capacity, and the restored buffer is the same buffer."""
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    from torchrl_least.training.checkpoint import full_capacity, stored_part

    def buffer(rows: int) -> ReplayBuffer:
        made = ReplayBuffer(storage=LazyTensorStorage(100_000), batch_size=8)
        if rows:
            made.extend(TensorDict({"observation": torch.arange(rows * 3.0).reshape(rows, 3),
                                    "next": {"reward": torch.arange(rows * 1.0).reshape(rows, 1)}}, [rows]))
        return made

    original = buffer(20)
    sizes = {}
    for name, state in (("full", original.state_dict()), ("stored", stored_part(original.state_dict()))):
        torch.save(state, tmp_path / f"{name}.pt")
        sizes[name] = (tmp_path / f"{name}.pt").stat().st_size
    assert sizes["stored"] < sizes["full"] / 100  # 20 of 100,000 rows
    restored = buffer(0)
    restored.load_state_dict(full_capacity(torch.load(tmp_path / "stored.pt", weights_only=False), 100_000))
    assert len(restored) == 20 and restored.storage._storage.batch_size == original.storage._storage.batch_size
    torch.manual_seed(3)
    expected = original.sample()
    torch.manual_seed(3)
    assert (restored.sample() == expected).all()
    more = TensorDict({"observation": torch.ones(5, 3), "next": {"reward": torch.ones(5, 1)}}, [5])
    original.extend(more)
    restored.extend(more)
    assert len(restored) == 25 and (restored.storage[:25] == original.storage[:25]).all()


def test_checkpoint_write_is_atomic_and_latest_is_found(tmp_path):
    folder = tmp_path / "checkpoints"
    for frames in (500, 1500, 1000):
        save_checkpoint({"frames": frames}, folder / f"ckpt_{frames:010d}.pt")
    (folder / ".ckpt_0000002000.pt.tmp").write_bytes(b"half a file")  # a write killed midway
    assert sorted(p.name for p in folder.iterdir() if p.suffix == ".tmp") == [".ckpt_0000002000.pt.tmp"]
    latest = find_checkpoint(tmp_path)
    assert latest.name == "ckpt_0000001500.pt" and load_checkpoint(latest)["frames"] == 1500
    assert find_checkpoint(folder) == latest and find_checkpoint(latest) == latest
    with pytest.raises(ValueError, match="resume"):
        find_checkpoint(tmp_path / "empty")


def test_truncate_csv_scalars(tmp_path):
    scalars_dir = tmp_path / "exp" / "scalars" / "least"
    scalars_dir.mkdir(parents=True)
    (scalars_dir / "cuts.csv").write_text("100,1.0\n200,2.0\n300,3.0\n")
    truncate_csv_scalars(tmp_path, 200)
    assert (scalars_dir / "cuts.csv").read_text() == "100,1.0\n200,2.0\n"


def test_state_recipes_actors_map_onto_humanoids_action_bounds():
    """Humanoid-v5's actions are bounded ±0.4: TD3's and SAC's tanh actors reach those bounds, not ±1."""
    import sys

    from tensordict import TensorDict
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_least.training import make_tanh_normal_actor

    sys.path.insert(0, str(RECIPES))
    import td3_least

    spec = GymEnv("Humanoid-v5").action_spec
    assert torch.allclose(spec.space.high, torch.full((17,), 0.4))
    overrides = ["env.name=Humanoid-v5", "network.hidden_sizes=[8]"]
    cfgs = {}
    for algorithm in ("td3", "sac"):
        with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
            cfgs[algorithm] = resolve_config(hydra.compose(config_name=algorithm, overrides=overrides), algorithm,
                                             overrides=overrides)
    observation = TensorDict(observation=torch.randn(64, 348) * 100.0, batch_size=[64])  # saturating inputs
    td3_actor = td3_least.make_td3_actor(cfgs["td3"], 348, spec, torch.device("cpu"))
    sac_actor = make_tanh_normal_actor(cfgs["sac"], 348, spec, torch.device("cpu"))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for actor in (td3_actor, sac_actor):
            action = actor(observation.clone())["action"]
            assert action.abs().max() <= 0.4 + 1e-6
            assert action.abs().max() > 0.39  # saturated pre-activations reach the bound itself


def _assert_same_state(a, b, path: str = "") -> None:
    """Two checkpoint trees are equal bit for bit (tensors with NaNs in the same places)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            _assert_same_state(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for index, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same_state(x, y, f"{path}[{index}]")
    elif torch.is_tensor(a):
        torch.testing.assert_close(b, a, rtol=0, atol=0, equal_nan=True, msg=path)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(b, a, err_msg=path)
    else:
        assert a == b, path


@pytest.mark.slow
@pytest.mark.parametrize(("algorithm", "task"), [("sac", "Hopper-v5"), ("td3", "pointmaze-small")])
def test_sigkill_then_resume_equals_the_uninterrupted_run(tmp_path, algorithm, task):
    """A run killed with SIGKILL and started again ends where the uninterrupted run of its seed does.

    Bit for bit, with the default checkpoint settings (the replay buffer saved): every scalar
    logged (before and after the checkpoint it resumed from), the training episodes' log, the
    reflection sets, β, the counters, the networks and the optimisers. The restart must say it
    restored the checkpoint (a restart from frame 0 of the same seed would log the same rows).
    """
    total = 2000
    overrides = [*[o for o in SMOKE if not o.startswith(("collector.total_frames", "env.max_episode_steps"))],
                 f"collector.total_frames={total}", f"env.name={task}", "seed=5", "num_threads=1",
                 "logger.backend=csv"]
    if not task.startswith("pointmaze"):
        overrides.append("env.max_episode_steps=50")  # the small maze's own limit is 50 too
    run_recipe(algorithm, *overrides, f"logger.log_dir={tmp_path / 'whole'}", cwd=tmp_path)

    killed = tmp_path / "killed"
    command = recipe_command(algorithm, *overrides, f"logger.log_dir={killed}", f"hydra.run.dir={killed}")
    proc = subprocess.Popen(command, cwd=tmp_path, env=recipe_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + TIMEOUT
    while not [p for p in checkpoints(killed) if int(p.stem.split("_")[1]) >= 1000]:
        assert proc.poll() is None, "the run ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    resumed_from = load_checkpoint(find_checkpoint(killed))["counters"]["frames"]
    assert 1000 <= resumed_from < total
    again = subprocess.run(command, cwd=tmp_path, env=recipe_env(), capture_output=True, text=True, timeout=TIMEOUT)
    assert again.returncode == 0, again.stderr[-3000:]
    output = again.stdout + again.stderr
    assert f"holds a checkpoint at {resumed_from} frames" in output
    frames, restored = resumed_least_state(output)  # printed once every part was loaded
    assert frames == resumed_from and restored["least/episodes"] > 0
    assert "without the replay buffer" not in output
    assert (killed / "resumes.csv").read_text() == f"frames,buffer_restored\n{resumed_from},1\n"

    whole, restarted = _logged(tmp_path / "whole"), _logged(killed)
    assert whole.keys() == restarted.keys()
    compared = 0
    for name in whole:
        assert restarted[name] == whole[name], name  # every row: before the checkpoint and after it
        compared += sum(row[0] > resumed_from for row in whole[name])
    assert compared > 100 and any(row[0] > resumed_from for row in whole["eval/episode_return"])
    assert (killed / "train_episodes.csv").read_text() == (tmp_path / "whole" / "train_episodes.csv").read_text()
    final_whole = load_checkpoint(checkpoints(tmp_path / "whole")[-1])
    final_restarted = load_checkpoint(checkpoints(killed)[-1])
    assert final_whole["counters"] == final_restarted["counters"] and final_whole["counters"]["frames"] == total
    least = final_whole["state_dicts"]["least"]
    assert least["_extra_state"]["episodes_seen"] > 2 and least["_extra_state"]["num_cuts"] > 0
    assert torch.isfinite(least["episode_traces"]).any()  # the sets and traces compared are not empty
    _assert_same_state(final_whole["state_dicts"], final_restarted["state_dicts"])
    _assert_same_state(final_whole["rng"]["torch"], final_restarted["rng"]["torch"])
    assert (tmp_path / "whole" / STOP_STEPS_FILE).read_text() == (killed / STOP_STEPS_FILE).read_text()


def test_a_task_whose_package_is_missing_is_a_config_error():
    import importlib.util

    if importlib.util.find_spec("Box2D") is not None:
        pytest.skip("Box2D is installed here: LunarLander builds")
    with pytest.raises(ValueError, match=re.escape("env.name='LunarLanderContinuous-v3' needs a package")):
        resolve("sac", "env.name=LunarLanderContinuous-v3")


def _folder_digest(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_rerunning_into_a_run_folder_never_continues_another_run(tmp_path):
    """The issue's table, as a new user meets it: SAC on Hopper-v5, commands run again into one folder.

    The run folder is Hydra's own (``logger.log_dir`` left ``null``), as on the defaults: Hydra
    writes nothing there, so a refused command leaves every file as it was.
    """
    log_dir = tmp_path / "run"
    base = [*[o for o in SMOKE if not o.startswith("collector.total_frames")], "collector.total_frames=600",
            "env.name=Hopper-v5", "logger.backend=csv", f"hydra.run.dir={log_dir}"]
    run_recipe("sac", *base, cwd=tmp_path)
    finished = _folder_digest(log_dir)
    assert not (log_dir / ".hydra").exists() and "run.log" in finished
    # the default keeps the latest checkpoint only, with the replay buffer in it (an exact resume)
    assert [p.name for p in checkpoints(log_dir)] == ["ckpt_0000000600.pt"]
    assert load_checkpoint(checkpoints(log_dir)[-1])["replay_buffer"] is not None
    # the same command: nothing to do, and nothing touched
    proc = run_recipe("sac", *base, cwd=tmp_path)
    assert "already finished (600 of 600 frames)" in proc.stdout + proc.stderr
    assert _folder_digest(log_dir) == finished
    for change, listed in ((["seed=1"], "seed: 0 → 1"),
                           (["env.name=Walker2d-v5"], "env.name: 'Hopper-v5' → 'Walker2d-v5'"),
                           (["least.enabled=false"], "least.enabled: True → False"),
                           (["seed=1", "collector.total_frames=900"], "seed: 0 → 1"),
                           (["optim.gamma=0.9", "seed=7"], "optim.gamma: 0.99 → 0.9")):
        keys = {c.split("=")[0] for c in change}
        proc = run_recipe("sac", *[o for o in base if o.split("=")[0] not in keys], *change, cwd=tmp_path,
                          expect_ok=False)
        assert proc.returncode != 0 and listed in proc.stderr, (change, proc.stderr[-2000:])
        assert "resume=null" in proc.stderr and "Nothing was changed on disk" in proc.stderr
        assert _folder_digest(log_dir) == finished, change  # config.yaml, logs and checkpoints as they were
    # a longer budget extends the run and says so
    proc = run_recipe("sac", *[o for o in base if not o.startswith("collector.total_frames")],
                      "collector.total_frames=800", cwd=tmp_path)
    assert "600 → 800: extending the run" in proc.stdout + proc.stderr
    assert load_checkpoint(checkpoints(log_dir)[-1])["counters"]["frames"] == 800


@pytest.mark.slow
@pytest.mark.parametrize("resume", ["auto", "null"])
def test_a_start_that_crashes_while_building_leaves_the_folder_as_it_was(tmp_path, resume):
    """A resume (auto) or a fresh start over an old run (null) that fails before training changes no file.

    Through Hydra, as from the command line (its job folder is the run folder here), in a process
    of its own whose collector build fails.
    """
    log_dir = tmp_path / "run"
    overrides = [*[o for o in SMOKE if not o.startswith("collector.total_frames")], "collector.total_frames=600",
                 "env.name=Hopper-v5", "logger.backend=csv"]
    run_recipe("sac", *overrides, f"hydra.run.dir={log_dir}", cwd=tmp_path)
    before = _folder_digest(log_dir)
    argv = ["sac_least.py", f"--config-path={CONFIG_DIR}", *overrides, "collector.total_frames=800",
            f"resume={resume}", f"hydra.run.dir={log_dir}"]
    script = "\n".join([
        "import sys",
        f"sys.path.insert(0, {str(RECIPES)!r})",
        "import sac_least",
        "def broken_collector(*_args, **_kwargs):",
        "    print('building the collector', flush=True)",
        "    raise RuntimeError('the collector could not be built')",
        "sac_least.make_collector = broken_collector",
        f"sys.argv = {argv!r}",
        "sac_least.main()",
    ])
    proc = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=recipe_env(), capture_output=True,
                          text=True, timeout=TIMEOUT)
    assert proc.returncode != 0 and "building the collector" in proc.stdout, proc.stderr[-3000:]
    assert "could not be built" in proc.stderr  # Hydra reports the error, its traceback kept
    assert _folder_digest(log_dir) == before


def test_state_recipes_default_to_one_thread_and_drqv2_to_torchs():
    """A core held by another process must not stall the update (README, "Threads"): one thread by default."""
    import torch

    from torchrl_least.training import set_num_threads

    for algorithm in ("td3", "sac", "redq"):
        assert resolve(algorithm).num_threads == 1, algorithm
        assert resolve(algorithm, "num_threads=null").num_threads is None
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        assert hydra.compose(config_name="drq").num_threads is None
    before = torch.get_num_threads()
    try:
        set_num_threads(1)
        assert torch.get_num_threads() == 1
        set_num_threads(None)  # null keeps what torch has
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
