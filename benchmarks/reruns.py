"""Reruns and resumes, bit for bit, at a longer budget than the tests': the checks of issue 13.

Runs a recipe (SAC+LEAST by default) twice with one seed, one thread each, side by side, and
compares every logged scalar (wall-clock ``time/*`` aside), the LEAST decisions (the cut-step
histogram) and the final checkpoint's state (reflection sets, β, counters, networks). With
``--resume-at F`` the second run is interrupted at its checkpoint at ``F`` frames (a run to
``F`` frames, then ``resume=``), so it checks that a resume equals the uninterrupted run. With
``--against REF`` the second run (and its resume) runs the code of commit ``REF`` (a ``git archive``
of it), so it checks that a refactor left behaviour unchanged, bit for bit.

    MUJOCO_GL=egl .venv/bin/python benchmarks/reruns.py --task Hopper-v5 --frames 10000
    MUJOCO_GL=egl .venv/bin/python benchmarks/reruns.py --task pointmaze-small --frames 10000 --resume-at 5000
    MUJOCO_GL=egl .venv/bin/python benchmarks/reruns.py --algorithm redq --num-envs 2 --log-every 3 \
        --frames 4000 --resume-at 2000
    MUJOCO_GL=egl .venv/bin/python benchmarks/reruns.py --task Hopper-v5 --frames 10000 --against ccdcf2c
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from throughput import cpu_model  # noqa: E402 - a sibling script (this folder)

from torchrl_least.analysis import read_scalars  # noqa: E402
from torchrl_least.training import STOP_STEPS_FILE, find_checkpoint, load_checkpoint  # noqa: E402


def command(args, log_dir: Path, frames: int, resume: Path | None = None, root: Path = ROOT) -> list[str]:
    recipe = [sys.executable, str(root / "recipes" / f"{args.algorithm}_least.py")]
    if resume is not None:
        return [*recipe, f"resume={resume}", f"collector.total_frames={frames}", f"hydra.run.dir={log_dir}/hydra2"]
    return [
        *recipe, f"env.name={args.task}", f"seed={args.seed}", "num_threads=1", f"collector.total_frames={frames}",
        "collector.init_random_frames=1000", "collector.frames_per_batch=500", f"least.start_frames={args.frames // 4}",
        "least.init_episodes=5", f"logger.log_every={args.log_every}", f"collector.num_envs={args.num_envs}", "logger.eval_every=2500", "logger.eval_episodes=2",
        "logger.backend=csv", "checkpoint.every=2500", "checkpoint.save_buffer=true", f"logger.log_dir={log_dir}",
        f"hydra.run.dir={log_dir}/hydra", "resume=null",
    ]


def run_all(commands: list[tuple[list[str], Path]], workdir: Path) -> None:
    """Runs ``(command, code root)`` pairs side by side; each imports the package from its root."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    procs = [subprocess.Popen(c, cwd=workdir, env=dict(env, PYTHONPATH=str(root)), stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
             for c, root in commands]
    for proc in procs:
        _, err = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(f"a run failed:\n{err[-3000:]}")


def checkout(ref: str, into: Path) -> Path:
    """The committed tree of ``ref`` in ``into`` (``git archive``), to run an older commit's code."""
    into.mkdir()
    try:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], check=True, capture_output=True).stdout
    except subprocess.CalledProcessError as error:
        raise SystemExit(f"--against {ref!r}: not a commit of this repository ({error.stderr.decode().strip()})") from None
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def differences(a, b, path: str = "") -> list[str]:
    if isinstance(a, dict):
        if a.keys() != b.keys():
            return [f"{path}: keys differ"]
        return [d for key in a for d in differences(a[key], b[key], f"{path}/{key}")]
    if isinstance(a, (list, tuple)):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in differences(x, y, f"{path}[{i}]")]
    if torch.is_tensor(a):
        same = a.shape == b.shape and torch.equal(torch.nan_to_num(a.double(), 1e300), torch.nan_to_num(b.double(), 1e300))
        return [] if same else [path]
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return []  # a counter never set (LEAST's last_entropy before its first entropy step) is NaN in both
    return [] if a == b else [path]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algorithm", default="sac", choices=["td3", "sac", "redq"])
    parser.add_argument("--task", default="Hopper-v5")
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--resume-at", type=int, default=None, help="interrupt the second run at this checkpoint")
    parser.add_argument("--num-envs", type=int, default=1, help="training envs (a SerialEnv when > 1)")
    parser.add_argument("--log-every", type=int, default=1,
                        help="batches per log window (> 1 puts a checkpoint inside a window)")
    parser.add_argument("--against", default=None, metavar="REF",
                        help="run the second run with the code of this commit (checks a refactor)")
    args = parser.parse_args()
    print(f"[reruns] {cpu_model()}, torch {torch.__version__}, "
          f"{args.algorithm} on {args.task}, {args.frames} frames, seed {args.seed}")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        first, second = workdir / "first", workdir / "second"
        other = checkout(args.against, workdir / "code") if args.against else ROOT
        second_frames = args.resume_at or args.frames
        run_all([(command(args, first, args.frames), ROOT),
                 (command(args, second, second_frames, root=other), other)], workdir)
        if args.resume_at:
            run_all([(command(args, second, args.frames, resume=second, root=other), other)], workdir)
        after = args.resume_at or 0
        a, b = read_scalars(first), read_scalars(second)
        names = sorted(n for n in a if not n.startswith("time/") and n != "eval/time")
        rows = mismatched = 0
        for name in names:
            rows_a, rows_b = a[name][a[name][:, 0] > after], b[name][b[name][:, 0] > after]
            rows += len(rows_a)
            if rows_a.shape != rows_b.shape or not np.array_equal(rows_a, rows_b, equal_nan=True):
                mismatched += 1
                print(f"[reruns] differs: {name}")
        stops = [(run / STOP_STEPS_FILE).read_text() for run in (first, second)]
        states = [load_checkpoint(find_checkpoint(run)) for run in (first, second)]
        state_diff = differences(states[0]["state_dicts"], states[1]["state_dicts"])
        cuts = int(states[0]["state_dicts"]["least"]["_extra_state"]["num_cuts"])
    what = f"resumed at {args.resume_at} vs uninterrupted" if args.resume_at else "rerun vs run"
    if args.against:
        what += f" ({args.against}'s code vs this tree's)"
    same = mismatched == 0 and stops[0] == stops[1] and not state_diff
    print(f"[reruns] {what}: {len(names)} scalars, {rows} rows after frame {after}, {mismatched} differ; "
          f"cut histograms {'equal' if stops[0] == stops[1] else 'differ'} ({cuts} cuts); final state "
          f"{'equal' if not state_diff else 'differs at ' + ', '.join(state_diff[:5])} | "
          f"{'BIT FOR BIT' if same else 'NOT REPRODUCED'} | {time.perf_counter() - start:.0f} s")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
