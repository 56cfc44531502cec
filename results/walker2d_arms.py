"""Walker2d's 2 × 2 of cuts and noise (results/README.md §4a): the four arms' table and learning curves.

The arms (``run_pairs.ARMS``): TD3 (neither), TD3+LEAST (cuts and the noise schedule), cuts only
(``noise.sigma_max`` = σ*, so σ stays TD3's) and noise only (``least.noise_only``: the rule runs
in shadow and its would-cuts drive β and σ; nothing is cut). Only seeds whose four runs are all
finished count, so every arm is compared over the same seeds, and within a seed all four are one
run until LEAST's start.

Per arm: the verdict's score (the mean normalized score of the last three evaluations,
``results/verdict.py``) as an IQM over seeds with its 95 % stratified-bootstrap interval;
P(arm > TD3) with its interval; the final evaluation's IQM; the training episodes cut once LEAST
was active (noise only: would have cut), from the transform's counters; β and σ once active;
the steps per training episode once active (TD3: after its seed's LEAST start); whether the arm
helps, by the verdict's rule applied to P(arm > TD3). The figure: the four arms' evaluation
returns, mean over the seeds with the seeds' range shaded.

The plain answer (fixed on 2026-12-21 before seed 2's noise-only arm or any seed-4 run was read,
and not to be changed after): with all five seeds' four arms finished, each LEAST arm gets the
verdict's yes / no / unclear on P(arm > TD3); then the answer to "what helps on Walker2d at 300k
frames" is **the cuts** when cuts only is yes and noise only is not, **the noise** when noise only
is yes and cuts only is not, **the cuts, and the noise, each alone** when both are, **both
together** when only TD3+LEAST is, **neither** when all three are no, and **not settled** (naming
the unclear arms) otherwise. With fewer seeds it says which are still missing.

Run: ``python results/walker2d_arms.py [RUNS_DIR] [--write NAME] [--figure PNG]`` (``--write``
replaces the table between results/README.md's ``<!-- NAME:start/end -->`` markers;
``results/make_reports.sh`` writes ``walker2d-arms`` and ``results/walker2d_td3/arms.png``).
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "results")]  # the package, and results/run_pairs.py, verdict.py

import run_pairs  # noqa: E402
import verdict  # noqa: E402

from torchrl_least.analysis import iqm_interval, probability_of_improvement  # noqa: E402
from torchrl_least.analysis.plots import get_pyplot, save_figure  # noqa: E402
from torchrl_least.report.cuts import cut_share, mean_after  # noqa: E402
from torchrl_least.report.runs import final_score  # noqa: E402
from torchrl_least.report.tables import table as markdown_table  # noqa: E402
from torchrl_least.training.episode_log import read_train_episodes  # noqa: E402

TASK, BUDGET = "Walker2d-v5", 300_000
LABELS = {"vanilla": "TD3", "least": "TD3+LEAST", "cuts": "cuts only", "noise": "noise only"}
WHAT_ACTS = {"vanilla": "neither", "least": "cuts and noise", "cuts": "cuts (σ = σ*)", "noise": "noise (nothing cut)"}
PLANNED_SEEDS = (0, 1, 2, 3, 4)
HEADER = ("arm", "what acts", "seeds", "score IQM [95 % CI]", "P(arm > TD3) [95 % CI]", "helps? (the verdict's rule)",
          "final-evaluation IQM",
          "training episodes cut once active (noise only: would-cut)", "β once active", "σ once active",
          "steps per training episode once active")


def complete_seeds(runs_dir: Path) -> dict[int, dict[str, run_pairs.Run]]:
    """``seed -> {arm: run}`` for the seeds whose four arms are all finished."""
    return {seed: arms for seed, arms in run_pairs.finished_arms(runs_dir).items() if set(arms) == set(run_pairs.ARMS)}


def episode_length_after(run, start: float) -> float:
    episodes = read_train_episodes(run.path)
    if episodes is None:
        return math.nan
    lengths = episodes["length"][episodes["frames"] > start]
    return float(lengths.mean()) if lengths.size else math.nan


def _mean(values) -> str:
    values = [v for v in values if not math.isnan(v)]
    return "—" if not values else f"{np.mean(values):.3f}"


def _interval(estimate) -> str:
    return f"{estimate.iqm:.3f} [{estimate.low:.3f}, {estimate.high:.3f}]"


def arm_rows(seeds: dict[int, dict[str, run_pairs.Run]]) -> list[list[str]]:
    """One row per arm over ``seeds`` (each seed's four finished runs)."""
    groups = [SimpleNamespace(label=name, runs=[seeds[s][name] for s in sorted(seeds)]) for name in run_pairs.ARMS]
    scores = verdict._normalized(TASK, groups, functools.partial(verdict.last_evaluations_score, budget=BUDGET))
    finals = verdict._normalized(TASK, groups, final_score)
    starts = {s: run_pairs.start_frame(arms["least"]) for s, arms in seeds.items()}
    rows = []
    for name in run_pairs.ARMS:
        runs = {s: seeds[s][name] for s in sorted(seeds)}
        if name == "vanilla":
            improvement, helps, cut, beta, sigma = "—", "—", "—", "—", "—"
        else:
            p = probability_of_improvement(scores[name], scores["vanilla"])
            improvement = f"{p.probability:.2f} [{p.low:.2f}, {p.high:.2f}]"
            helps = verdict.verdict(p)
            counter = "least/num_would_cut" if name == "noise" else "least/num_cuts"
            shares = [cut_share(run, counter) for run in runs.values()]
            cut = run_pairs.percent(float(np.nanmean(shares)) if not all(map(math.isnan, shares)) else math.nan, 1)
            beta = _mean([mean_after(run, "least/stop_rate", run_pairs.start_frame(run)) for run in runs.values()])
            sigma = _mean([mean_after(run, "train/sigma", run_pairs.start_frame(run)) for run in runs.values()])
        if name == "vanilla":
            sigma = _mean([mean_after(run, "train/sigma", starts[s]) for s, run in runs.items()])
        lengths = [episode_length_after(run, starts[s]) for s, run in runs.items()]
        rows.append([LABELS[name], WHAT_ACTS[name], ", ".join(map(str, runs)), _interval(iqm_interval([scores[name]])),
                     improvement, helps, f"{iqm_interval([finals[name]]).iqm:.3f}", cut, beta, sigma,
                     "—" if all(map(math.isnan, lengths)) else f"{np.nanmean(lengths):,.0f}"])
    return rows


def plain_answer(helps: dict[str, str], seeds: list[int]) -> str:
    """The sentence that answers "what helps on Walker2d at 300k frames", by the rule in the module docstring.

    ``helps`` maps ``least``, ``cuts`` and ``noise`` to the verdict's yes / no / unclear against TD3;
    ``seeds`` are the seeds whose four arms are finished.

    Examples:
        >>> print(plain_answer({"least": "no", "cuts": "no", "noise": "no"}, [0, 1, 2, 3, 4]))
        **Plain answer** (seeds 0–4, the verdict's rule per arm): on Walker2d at 300k frames, \
**neither** helps: TD3+LEAST no, cuts only no, noise only no.
        >>> print(plain_answer({"least": "no", "cuts": "yes", "noise": "no"}, [0, 1, 3]))
        **Plain answer**: not yet; it waits for seeds 2, 4 (3 of 5 have all four arms).
    """
    if set(helps) != {"least", "cuts", "noise"} or not set(helps.values()) <= {"yes", "no", "unclear"}:
        raise ValueError(f"helps: expected yes/no/unclear for least, cuts and noise, got {helps}")
    missing = [seed for seed in PLANNED_SEEDS if seed not in seeds]
    if missing:
        return (f"**Plain answer**: not yet; it waits for seed{'s' if len(missing) > 1 else ''} "
                f"{', '.join(map(str, missing))} ({len(seeds)} of {len(PLANNED_SEEDS)} have all four arms).")
    cuts, noise, together = helps["cuts"] == "yes", helps["noise"] == "yes", helps["least"] == "yes"
    if cuts and noise:
        answer = "**the cuts, and the noise, each alone** help"
    elif cuts:
        answer = "**the cuts** help"
    elif noise:
        answer = "**the noise** helps"
    elif together:
        answer = "**both together** help (no part alone is a yes)"
    elif set(helps.values()) == {"no"}:
        answer = "**neither** helps"
    else:
        unclear = [LABELS[name] for name in ("least", "cuts", "noise") if helps[name] == "unclear"]
        answer = f"it is **not settled** (unclear: {', '.join(unclear)})"
    each = ", ".join(f"{LABELS[name]} {helps[name]}" for name in ("least", "cuts", "noise"))
    shown = f"{seeds[0]}–{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else ", ".join(map(str, seeds))
    return f"**Plain answer** (seeds {shown}, the verdict's rule per arm): on Walker2d at 300k frames, {answer}: {each}."


def shared_evaluations(arms: dict[str, run_pairs.Run]) -> tuple[int, float]:
    """How many first evaluations a seed's four arms logged alike, and the frame of the last of them.

    Within a seed the arms are one run until LEAST's start, so they must agree at least that far.
    """
    curves = [arms[name].scalars["eval/episode_return"] for name in run_pairs.ARMS]
    length = min(len(curve) for curve in curves)
    same = 0
    while same < length and all(np.array_equal(curve[same], curves[0][same]) for curve in curves[1:]):
        same += 1
    return same, float(curves[0][same - 1, 0]) if same else math.nan


def pairing_text(seeds: dict[int, dict[str, run_pairs.Run]]) -> str:
    """One sentence per seed: the evaluations its arms share, against LEAST's start."""
    lines = []
    for seed, arms in seeds.items():
        same, last = shared_evaluations(arms)
        start = run_pairs.start_frame(arms["least"])
        verdict_text = "as they must" if last >= start else f"**they part before LEAST's start ({start:,.0f})**"
        lines.append(f"Seed {seed}: the four arms logged the same {same} evaluations, through {last:,.0f} frames, "
                     f"{verdict_text}.")
    return "\n".join(lines)


def table(runs_dir: Path) -> str:
    seeds = complete_seeds(runs_dir)
    if not seeds:
        return "No seed has its four arms finished yet."
    rows = arm_rows(seeds)
    column = HEADER.index("helps? (the verdict's rule)")
    helps = {name: row[column] for name, row in zip(run_pairs.ARMS, rows, strict=True) if name != "vanilla"}
    answer = plain_answer(helps, sorted(seeds))
    return "\n".join(markdown_table(HEADER, rows)) + "\n\n" + answer + "\n\n" + pairing_text(seeds)


def plot_arms(runs_dir: Path, out_path: Path) -> Path | None:
    """The four arms' evaluation returns over frames: the mean over the complete seeds, their range shaded."""
    seeds = complete_seeds(runs_dir)
    if not seeds:
        return None
    plt = get_pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for name in run_pairs.ARMS:
        curves = [seeds[s][name].scalars["eval/episode_return"] for s in sorted(seeds)]
        frames = curves[0][:, 0]
        if any(not np.array_equal(curve[:, 0], frames) for curve in curves):
            raise ValueError(f"the {name} runs evaluated at different frames")
        values = np.stack([curve[:, 1] for curve in curves])
        (line,) = ax.plot(frames, values.mean(0), label=f"{LABELS[name]} ({WHAT_ACTS[name]})")
        if len(curves) > 1:
            ax.fill_between(frames, values.min(0), values.max(0), color=line.get_color(), alpha=0.15)
    start = min(run_pairs.start_frame(arms["least"]) for arms in seeds.values())
    ax.axvline(start, color="grey", linestyle=":", label=f"LEAST active ({start:,.0f})")
    ax.set_xlabel("frames")
    ax.set_ylabel("evaluation return")
    shown = ", ".join(map(str, sorted(seeds)))
    ax.set_title(f"Walker2d-v5, TD3: cuts and noise, seed{'s' if len(seeds) > 1 else ''} {shown}"
                 + (" (mean, range shaded)" if len(seeds) > 1 else ""))
    ax.legend(fontsize=8)
    return save_figure(fig, out_path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs_dir", type=Path, nargs="?", default=ROOT / "results" / "walker2d_td3")
    parser.add_argument("--write", metavar="NAME", help="replace the table in results/README.md between NAME's markers")
    parser.add_argument("--figure", type=Path, help="also write the learning-curve figure to this PNG")
    args = parser.parse_args()
    if not args.runs_dir.is_dir():
        raise SystemExit(f"runs_dir: no folder {args.runs_dir}")
    text = table(args.runs_dir)
    if args.figure is not None:
        written = plot_arms(args.runs_dir, args.figure)
        print(f"[walker2d_arms] wrote {written}" if written else "[walker2d_arms] no figure: no complete seed yet")
    if not args.write:
        print(text)
        return 0
    run_pairs.write_readme_block(args.write, text)
    print(f"[walker2d_arms] wrote the four arms' table into results/README.md ({args.write})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
