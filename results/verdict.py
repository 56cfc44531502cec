"""The verdict table that opens results/README.md, read from the committed run folders.

One row per experiment: task, algorithm, budget, seeds (done of planned), each agent's score IQM
[95 % CI], the probability of improvement P(LEAST > vanilla) [95 % CI], the single final
evaluation's IQM of both agents, frames to the vanilla agent's best mean evaluation (and their
ratio), the final success rate (mazes), the share of LEAST's training episodes cut once it was
active, and whether LEAST helped.

The rule, fixed on 2026-12-18 before any run of the fixed-count code was read, and not to be
changed after seeing new runs:

- A run's **score** is the mean normalized score of its last three evaluations (MuJoCo: 260k,
  280k and 300k frames; the maze: 190k, 195k and 200k). A single evaluation swings too much to
  carry a verdict (Walker2d's lead over its last three evaluations shrinks from 0.19 to 0.007).
- Per task and agent: the IQM of the scores over seeds, with its 95 % stratified-bootstrap
  interval (rliable).
- Per task: rliable's probability of improvement P(LEAST > vanilla) over the seeds' scores, with
  its 95 % stratified-bootstrap interval.
- **yes** when that interval lies above 0.5; **no** when the estimate is at or below 0.5;
  **unclear** otherwise. A row with fewer seeds than planned says so beside its verdict.

Normalized scores: MuJoCo by D4RL's random / expert returns, the maze's 0–100 path score / 100.

Run: ``python results/verdict.py [--write]`` (``--write`` replaces the table in results/README.md
between its ``verdict`` markers; ``results/make_reports.sh`` does).
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "results")]  # the package, and results/run_pairs.py


from torchrl_least.analysis import (  # noqa: E402
    group_curve,
    iqm_interval,
    normalize_scores,
    probability_of_improvement,
    sample_efficiency,
)
from torchrl_least.report import find_runs, group_runs, score_metric, vanilla_of  # noqa: E402
from torchrl_least.report.cuts import cut_share  # noqa: E402
from torchrl_least.report.runs import final_score  # noqa: E402
from torchrl_least.report.tables import replace_block  # noqa: E402
from torchrl_least.report.tables import table as markdown_table  # noqa: E402

# (folder, task, algorithm label, budget, planned seeds, the LEAST group's label)
EXPERIMENTS = (
    ("results/pointmaze_small", "pointmaze-small", "SAC", 200_000, 5, "SAC+LEAST"),
    ("results/walker2d_td3", "Walker2d-v5", "TD3", 300_000, 5, "TD3+LEAST"),
    ("results/hopper_td3", "Hopper-v5", "TD3", 300_000, 3, "TD3+LEAST"),
    ("results/halfcheetah_td3", "HalfCheetah-v5", "TD3", 300_000, 3, "TD3+LEAST"),
)
MARKERS = "verdict"  # results/README.md's <!-- verdict:start --> ... <!-- verdict:end -->
LAST_EVALUATIONS = 3  # a run's score: the mean of its last three evaluations


def _finished(run) -> bool:
    return (run.path / "DONE").exists() or run.path.parent.name == "seeds_0_1_2"  # the first runs predate DONE


def last_evaluations_score(run, metric: str, budget: int, count: int = LAST_EVALUATIONS) -> float:
    """The mean of ``metric`` over the run's last ``count`` evaluations, which must end at ``budget``.

    The evaluation period is read from the run's own log (the frames between its last two
    evaluations), so a run that missed an evaluation is an error, not a shorter mean.
    """
    logged = run.scalars.get(metric)
    if logged is None or len(logged) < count:
        raise ValueError(f"{run.path}: fewer than {count} evaluations of {metric}")
    frames, values = logged[-count:, 0], logged[-count:, 1]
    period = logged[-1, 0] - logged[-2, 0]
    expected = budget - period * np.arange(count - 1, -1, -1)
    if not np.array_equal(frames, expected):
        raise ValueError(f"{run.path}: the last {count} evaluations of {metric} are at {frames.tolist()}, "
                         f"expected {expected.tolist()}")
    return float(values.mean())


def _normalized(task: str, groups, score) -> dict[str, np.ndarray]:
    """Each group's runs' ``score(run, metric)``, normalized."""
    metric = score_metric(task)
    raw = {g.label: np.array([score(run, metric) for run in g.runs]) for g in groups}
    _, method = normalize_scores(task, [0.0])
    reference = None
    if method == "raw":
        best = max(float(np.nanmax(v)) for v in raw.values() if v.size)
        reference = (0.0, best) if best > 0 else None
    return {label: normalize_scores(task, values[np.isfinite(values)], reference)[0] for label, values in raw.items()}


def verdict(improvement) -> str:
    """The rule of the last column, from P(LEAST > vanilla) and its interval.

    Examples:
        >>> from torchrl_least.analysis import ProbabilityEstimate as P
        >>> verdict(P(0.9, 0.6, 1.0, "")), verdict(P(0.5, 0.1, 0.9, "")), verdict(P(0.7, 0.3, 1.0, ""))
        ('yes', 'no', 'unclear')
    """
    if improvement.probability <= 0.5:
        return "no"
    return "yes" if improvement.low > 0.5 else "unclear"


def _cut_share(group) -> float:
    """The mean over the LEAST runs of the share of their training episodes cut once active (their counters)."""
    shares = [share for share in (cut_share(run) for run in group.runs) if not math.isnan(share)]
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
            rows.append([task, algorithm, f"{budget:,}", f"0 of {planned}", *["—"] * 8, "not run yet"])
            continue
        seeds = sorted(set(least.seeds) & set(vanilla.seeds))
        scores = _normalized(task, [vanilla, least], functools.partial(last_evaluations_score, budget=budget))
        finals = _normalized(task, [vanilla, least], final_score)
        v_est, l_est = iqm_interval([scores[vanilla.label]]), iqm_interval([scores[least.label]])
        improvement = probability_of_improvement(scores[least.label], scores[vanilla.label])
        v_final, l_final = iqm_interval([finals[vanilla.label]]), iqm_interval([finals[least.label]])
        metric = score_metric(task)
        curves = [group_curve(g.scalars, metric) for g in (vanilla, least)]
        efficiency = sample_efficiency(*[(frames, values.mean(0)) for frames, values in curves])
        reached = efficiency.get("least_frames", math.nan)
        frames = (f"{efficiency['vanilla_frames']:,.0f} vs "
                  + ("not reached" if math.isnan(reached) else f"{reached:,.0f} ({efficiency['ratio']:.2f})"))
        maze = task.startswith("pointmaze-")
        success = f"{100 * _success(vanilla):.0f} % vs {100 * _success(least):.0f} %" if maze else "—"
        answer = verdict(improvement)
        if len(seeds) < planned:
            answer += f" ({len(seeds)} of {planned} seeds)"
        rows.append([task, algorithm, f"{budget:,}", f"{len(seeds)} of {planned}", _fmt_iqm(v_est), _fmt_iqm(l_est),
                     f"{improvement.probability:.2f} [{improvement.low:.2f}, {improvement.high:.2f}]",
                     f"{v_final.iqm:.3f} vs {l_final.iqm:.3f}", frames, success,
                     f"{100 * _cut_share(least):.1f} %", answer])
    return rows


def table() -> str:
    header = ["task", "algorithm", "frames", "seeds", "vanilla score IQM [95 % CI]", "LEAST score IQM [95 % CI]",
              "P(LEAST > vanilla) [95 % CI]", "final-evaluation IQM: vanilla vs LEAST",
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
