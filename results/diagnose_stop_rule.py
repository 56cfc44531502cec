"""How many of its own reference episodes would LEAST's stop rule cut, and are they the poor ones?

For each LEAST run folder given, take the reflection set at LEAST's start (the checkpoint at
``least.start_frames``, whose active set holds only episodes played before any cut), and replay
the stop rule on those episodes against the set's own thresholds
(:func:`torchrl_least.analysis.self_cuts`): the default band rule, the first version's column
clip, no clip, and the Q-only rule. Where the set stored the episodes' returns (runs from this
version on), the mean return of the episodes each rule would cut is printed beside that of the
episodes it would keep. The active set is saved once as ``reflection_set_<frame>.npz`` in the run
folder (checkpoints are not committed), so the table can be rebuilt from the repository alone:

    .venv/bin/python results/diagnose_stop_rule.py results/hopper_td3/seeds_0_1_2/{1,3,5}

Every rule is replayed with the run's own ``omega_scale``, ``statistic`` and ``omega_band``; the
run's ``clip`` and ``use_td_weight`` are what the rows vary.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import yaml

from torchrl_least.analysis import self_cuts
from torchrl_least.reflection_set import ReflectionSet
from torchrl_least.training.checkpoint import load_checkpoint
from torchrl_least.training.diagnostics import find_start_set

VARIANTS = (
    ("band (default): τ = clip(ω, 0.25, 0.75)·ε", {"clip": "band"}),
    ("column (first version): τ = ω·ε clipped to [min, max] of B_Q", {"clip": "column"}),
    ("τ = ω·ε, no clip", {"clip": "none"}),
    ("Q-only: τ = ε (Eq. 1)", {"clip": "column", "use_td_weight": False}),
)


def active_set(run: Path, frame: int) -> dict[str, np.ndarray]:
    """``q``, ``td_error``, ``lengths`` and ``returns`` of the active reflection set at LEAST's start.

    Read from the ``reflection_set_<frame>.npz`` the recipes write (the first batch boundary at or
    after ``frame``), else extracted from the checkpoint at ``frame`` and cached under that name.
    """
    saved = find_start_set(run, frame)  # what the recipes write at LEAST's start (this version on)
    cache = saved if saved is not None else run / f"reflection_set_{frame}.npz"
    if cache.exists():
        with np.load(cache) as data:
            return dict(data)
    checkpoint = load_checkpoint(run / "checkpoints" / f"ckpt_{frame:010d}.pt")
    state = checkpoint["state_dicts"]["least"]
    prefix = "reflection_set."
    history = state[prefix + "history"]
    reflection_set = ReflectionSet(history.shape[1], history.shape[2], int(checkpoint["config"]["least"]["init_episodes"]))
    reflection_set.load_state_dict({key[len(prefix) :]: value for key, value in state.items() if key.startswith(prefix)})
    rows = reflection_set.active_rows()
    arrays = {
        "q": reflection_set.q_history[rows].numpy(),
        "td_error": reflection_set.td_error_history[rows].numpy(),
        "lengths": reflection_set.episode_lengths[rows].numpy(),
        "returns": reflection_set.episode_returns[rows].numpy(),
    }
    np.savez_compressed(cache, **arrays)
    return arrays


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="TD3+LEAST run folders (with config.yaml)")
    args = parser.parse_args()
    print(diagnosis_table(args.runs))


def diagnosis_table(runs: list[Path]) -> str:
    """The markdown table of every variant replayed on the given runs' sets (mean ± std over runs)."""
    rows = {name: [] for name, _ in VARIANTS}
    sizes = []
    for run in runs:
        least = yaml.safe_load((run / "config.yaml").read_text())["least"]
        data = active_set(run, int(least["start_frames"]))
        returns = data.get("returns")
        sizes.append((len(data["lengths"]), float(data["lengths"].mean())))
        for name, options in VARIANTS:
            cuts = self_cuts(
                data["q"], data["td_error"], data["lengths"], returns,
                omega_scale=least["omega_scale"], statistic=least["statistic"],
                omega_band=tuple(least.get("omega_band", (0.25, 0.75))), **options,
            )
            hit = cuts.cut
            rows[name].append((
                cuts.cut_fraction(),
                cuts.cut_fraction(before=least["early_step"]),
                cuts.cut_fraction(before=1),
                cuts.median_cut_step(),
                float(cuts.omega_above_one[hit].mean()) if hit.any() else float("nan"),
                float(cuts.q_below_center[hit].mean()) if hit.any() else float("nan"),
                *cuts.mean_returns(),
                float(data["lengths"][hit].mean()) if hit.any() else float("nan"),
                float(data["lengths"][~hit].mean()) if (~hit).any() else float("nan"),
            ))
    lines = [
        f"{len(runs)} runs; active set: {', '.join(f'{k} episodes (mean length {m:.0f})' for k, m in sizes)}.",
        "Share of the active set's episodes the rule would cut; each cell is the mean over runs "
        "(returns: — where the set holds none, runs from before returns were stored).",
        "",
        "| rule | cut | cut before `early_step` | cut at step 0 | median first-cut step | cuts with ω > 1 "
        "| cuts with Q̂ < ε | return of the cut | return of the kept | length of the cut / kept |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a column of NaN (no returns, or no cut) is "—"
        for name, values in rows.items():
            values = np.array(values)
            mean, std = np.nanmean(values, axis=0), np.nanstd(values, axis=0)
            cells = [f"{mean[0]:.2f} ± {std[0]:.2f}", f"{mean[1]:.2f} ± {std[1]:.2f}", f"{mean[2]:.2f}",
                     _cell(mean[3], "{:.0f}"), _cell(mean[4]), _cell(mean[5]),
                     _cell(mean[6], "{:,.0f}"), _cell(mean[7], "{:,.0f}"),
                     f"{_cell(mean[8], '{:.0f}')} / {_cell(mean[9], '{:.0f}')}"]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _cell(value: float, fmt: str = "{:.2f}") -> str:
    return "—" if not np.isfinite(value) else fmt.format(value)


if __name__ == "__main__":
    main()
