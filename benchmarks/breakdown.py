"""Where a training frame's time goes: our recipe (LEAST off and on) beside the plain PyTorch loop.

A sampling profiler (py-spy, ``pip install -e ".[bench]"``) attaches to each run once its warm-up
and first training batch are behind it, records ``--duration`` seconds of the training phase, and
every sample is filed under the first category below whose rule matches a frame of its stack:

- ours: LEAST's value hook, LEAST's transform, the env step (gymnasium and MuJoCo), replay sample,
  replay write, the update, the policy forward (TorchRL / tensordict modules, the exploration
  module), TorchRL's env wrapper and transforms, collector and tensordict glue, bookkeeping (our
  metrics and logs, tqdm), other;
- the plain loop (``benchmarks/plain_loop.py``): the env step, replay sample, replay write, the
  update, the policy forward, the loop itself.

A category's ms per frame is its share of the samples times the run's ms per frame over the same
window (from the run's own progress readings), so the rows add up to the run's total. The order
matters: the hook runs inside the transform, which runs inside TorchRL's env wrapper, so each
sample goes to the innermost of our concerns that it is in.

    MUJOCO_GL=egl .venv/bin/python benchmarks/breakdown.py --algorithm sac
    MUJOCO_GL=egl .venv/bin/python benchmarks/breakdown.py --algorithm td3 --runs off plain --duration 60
"""

from __future__ import annotations

import argparse
import inspect
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import plain_loop  # noqa: E402
import throughput  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RUNS = ("off", "on", "plain")
RUN_LABELS = {"off": "ours, LEAST off", "on": "ours, LEAST on", "plain": "plain loop"}
TQDM_PROGRESS = re.compile(r"(\d+)/(\d+) \[")
PLAIN_PROGRESS = re.compile(r"\[plain_loop\] frames (\d+)")
RAW_FRAME = re.compile(r"^(?P<function>.*) \((?P<file>[^()]*):(?P<line>\d+)\)$")


@dataclass(frozen=True)
class Frame:
    """One Python frame of a py-spy sample: function, file (as py-spy shortens it) and line."""

    function: str
    file: str
    line: int


Stack = tuple[Frame, ...]
Rule = tuple[str, Callable[[Stack], bool]]


def parse_raw(text: str) -> Counter[Stack]:
    """py-spy's ``--format raw`` output (``frame;frame;... count``, root first) as stack counts."""
    stacks: Counter[Stack] = Counter()
    for line in text.splitlines():
        if not line.strip():
            continue
        frames, _, count = line.rpartition(" ")
        if not count.isdigit():
            raise ValueError(f"not a py-spy raw line (no sample count at its end): {line[:120]!r}")
        parsed = []
        for item in frames.split(";"):
            match = RAW_FRAME.match(item)
            parsed.append(Frame(match["function"], match["file"], int(match["line"])) if match
                          else Frame(item, "", 0))
        stacks[tuple(parsed)] += int(count)
    return stacks


def _any_file(*parts: str) -> Callable[[Stack], bool]:
    return lambda stack: any(part in frame.file for frame in stack for part in parts)


def _at_line(file_name: str, line: int) -> Callable[[Stack], bool]:
    return lambda stack: any(frame.file.endswith(file_name) and frame.line == line for frame in stack)


def recipe_lines(recipe: Path) -> dict[str, int]:
    """The recipe's lines that write the replay buffer and that sample it for an update (1-based)."""
    lines = recipe.read_text().splitlines()
    found = {}
    for name, needle in (("write", "replay_buffer.extend("), ("update", "update(replay_buffer.sample()")):
        numbers = [number for number, text in enumerate(lines, 1) if needle in text]
        if len(numbers) != 1:
            raise ValueError(f"{recipe.name}: expected one line with {needle!r}, found {len(numbers)}")
        found[name] = numbers[0]
    return found


def ours_rules(recipe: Path) -> list[Rule]:
    """The ordered categories of one of our recipes' samples."""
    lines = recipe_lines(recipe)
    at_update, in_replay = _at_line(recipe.name, lines["update"]), _any_file("torchrl/data/")
    return [
        ("LEAST value hook", _any_file("torchrl_least/modules/value_hook.py")),
        ("LEAST transform", _any_file("torchrl_least/transforms/")),
        ("env step (gymnasium + MuJoCo)", _any_file("gymnasium/", "mujoco/")),
        ("replay sample", lambda stack: at_update(stack) and in_replay(stack)),
        ("replay write", _at_line(recipe.name, lines["write"])),
        ("update", at_update),
        ("policy forward", _any_file("torchrl/modules/", "tensordict/nn/", "torchrl_least/modules/")),
        ("TorchRL env wrapper + transforms", _any_file("torchrl/envs/")),
        ("collector + tensordict glue", _any_file("torchrl/collectors/", "tensordict/")),
        ("bookkeeping (metrics, logs, tqdm)", _any_file("torchrl_least/training/", "tqdm/", "torchrl/record/")),
    ]


def _in_function(function: Callable) -> Callable[[Stack], bool]:
    function = inspect.unwrap(function)  # torch.no_grad's wrapper lives in torch's file, not the loop's
    source, first = inspect.getsourcelines(function)
    last = first + len(source) - 1
    name = Path(inspect.getsourcefile(function)).name
    return lambda stack: any(frame.file.endswith(name) and first <= frame.line <= last for frame in stack)


def _any_of(*predicates: Callable[[Stack], bool]) -> Callable[[Stack], bool]:
    return lambda stack: any(predicate(stack) for predicate in predicates)


PLAIN_RULES: list[Rule] = [
    ("env step (gymnasium + MuJoCo)", _any_file("gymnasium/", "mujoco/")),
    ("replay sample", _in_function(plain_loop.Replay.sample)),
    ("replay write", _in_function(plain_loop.Replay.add)),
    ("update", _any_of(_in_function(plain_loop.TD3.update), _in_function(plain_loop.SAC.update))),
    ("policy forward", _any_of(_in_function(plain_loop.TD3.act), _in_function(plain_loop.SAC.act))),
    ("the loop itself", _in_function(plain_loop.train)),
]
OTHER = "other"


def categorise(stacks: Counter[Stack], rules: list[Rule]) -> Counter[str]:
    """Sample counts per category: each stack goes to the first rule that matches it, else ``other``."""
    counts: Counter[str] = Counter()
    for stack, count in stacks.items():
        counts[next((name for name, matches in rules if matches(stack)), OTHER)] += count
    return counts


def window_rate(readings: list[tuple[float, int]], start: float, end: float) -> float:
    """Frames per second between the first and the last progress reading inside ``[start, end]``."""
    inside = [(t, frames) for t, frames in readings if start <= t <= end]
    if len(inside) < 2 or inside[-1][1] <= inside[0][1]:
        raise RuntimeError(f"{len(inside)} progress reading(s) inside the profiled window: too few to give its "
                           "frames/s; raise --duration")
    (t0, f0), (t1, f1) = inside[0], inside[-1]
    return (f1 - f0) / (t1 - t0)


@dataclass
class Profile:
    """One profiled run: its frames/s over the window and its samples per category."""

    fps: float
    counts: Counter[str] = field(default_factory=Counter)

    def ms_per_frame(self, category: str) -> float:
        return 1000.0 / self.fps * self.counts[category] / max(1, sum(self.counts.values()))


class _Progress:
    """Reads a child's stderr in a thread and keeps ``(time, frames)`` readings of its progress."""

    def __init__(self, proc: subprocess.Popen, pattern: re.Pattern) -> None:
        self.readings: list[tuple[float, int]] = []
        self.tail = ""
        self._thread = threading.Thread(target=self._read, args=(proc.stderr, pattern), daemon=True)
        self._thread.start()

    def _read(self, stream, pattern: re.Pattern) -> None:
        pending = ""
        while chunk := stream.read1(4096) if hasattr(stream, "read1") else stream.read(4096):
            pending += chunk.decode(errors="replace")
            *pieces, pending = re.split(r"[\r\n]", pending)
            for piece in pieces:
                if match := pattern.search(piece):
                    self.readings.append((time.monotonic(), int(match[1])))
            self.tail = (self.tail + "".join(pieces))[-3000:]

    def frames(self) -> int:
        return self.readings[-1][1] if self.readings else 0


def profile_command(command: list[str], pattern: re.Pattern, start_frames: int, args: argparse.Namespace,
                    raw_path: Path) -> tuple[float, str]:
    """Runs ``command``, profiles it from ``start_frames`` on for ``args.duration`` s; its rate and raw samples."""
    py_spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(py_spy).exists():
        raise SystemExit('py-spy is not installed: pip install -e ".[bench]"')
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=throughput._environment(args.threads))
    progress = _Progress(proc, pattern)
    try:
        deadline = time.monotonic() + args.start_timeout
        while progress.frames() < start_frames:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{command[1]} reached {progress.frames()} of the {start_frames} frames "
                                   f"before profiling (exit code {proc.poll()}):\n{progress.tail[-2000:]}")
            time.sleep(0.2)
        start = time.monotonic()
        subprocess.run([py_spy, "record", "--pid", str(proc.pid), "--nonblocking", "--rate", str(args.rate),
                        "--duration", str(args.duration), "--format", "raw", "--output", str(raw_path)],
                       check=True, capture_output=True)
        end = time.monotonic()
        if proc.poll() is not None:
            raise RuntimeError(f"{command[1]} ended inside the profiled window: raise --train-frames")
        return window_rate(progress.readings, start, end), raw_path.read_text()
    finally:
        proc.kill()
        proc.wait()


def profile_run(run: str, args: argparse.Namespace, workdir: Path) -> Profile:
    """Profiles one run (``off``, ``on`` or ``plain``) and files its samples by category."""
    raw_path = workdir / f"{args.algorithm}_{run}.txt"
    if run == "plain":
        command = [sys.executable, str(ROOT / "benchmarks" / "plain_loop.py"), "--algorithm", args.algorithm,
                   "--env", args.env, "--warmup-frames", str(args.warmup_frames), "--train-frames",
                   str(args.train_frames), "--threads", str(args.threads), "--progress-every", "50"]
        fps, raw = profile_command(command, PLAIN_PROGRESS, args.warmup_frames + args.frames_per_batch, args,
                                   raw_path)
        return Profile(fps, categorise(parse_raw(raw), PLAIN_RULES))
    recipe = ROOT / "recipes" / f"{args.algorithm}_least.py"
    command = throughput.recipe_command(args.algorithm, run == "on", args, workdir / run, threads=args.threads)
    fps, raw = profile_command(command, TQDM_PROGRESS, args.warmup_frames + args.frames_per_batch, args, raw_path)
    profile = Profile(fps, categorise(parse_raw(raw), ours_rules(recipe)))
    if run == "on" and not profile.counts["LEAST value hook"] + profile.counts["LEAST transform"]:
        raise RuntimeError("LEAST on: no sample in LEAST's transform or hook, so LEAST did not run in the window")
    return profile


def table(profiles: dict[str, Profile], rules: list[str]) -> str:
    """A markdown table: ms per frame per category (rows) and run (columns), then the totals."""
    runs = list(profiles)
    header = "| ms per frame | " + " | ".join(RUN_LABELS[run] for run in runs) + " |"
    lines = [header, "|---" * (len(runs) + 1) + "|"]
    for category in [*rules, OTHER]:
        cells = [profiles[run].ms_per_frame(category) if category in profiles[run].counts else None for run in runs]
        if all(cell is None for cell in cells):
            continue
        lines.append(f"| {category} | " + " | ".join("—" if cell is None else f"{cell:.2f}" for cell in cells) + " |")
    lines.append("| **total** | " + " | ".join(f"**{1000 / profiles[run].fps:.2f}**" for run in runs) + " |")
    lines.append("| frames/s in the window | " + " | ".join(f"{profiles[run].fps:.1f}" for run in runs) + " |")
    lines.append("| samples | " + " | ".join(str(sum(profiles[run].counts.values())) for run in runs) + " |")
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithm", choices=["td3", "sac"], default="sac")
    parser.add_argument("--runs", nargs="+", choices=RUNS, default=list(RUNS))
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--duration", type=int, default=40, help="seconds profiled per run")
    parser.add_argument("--rate", type=int, default=250, help="py-spy samples per second")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run (the recipes' default: 1)")
    parser.add_argument("--warmup-frames", type=int, default=1000, help="random-action frames before training")
    parser.add_argument("--train-frames", type=int, default=20000,
                        help="training budget of each run: more than the window needs (the run is stopped after it)")
    parser.add_argument("--frames-per-batch", type=int, default=200, help="our recipes' collector batch")
    parser.add_argument("--num-envs", type=int, default=1,
                        help="our recipes' collector.num_envs (batched envs); the plain loop steps one, so it is "
                             "left out above one")
    parser.add_argument("--start-timeout", type=float, default=300.0, help="seconds to reach the profiled phase")
    parser.add_argument("--save-raw", type=Path, default=None, help="keep py-spy's raw samples in this folder")
    args = parser.parse_args(argv)
    if args.num_envs < 1 or args.frames_per_batch % args.num_envs:
        parser.error(f"--num-envs must be >= 1 and divide --frames-per-batch, got {args.num_envs} and "
                     f"{args.frames_per_batch}")
    if args.num_envs > 1 and "plain" in args.runs:
        parser.error("the plain loop steps one env: with --num-envs above 1, pass --runs off on")
    if args.duration < 5:
        parser.error(f"--duration must be >= 5 s (a few progress readings), got {args.duration}")
    if args.rate < 1 or args.threads < 1:
        parser.error("--rate and --threads must be >= 1")
    if args.warmup_frames < max(plain_loop.BATCH, throughput.EPISODE_LENGTH) or args.warmup_frames % args.frames_per_batch:
        parser.error(f"--warmup-frames must be >= {throughput.EPISODE_LENGTH} (LEAST's first episode) and a "
                     f"multiple of --frames-per-batch, got {args.warmup_frames}")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        workdir = args.save_raw or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        profiles = {}
        for run in args.runs:
            print(f"profiling {RUN_LABELS[run]} ({args.algorithm}) for {args.duration} s...", flush=True)
            profiles[run] = profile_run(run, args, workdir)
    rules = [name for name, _ in ours_rules(ROOT / "recipes" / f"{args.algorithm}_least.py")]
    rules += [name for name, _ in PLAIN_RULES if name not in rules]
    envs = "one env" if args.num_envs == 1 else f"{args.num_envs} batched envs"
    print(f"\n{throughput.machine()}; {args.algorithm.upper()} on {args.env}, {envs}, UTD 1, batch 256, "
          f"{args.threads} thread(s), py-spy at {args.rate} Hz for {args.duration} s per run\n")
    print(table(profiles, rules))


if __name__ == "__main__":
    main()
