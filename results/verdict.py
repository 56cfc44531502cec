"""The verdict table that opens results/README.md, read from the committed run folders.

One row per experiment: task, algorithm, budget, seeds (done of planned), the final IQM of the
normalized scores [95 % CI] of both agents, frames to the vanilla agent's best mean evaluation
(and their ratio), the final success rate (mazes), the share of LEAST's training episodes cut once
it was active, and whether LEAST helped, with the reason. The rule for the last column, fixed
before the runs were read:

- *unclear*: fewer seeds than planned, or LEAST's IQM is above vanilla's but its interval
  reaches down to vanilla's IQM;
- *yes*: LEAST's whole interval lies above vanilla's IQM (and, on a maze, it succeeds more often);
- *no*: LEAST's IQM is at or below vanilla's, or, on a maze, neither agent reaches the goal.

Run: ``python results/verdict.py [--write]`` (``--write`` replaces the table in results/README.md
between its ``verdict`` markers; ``results/make_reports.sh`` does).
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

from torchrl_least.analysis import group_curve, iqm_interval, normalize_scores, sample_efficiency  # noqa: E402
from torchrl_least.report import find_runs, group_runs, score_metric, vanilla_of  # noqa: E402
from torchrl_least.report.runs import final_score  # noqa: E402
from torchrl_least.report.tables import replace_block  # noqa: E402
from torchrl_least.report.tables import table as markdown_table  # noqa: E402
from torchrl_least.training.episode_log import read_train_episodes  # noqa: E402

# (folder, task, algorithm label, budget, planned seeds, the LEAST group's label)
EXPERIMENTS = (
    ("results/pointmaze_small", "pointmaze-small", "SAC", 200_000, 5, "SAC+LEAST"),
    ("results/walker2d_td3", "Walker2d-v5", "TD3", 300_000, 3, "TD3+LEAST"),
    ("results/hopper_td3", "Hopper-v5", "TD3", 300_000, 3, "TD3+LEAST"),
    ("results/halfcheetah_td3", "HalfCheetah-v5", "TD3", 300_000, 3, "TD3+LEAST"),
)
MARKERS = "verdict"  # results/README.md's <!-- verdict:start --> ... <!-- verdict:end -->


def _finished(run) -> bool:
    return (run.path / "DONE").exists() or run.path.parent.name == "seeds_0_1_2"  # the first runs predate DONE


def _normalized(task: str, groups) -> dict[str, np.ndarray]:
    metric = score_metric(task)
    raw = {g.label: np.array([final_score(run, metric) for run in g.runs]) for g in groups}
    _, method = normalize_scores(task, [0.0])
    reference = None
    if method == "raw":
        best = max(float(np.nanmax(v)) for v in raw.values() if v.size)
        reference = (0.0, best) if best > 0 else None
    return {label: normalize_scores(task, values[np.isfinite(values)], reference)[0] for label, values in raw.items()}


def _cut_share(group) -> float:
    """Share of the LEAST runs' training episodes cut once active (train_episodes.csv, else the logged windows)."""
    shares = []
    for run in group.runs:
        start = float(run.config.get("least.start_frames") or 0)
        episodes = read_train_episodes(run.path)
        if episodes is not None and len(episodes["cut"]):
            share = run_pairs.cut_share(episodes, start)
            if not math.isnan(share):
                shares.append(share)
            continue
        logged = run.scalars.get("least/cut_fraction")
        if logged is not None and len(logged):
            values = logged[logged[:, 0] > start, 1]
            if values.size:
                shares.append(float(values.mean()))
    return float(np.mean(shares)) if shares else math.nan


def _success(group) -> float:
    values = [final_score(run, "eval/success") for run in group.runs]
    values = [v for v in values if not math.isnan(v)]
    return float(np.mean(values)) if values else math.nan


def _fmt_iqm(estimate) -> str:
    return f"{estimate.iqm:.3f} [{estimate.low:.3f}, {estimate.high:.3f}]"


def verdict_rows() -> list[list[str]]:
    rows = []
    for folder, task, algorithm, budget, planned, least_label in EXPERIMENTS:
        path = ROOT / folder
        runs = [run for run in (find_runs(path)[0] if path.is_dir() else []) if _finished(run) and run.task == task]
        groups = group_runs(runs)
        least = next((g for g in groups if g.label == least_label), None)
        vanilla = vanilla_of(least, groups) if least is not None else None
        if least is None or vanilla is None:
            rows.append([task, algorithm, f"{budget:,}", f"0 of {planned}", "—", "—", "—", "—", "—",
                         "not run yet"])
            continue
        seeds = sorted(set(least.seeds) & set(vanilla.seeds))
        finals = _normalized(task, [vanilla, least])
        v_est, l_est = iqm_interval([finals[vanilla.label]]), iqm_interval([finals[least.label]])
        metric = score_metric(task)
        curves = [group_curve(g.scalars, metric) for g in (vanilla, least)]
        efficiency = sample_efficiency(*[(frames, values.mean(0)) for frames, values in curves])
        reached = efficiency.get("least_frames", math.nan)
        frames = (f"{efficiency['vanilla_frames']:,.0f} vs "
                  + ("not reached" if math.isnan(reached) else f"{reached:,.0f} ({efficiency['ratio']:.2f})"))
        maze = task.startswith("pointmaze-")
        success = f"{100 * _success(vanilla):.0f} % vs {100 * _success(least):.0f} %" if maze else "—"
        if len(seeds) < planned:
            verdict = f"unclear: {len(seeds)} of {planned} seeds run"
        elif maze and _success(vanilla) == 0 and _success(least) == 0:
            verdict = "no: neither agent reaches the goal"
        elif l_est.iqm <= v_est.iqm:
            verdict = "no: LEAST's IQM is not above vanilla's"
        elif l_est.low > v_est.iqm and (not maze or _success(least) > _success(vanilla)):
            verdict = "yes: LEAST's interval lies above vanilla's IQM"
        else:
            verdict = "unclear: higher IQM, overlapping interval"
        rows.append([task, algorithm, f"{budget:,}", f"{len(seeds)} of {planned}", _fmt_iqm(v_est), _fmt_iqm(l_est),
                     frames, success, f"{100 * _cut_share(least):.1f} %", verdict])
    return rows


def table() -> str:
    header = ["task", "algorithm", "frames", "seeds", "vanilla final IQM [95 % CI]", "LEAST final IQM [95 % CI]",
              "frames to vanilla's best: vanilla vs LEAST (ratio)", "final success (maze)",
              "training episodes cut once active", "did LEAST help here?"]
    return "\n".join(markdown_table(header, verdict_rows()))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--write", action="store_true", help="replace the table in results/README.md")
    args = parser.parse_args()
    text = table()
    if not args.write:
        print(text)
        return 0
    readme = ROOT / "results" / "README.md"
    readme.write_text(replace_block(readme.read_text(), MARKERS, text))
    print("[verdict] wrote the table into results/README.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
