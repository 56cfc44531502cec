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
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "results")]  # the package, and results/run_pairs.py

import run_pairs  # noqa: E402

from torchrl_least.analysis import QUADRANTS, read_eval_positions  # noqa: E402
from torchrl_least.envs.maze_scores import in_trap, l2_score  # noqa: E402
from torchrl_least.report import score_metric  # noqa: E402
from torchrl_least.report.tables import table as markdown_table  # noqa: E402
from torchrl_least.training.episode_log import read_train_episodes  # noqa: E402

MARKERS = "maze-seeds"  # results/README.md's <!-- maze-seeds:start --> ... <!-- maze-seeds:end -->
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
    percent = run_pairs.percent
    cut_text = steps_text = "—"
    if run.least:
        cut_text, steps_text = run_pairs.cuts_text(episodes, start), run_pairs.cut_steps_text(run)
    agent = "SAC+LEAST" if run.least else "SAC"
    return [str(run.seed), agent, percent(success[-1, 1]), percent(success[:, 1].mean(), 1), first_text,
            f"{score[-1, 1]:.1f}", f"{l2_score(final_xy, size).mean():.1f}", percent(in_trap(final_xy, size).mean()),
            percent(in_trap(train_xy, size).mean()), cut_text, steps_text, run_pairs.quadrants_text(run, splits)]


def seed_rows(runs_dir: Path) -> list[list[str]]:
    """Rows for every seed with a finished vanilla and a finished LEAST run, vanilla first."""
    rows = []
    for vanilla, least in run_pairs.finished_pairs(runs_dir):
        _maze_size(least.task)
        start, splits = run_pairs.start_frame(least), run_pairs.seed_splits(least)
        rows += [run_row(vanilla, start, splits), run_row(least, start, splits)]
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
    lines = markdown_table(HEADER, rows) + ["", f"The large maze's condition: {large_maze_condition(rows)}."]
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
    run_pairs.write_readme_block(MARKERS, text)
    print("[maze_seeds] wrote the per-seed table into results/README.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
