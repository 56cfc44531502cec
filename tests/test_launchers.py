"""Multiruns through submitit's local executor (the job machinery of the SLURM launcher, without a
cluster): jobs finish, write their run folders, are read by the report, and a job killed with
SIGKILL continues from its own latest checkpoint when the same multirun is started again
(``resume=auto``, the default)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from torchrl_least.analysis import read_scalars
from torchrl_least.report import find_runs, group_runs
from torchrl_least.training import find_checkpoint, load_checkpoint
from torchrl_least.training.run_folder import RUN_LOG_FILE

pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason='pip install -e ".[sweep]"')
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 600

SMOKE = [
    "collector.init_random_frames=300", "collector.frames_per_batch=100", "env.name=Hopper-v5",
    "env.max_episode_steps=50", "least.start_frames=300", "least.init_episodes=2", "network.hidden_sizes=[32,32]",
    "optim.batch_size=32", "optim.utd_ratio=0.2", "logger.log_every=1", "logger.eval_every=500",
    "logger.eval_episodes=1", "checkpoint.every=500", "checkpoint.save_buffer=true", "num_threads=1",
]


def multirun_command(sweep_dir: Path, total_frames: int) -> list[str]:
    return [
        sys.executable, str(ROOT / "recipes" / "sac_least.py"), "-m", "hydra/launcher=submitit_local",
        "hydra.launcher.timeout_min=10", "hydra.launcher.cpus_per_task=1", f"hydra.sweep.dir={sweep_dir}",
        "seed=0,1", f"collector.total_frames={total_frames}", *SMOKE,
    ]


def job_env() -> dict[str, str]:
    return dict(os.environ, OMP_NUM_THREADS="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), WANDB_MODE="offline")


def latest_frames(job_dir: Path) -> int:
    try:
        return load_checkpoint(find_checkpoint(job_dir))["counters"]["frames"]
    except (ValueError, RuntimeError, EOFError):  # none yet
        return 0


def job_log(job_dir: Path) -> str:
    """A job's own log: its run folder's run.log (Hydra writes no log file there)."""
    return (job_dir / RUN_LOG_FILE).read_text()


def test_submitit_local_multirun_runs_both_jobs_and_the_report_reads_them(tmp_path):
    sweep_dir = tmp_path / "sweep"
    proc = subprocess.run(multirun_command(sweep_dir, 1000), cwd=tmp_path, env=job_env(), capture_output=True,
                          text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for job in ("0", "1"):
        assert latest_frames(sweep_dir / job) == 1000
        assert [frames for frames, _ in read_scalars(sweep_dir / job)["eval/episode_return"]] == [500, 1000]
    assert len(list((sweep_dir / ".submitit").glob("*/*_result.pkl"))) == 2  # both went through submitit
    runs, _ = find_runs(sweep_dir)
    assert [(group.label, group.seeds) for group in group_runs(runs)] == [("SAC+LEAST", [0, 1])]
    report = subprocess.run([sys.executable, "-m", "torchrl_least.report", str(sweep_dir), "--out", str(tmp_path / "r")],
                            cwd=tmp_path, env=job_env(), capture_output=True, text=True, timeout=TIMEOUT)
    assert report.returncode == 0, report.stderr[-3000:]
    assert "SAC+LEAST" in (tmp_path / "r" / "report.md").read_text()

    # Started again, the finished jobs have nothing to do: they say so and succeed.
    again = subprocess.run(multirun_command(sweep_dir, 1000), cwd=tmp_path, env=job_env(), capture_output=True,
                           text=True, timeout=TIMEOUT)
    assert again.returncode == 0, again.stderr[-3000:]
    # A finished job's start changes nothing in its folder, run.log included: it says so on its
    # console, which submitit keeps in .submitit/<job id>/<job id>_0_log.out.
    consoles = "".join(path.read_text() for path in (sweep_dir / ".submitit").glob("*/*_log.out"))
    for job in ("0", "1"):
        assert f"{sweep_dir / job} already finished (1000 of 1000 frames)" in consoles, consoles[-2000:]
        assert "already finished" not in job_log(sweep_dir / job)


def test_sigkilled_multirun_started_again_resumes_each_job_from_its_checkpoint(tmp_path):
    sweep_dir, total = tmp_path / "sweep", 3000
    jobs = [sweep_dir / "0", sweep_dir / "1"]
    launcher = subprocess.Popen(multirun_command(sweep_dir, total), cwd=tmp_path, env=job_env(),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + TIMEOUT
    while min(latest_frames(job) for job in jobs) < 500:  # both jobs past their first checkpoint
        assert launcher.poll() is None, "the multirun ended before it could be killed"
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.2)
    os.killpg(launcher.pid, signal.SIGKILL)  # the launcher and its submitit jobs: one process group
    launcher.wait(timeout=60)
    killed_at = {job.name: latest_frames(job) for job in jobs}
    assert all(500 <= frames for frames in killed_at.values()) and min(killed_at.values()) < total, killed_at

    proc = subprocess.run(multirun_command(sweep_dir, total), cwd=tmp_path, env=job_env(), capture_output=True,
                          text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for job in jobs:
        frames = killed_at[job.name]
        if frames < total:
            log = job_log(job)
            assert f"resume=auto: {job} holds a checkpoint at {frames} frames" in log
            # the resume itself, not only a run that reached the budget: the checkpoint's state was
            # loaded (its LEAST had seen episodes), and the run folder records one exact resume
            restored = re.search(rf"resumed \S+ at {frames} frames; LEAST state (\{{.*?\}})", log)
            assert restored and json.loads(restored.group(1))["least/episodes"] > 0, log[-2000:]
            assert (job / "resumes.csv").read_text() == f"frames,buffer_restored\n{frames},1\n"
        else:
            assert "already finished" in job_log(job) and not (job / "resumes.csv").exists()
        final = load_checkpoint(find_checkpoint(job))
        assert final["counters"]["frames"] == total
        assert final["state_dicts"]["least"]["_extra_state"]["frames_seen"] == total  # one continued LEAST
        for name, rows in read_scalars(job).items():
            steps = [step for step, _ in rows]
            assert steps == sorted(set(steps)), f"{job.name}: {name} has repeated or unordered rows"
        assert [frames for frames, _ in read_scalars(job)["eval/episode_return"]] == list(range(500, total + 1, 500))
