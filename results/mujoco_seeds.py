"""A MuJoCo experiment's per-seed table (TD3 vs TD3+LEAST) for results/README.md, read from the committed run folders.

One row per finished run of each seed whose vanilla and LEAST runs are both finished: the final
and the best evaluation return, the first evaluation at which the run reached its seed's vanilla
best, the training episodes LEAST cut once active and their cut steps, the steps per training
episode before and after LEAST's start (both agents: the vanilla run is the yardstick), β and σ
once active, the shadow evaluation (the share of evaluation episodes the rule would cut, and the
returns of the would-cut and of the kept), and the replay quadrants at the last snapshot, split at
the seed's LEAST snapshot means. The report pools the seeds; this table shows what each did.

Run: ``python results/mujoco_seeds.py RUNS_DIR [--write NAME]`` (``--write`` replaces the table in
results/README.md between its ``<!-- NAME:start -->`` and ``<!-- NAME:end -->`` markers;
``results/make_reports.sh`` writes Walker2d's as ``walker2d-seeds``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "results")]  # the package, and results/run_pairs.py

import run_pairs  # noqa: E402

from torchrl_least.analysis import QUADRANTS  # noqa: E402
from torchrl_least.report.cuts import mean_after  # noqa: E402
from torchrl_least.report.tables import table as markdown_table  # noqa: E402
from torchrl_least.training.episode_log import read_train_episodes  # noqa: E402

HEADER = ("seed", "agent", "final return", "best evaluation (frame)",
          "first evaluation at the seed's vanilla best", "training episodes cut once active", "cut step: median (10th–90th pct.)",
          "steps per training episode, before → after LEAST's start", "β once active: mean (max)",
          "σ once active: mean", "eval episodes the shadow view would cut", "return of the would-cut / kept",
          "replay quadrants at the last snapshot (" + ", ".join(QUADRANTS) + ")")


def _number(value: float, digits: int = 0) -> str:
    return "—" if math.isnan(value) else f"{value:,.{digits}f}"


def run_row(run, start: float, vanilla_best: float, splits: tuple[float, float] | None) -> list[str]:
    """The table's cells for one run (``start``: the seed's LEAST start frame; ``vanilla_best``: its vanilla best)."""
    returns = run.scalars["eval/episode_return"]
    best = int(np.argmax(returns[:, 1]))
    reached = returns[returns[:, 1] >= vanilla_best, 0]
    reached_text = f"{reached.min():,.0f}" if reached.size else "not reached"
    episodes = read_train_episodes(run.path)
    percent = run_pairs.percent
    cut_text = lengths_text = "—"
    if episodes is not None and len(episodes["length"]):
        after = episodes["frames"] > start
        lengths_text = f"{_number(episodes['length'][~after].mean())} → {_number(episodes['length'][after].mean())}"
        if run.least:
            cut_text = run_pairs.cuts_text(episodes, start)
    least_cells = ["—"] * 5
    if run.least:
        def logged(metric: str, reduce=np.nanmean) -> float:  # a metric's logged values once LEAST is active
            return mean_after(run, metric, start, reduce)

        least_cells = [
            run_pairs.cut_steps_text(run),
            f"{logged('least/stop_rate'):.2f} ({logged('least/stop_rate', np.nanmax):.2f})",
            f"{logged('train/sigma'):.3f}",
            percent(logged("eval/would_cut_fraction"), 1),
            f"{_number(logged('eval/would_cut_return'))} / {_number(logged('eval/kept_return'))}",
        ]
    agent = f"{run.algorithm.upper()}+LEAST" if run.least else run.algorithm.upper()
    best_text = f"{returns[best, 1]:,.0f} ({returns[best, 0]:,.0f})"
    return [str(run.seed), agent, f"{returns[-1, 1]:,.0f}", best_text, reached_text, cut_text, least_cells[0],
            lengths_text, *least_cells[1:], run_pairs.quadrants_text(run, splits)]


def seed_rows(runs_dir: Path) -> list[list[str]]:
    """Rows for every seed with a finished vanilla and a finished LEAST run, vanilla first."""
    rows = []
    for vanilla, least in run_pairs.finished_pairs(runs_dir):
        start, splits = run_pairs.start_frame(least), run_pairs.seed_splits(least)
        vanilla_best = float(vanilla.scalars["eval/episode_return"][:, 1].max())
        rows += [run_row(vanilla, start, vanilla_best, splits), run_row(least, start, vanilla_best, splits)]
    return rows


def table(runs_dir: Path) -> str:
    return "\n".join(markdown_table(HEADER, seed_rows(runs_dir)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs_dir", type=Path, help="an experiment's folder of vanilla_seedN / least_seedN runs")
    parser.add_argument("--write", metavar="NAME", help="replace the table in results/README.md between NAME's markers")
    args = parser.parse_args()
    if not args.runs_dir.is_dir():
        raise SystemExit(f"runs_dir: no folder {args.runs_dir}")
    text = table(args.runs_dir)
    if not args.write:
        print(text)
        return 0
    run_pairs.write_readme_block(args.write, text)
    print(f"[mujoco_seeds] wrote {args.runs_dir.name}'s per-seed table into results/README.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
