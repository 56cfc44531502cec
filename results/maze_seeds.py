"""The small maze's per-seed table of results/README.md §3d, read from the committed run folders.

One row per finished run of each seed whose vanilla and LEAST runs are both finished: the final
success and the success over all evaluations, the first evaluation with a success (and whether it
came before LEAST's start), the final path and L2 scores, the share of final evaluation episodes
and of the last 50 training episodes that end in the trap, the training episodes cut once LEAST was
active with their cut steps, and the replay buffer's quadrants at the last snapshot. Each seed's
quadrants split both agents at that seed's LEAST snapshot means, as the paper splits its two agents
(the report's quadrants pool the seeds).

Run: ``python results/maze_seeds.py [RUNS_DIR] [--write]`` (``--write`` replaces the table in
results/README.md between its ``maze-seeds`` markers; ``results/make_reports.sh`` does).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchrl_least.analysis import QUADRANTS, quadrant_fractions, read_eval_positions, read_snapshot  # noqa: E402
from torchrl_least.envs.maze_scores import in_trap, l2_score  # noqa: E402
from torchrl_least.report import find_runs, score_metric  # noqa: E402
from torchrl_least.training.diagnostics import STOP_STEPS_FILE, read_stop_steps  # noqa: E402
from torchrl_least.training.episode_log import read_train_episodes  # noqa: E402

START, END = "<!-- maze-seeds:start -->", "<!-- maze-seeds:end -->"
HEADER = ("seed", "agent", "final success", "success over all evaluations", "first evaluation with a success",
          "final path score", "final L2 score", "final evals in the trap", "last 50 training episodes in the trap",
          "training episodes cut once active", "cut step: median (10th–90th pct.)",
          "replay quadrants at the last snapshot (" + ", ".join(QUADRANTS) + ")")
LAST_TRAINING_EPISODES = 50
PLANNED_SEEDS, SEEDS_NEEDED = 5, 4  # the large maze runs only if LEAST succeeds more often in 4 of the 5 seeds


def _maze_size(task: str) -> str:
    if not task.startswith("pointmaze-"):
        raise ValueError(f"not a maze task: {task!r}")
    return task.removeprefix("pointmaze-")


def _snapshot(run) -> tuple[int, dict[str, np.ndarray]] | None:
    """The run's last ``least_snapshot_<frame>.npz`` (frame, arrays), or ``None``."""
    found = {int(path.stem.rsplit("_", 1)[1]): path for path in run.path.glob("least_snapshot_*.npz")
             if path.stem.rsplit("_", 1)[1].isdigit()}
    if not found:
        return None
    frame = max(found)
    return frame, read_snapshot(found[frame])


def _percent(value: float, digits: int = 0) -> str:
    return "—" if math.isnan(value) else f"{100 * value:.{digits}f} %"


def run_row(run, start: float, splits: tuple[float, float] | None) -> list[str]:
    """The table's cells for one run (``start``: the LEAST run's start frame of this seed)."""
    size = _maze_size(run.task)
    success = run.scalars["eval/success"]
    score = run.scalars[score_metric(run.task)]
    first = success[success[:, 1] > 0, 0]
    if first.size == 0:
        first_text = "none"
    else:
        first_text = f"{first.min():,.0f}" + (" (before LEAST's start)" if run.least and first.min() < start else "")
    positions = read_eval_positions(run.path / "eval_positions.csv")
    final_xy = positions[positions[:, 0] == positions[:, 0].max(), 2:]
    episodes = read_train_episodes(run.path)
    train_xy = np.stack([episodes["x"], episodes["y"]], axis=-1)[-LAST_TRAINING_EPISODES:]
    cut_text = steps_text = "—"
    if run.least:
        after = episodes["frames"] > start
        cut = episodes["cut"][after].astype(bool)
        cut_text = f"{cut.sum():,} of {after.sum():,} ({_percent(cut.mean() if cut.size else math.nan, 1)})"
        counts = read_stop_steps(run.path / STOP_STEPS_FILE) if (run.path / STOP_STEPS_FILE).exists() else None
        if counts is not None and counts.sum() > 0:
            # the step at which the rule cut (0-based), as the report's histogram counts it
            steps = np.repeat(np.arange(counts.size), counts.astype(np.int64))
            low, median, high = np.percentile(steps, [10, 50, 90])
            steps_text = f"{median:.0f} ({low:.0f}–{high:.0f})"
    quadrants_text = "—"
    snapshot = _snapshot(run)
    if snapshot is not None and splits is not None:
        frame, arrays = snapshot
        fractions = quadrant_fractions(arrays["q"], arrays["td_error"], *splits)
        quadrants_text = f"{frame:,}: " + ", ".join(f"{f:.3f}" for f in fractions)
    agent = "SAC+LEAST" if run.least else "SAC"
    return [str(run.seed), agent, _percent(success[-1, 1]), _percent(success[:, 1].mean(), 1), first_text,
            f"{score[-1, 1]:.1f}", f"{l2_score(final_xy, size).mean():.1f}", _percent(in_trap(final_xy, size).mean()),
            _percent(in_trap(train_xy, size).mean()), cut_text, steps_text, quadrants_text]


def seed_rows(runs_dir: Path) -> list[list[str]]:
    """Rows for every seed with a finished vanilla and a finished LEAST run, vanilla first."""
    runs = [run for run in find_runs(runs_dir)[0] if (run.path / "DONE").exists()]
    by_seed: dict[int, dict[bool, object]] = {}
    for run in runs:
        _maze_size(run.task)
        if run.least in by_seed.setdefault(run.seed, {}):
            raise ValueError(f"two finished {'LEAST' if run.least else 'vanilla'} runs of seed {run.seed} "
                             f"under {runs_dir}")
        by_seed[run.seed][run.least] = run
    rows = []
    for seed in sorted(by_seed):
        pair = by_seed[seed]
        if set(pair) != {False, True}:
            continue
        least = pair[True]
        start = float(least.config.get("least.start_frames") or 0)
        snapshot = _snapshot(least)
        splits = None
        if snapshot is not None:
            q, td_error = snapshot[1]["q"], snapshot[1]["td_error"]
            finite = np.isfinite(q) & np.isfinite(td_error)
            splits = float(q[finite].mean()), float(td_error[finite].mean())
        rows += [run_row(pair[False], start, splits), run_row(least, start, splits)]
    return rows


def large_maze_condition(rows: list[list[str]], planned: int = PLANNED_SEEDS, needed: int = SEEDS_NEEDED) -> str:
    """Whether the large maze is to be run: LEAST's final success above vanilla's in ``needed`` of ``planned`` seeds.

    Counts the seeds where it is, by the final success and by the success over all evaluations,
    and says whether the condition is met, can no longer be met, or is still open.

    Examples:
        >>> tied = [["0", "SAC", "0 %", "0.0 %"], ["0", "SAC+LEAST", "0 %", "0.0 %"]]
        >>> above = [["1", "SAC", "60 %", "37.3 %"], ["1", "SAC+LEAST", "70 %", "51.5 %"]]
        >>> large_maze_condition(tied).split(": ")[0]  # 4 seeds to run, 4 needed
        'still open'
        >>> large_maze_condition(tied + tied).split(": ")[0]  # at most 3 of 5 now
        'not met'
        >>> large_maze_condition(above * 4).split(": ")[0]
        'met'
    """
    def percent(cell: str) -> float:
        return float(cell.removesuffix(" %"))

    pairs = [(rows[i], rows[i + 1]) for i in range(0, len(rows) - 1, 2)]
    final = sum(percent(least[2]) > percent(vanilla[2]) for vanilla, least in pairs)
    overall = sum(percent(least[3]) > percent(vanilla[3]) for vanilla, least in pairs)
    remaining = planned - len(pairs)
    if final >= needed:
        decision = "met"
    elif final + remaining < needed:
        decision = "not met"
    else:
        decision = "still open"
    return (f"{decision}: LEAST's final success is above vanilla's in {final} of {len(pairs)} seeds run "
            f"({remaining} of {planned} to run; the large maze needs {needed} of {planned}); "
            f"by the success over all evaluations, in {overall} of {len(pairs)}")


def table(runs_dir: Path) -> str:
    rows = seed_rows(runs_dir)
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    lines += ["", f"The large maze's condition: {large_maze_condition(rows)}."]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs_dir", nargs="?", type=Path, default=ROOT / "results" / "pointmaze_small")
    parser.add_argument("--write", action="store_true", help="replace the table in results/README.md")
    args = parser.parse_args()
    text = table(args.runs_dir)
    if not args.write:
        print(text)
        return 0
    readme = ROOT / "results" / "README.md"
    content = readme.read_text()
    if START not in content or END not in content:
        raise SystemExit(f"results/README.md has no {START} ... {END} markers")
    content = re.sub(re.escape(START) + ".*?" + re.escape(END), lambda _: f"{START}\n{text}\n{END}", content,
                     flags=re.S)
    readme.write_text(content)
    print("[maze_seeds] wrote the per-seed table into results/README.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
