"""Why does LEAST (band) cut so little on the small maze? Q̂ against the step's median, in the runs' own sets.

For each LEAST run folder: the reflection set at LEAST's start (``reflection_set_<frame>.npz``)
and the one at the end of the run (``reflection_set_end.npz``, written here from the run's last
checkpoint when that is still on this machine). For each set, at every stored step, the ratio
``r = Q̂ / ε`` of the step's Q̂ to the median ε of its column: with ε < 0 (the maze's rewards are
−distance) the band needs ``Q̂ < ε / ω̃`` with ω̃ in [0.25, 0.75], i.e. ``r > 1 / ω̃ >= 1.33``: an
episode must sit a third below the step's typical value, and further when its TD error is
small. The table gives the distribution of ``r`` over the stored steps (those the episodes really
played, where ε < 0), the share of steps past 1.33 and the share of episodes with any such step.

Run: ``python results/maze_trap_analysis.py results/pointmaze_small/least_seed*``.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchrl_least.training.checkpoint import find_checkpoint, load_checkpoint  # noqa: E402
from torchrl_least.training.diagnostics import active_set_arrays, find_start_set  # noqa: E402

END_SET = "reflection_set_end.npz"


def export_end_set(run: Path) -> Path | None:
    """Writes the last checkpoint's active reflection set as ``reflection_set_end.npz`` (None without one)."""
    try:
        checkpoint = find_checkpoint(run)
    except ValueError:
        return None
    from torchrl_least import LEAST

    state = load_checkpoint(checkpoint)
    least_cfg = state["config"]["least"]
    steps = state["config"]["env"]["max_episode_steps"]
    least = LEAST(None, max_episode_steps=steps, init_episodes=least_cfg["init_episodes"],
                  max_episodes=least_cfg.get("max_episodes") or 2 * least_cfg["init_episodes"])
    least.load_state_dict(state["state_dicts"]["least"])
    arrays = active_set_arrays(least.reflection_set)
    arrays["frames"] = np.int64(state["counters"]["frames"])
    path = run / END_SET
    np.savez_compressed(path, **arrays)
    return path


def ratio_summary(arrays) -> dict[str, float]:
    q, lengths = np.asarray(arrays["q"], np.float64), np.asarray(arrays["lengths"])
    real = np.arange(q.shape[1])[None, :] < lengths[:, None]  # steps the episodes really played
    q = np.where(real, q, np.nan)
    # Steps no stored episode reached have no median (NaN), and so no ratio: expected, not worth a warning.
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(q, axis=0)
        ratio = q / median[None, :]
    values = ratio[np.isfinite(ratio) & (median[None, :] < 0)]
    per_episode = np.nanmax(np.where(median[None, :] < 0, ratio, np.nan), axis=1)
    return {
        "episodes": float(len(lengths)),
        "mean length": float(lengths.mean()),
        "r median": float(np.median(values)),
        "r 99th pct": float(np.percentile(values, 99)),
        "r max": float(values.max()),
        "steps with r > 1.33": float((values > 1 / 0.75).mean()),
        "episodes ever r > 1.33": float((per_episode > 1 / 0.75).mean()),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    rows = []
    for run in args.runs:
        config = yaml.safe_load((run / "config.yaml").read_text())
        start = find_start_set(run, config["least"]["start_frames"])
        end = run / END_SET if (run / END_SET).exists() else export_end_set(run)
        for label, path in (("start", start), ("end", end)):
            if path is None:
                continue
            with np.load(path) as data:
                summary = ratio_summary({k: data[k] for k in data.files})
            rows.append((run.name, label, path.name, summary))
    if not rows:
        print("no reflection sets found")
        return 1
    keys = list(rows[0][3])
    print("| run | set | file | " + " | ".join(keys) + " |")
    print("|" + "---|" * (3 + len(keys)))
    for name, label, file, summary in rows:
        cells = [f"{summary[k]:.0f}" if k == "episodes" else f"{summary[k]:.3f}" for k in keys]
        print(f"| {name} | {label} | `{file}` | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
