"""The report command on synthetic runs, its statistics, the wandb reader, the sweeps and a tiny multirun.

The multirun test runs two tiny jobs of the SAC recipe through Hydra's basic launcher (~15 s).
The synthetic runs are what the recipes write: ``config.yaml`` from the recipes' own config
(composed and resolved as a run would), the scalars through TorchRL's ``CSVLogger`` (the recipes'
logger), the positions and snapshots through the training helpers. Their curves are chosen so
that every number the report prints is known.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import hydra
import numpy as np
import pytest
import yaml
from omegaconf import OmegaConf
from torchrl.record.loggers import get_logger

from torchrl_least.analysis import (
    iqm,
    iqm_interval,
    normalize_scores,
    quadrant_fractions,
    read_scalars,
    read_wandb_scalars,
    sample_efficiency,
)
from torchrl_least.report import find_runs, group_runs, vanilla_of
from torchrl_least.training import TRAIN_EPISODES_FILE, resolve_config
from torchrl_least.training.diagnostics import STOP_STEPS_FILE, write_stop_steps
from torchrl_least.training.evaluation import append_eval_positions

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "recipes" / "config"
SWEEPS = sorted((ROOT / "sweeps").glob("*.yaml"))
FRAMES = [1000, 2000, 3000, 4000]
PNG = b"\x89PNG\r\n\x1a\n"

# (task, variant overrides, seed) -> the evaluation score curve at FRAMES.
CURVES = {
    ("pointmaze-small", "vanilla", 0): [10, 30, 50, 40],
    ("pointmaze-small", "vanilla", 1): [10, 50, 50, 60],  # mean 10, 40, 50, 50: best 50 first at 3000
    ("pointmaze-small", "least", 0): [20, 60, 70, 80],
    ("pointmaze-small", "least", 1): [20, 40, 70, 80],  # mean 20, 50, ...: reaches 50 at 2000
    ("pointmaze-small", "q_only", 0): [0, 10, 20, 30],
    ("pointmaze-small", "q_only", 1): [0, 10, 20, 30],  # never reaches 50
    ("pointmaze-medium", "vanilla", 0): [0, 0, 0, 0],
    ("pointmaze-medium", "vanilla", 1): [0, 10, 20, 20],  # mean 0, 5, 10, 10: best 10 first at 3000
    ("pointmaze-medium", "least", 0): [0, 10, 20, 20],
    ("pointmaze-medium", "least", 1): [20, 40, 50, 60],  # mean 10, ...: reaches 10 at 1000
}
VARIANTS = {"vanilla": ["least.enabled=false"], "least": ["least.start_frames=2000"],
            "q_only": ["least.use_td_weight=false", "least.start_frames=2000"]}
# Cut-step histograms (count per step) of the LEAST runs of the small maze, as the recipes write them.
STOP_STEPS = {0: [0, 2, 0, 1], 1: [0, 0, 3]}  # pooled [0, 2, 3, 1]: median step 2


def compose(algorithm: str, overrides: list[str]):
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        return hydra.compose(config_name=algorithm, overrides=overrides)


def write_run(folder: Path, task: str, variant: str, seed: int, scores: list[float]) -> None:
    overrides = [f"env.name={task}", f"seed={seed}", f"logger.log_dir={folder}", *VARIANTS[variant]]
    cfg = resolve_config(compose("sac", overrides), "sac", overrides=overrides)
    folder.mkdir(parents=True)
    OmegaConf.save(cfg, folder / "config.yaml")  # what prepare_run_dir writes
    logger = get_logger("csv", logger_name=str(folder), experiment_name=cfg.logger.exp_name)
    least = variant != "vanilla"
    for i, (frames, score) in enumerate(zip(FRAMES, scores)):
        metrics = {"eval/normalized_score": float(score), "eval/episode_return": -10.0 + i,
                   "train/critic_fau": 0.5 - 0.05 * i}
        metrics["train/episode_length"] = 50.0 - 10 * i * least
        if least:
            metrics |= {"least/stop_rate": 0.1 * i, "least/num_cuts": 10.0 * i, "least/episodes": 40.0 * i,
                        "least/active": float(frames >= 2000), "least/frames_to_time_limit": 100.0 * i,
                        "train/sigma": 0.01 * i, "least/cut_fraction": 0.25 * i, "least/median_cut_step": 5.0,
                        "eval/would_cut_fraction": 0.2, "eval/would_cut_return": -20.0 + i,
                        "eval/kept_return": -5.0 + i}
        logger.log_metrics(metrics, step=frames)
    if task == "pointmaze-small" and variant == "least":
        write_stop_steps(folder / STOP_STEPS_FILE, STOP_STEPS[seed])
    if task == "pointmaze-small" and seed == 0:
        # The small maze's goal cell is centred at (2, 2), its start at (-2, -2).
        append_eval_positions(folder / "eval_positions.csv", 4000, [[2.0, 2.0], [-2.0, -2.0]] if least else [[-2, -2]])
        logger.log_metrics({"eval/success": 0.5 if least else 0.0}, step=4000)
        # Training episodes: (frames, length, cut, x, y). (2, 0) and (1, 0) are the trap under the goal.
        episodes = ([(1000, 50, 0, 2.0, 0.0), (2500, 5, 1, -1.0, -2.0), (3000, 50, 0, 2.0, 2.0), (3500, 10, 1, 1.0, 0.0)]
                    if least else [(1000, 50, 0, 2.0, 0.0), (2000, 50, 0, 2.1, 0.2), (3000, 50, 0, 1.9, -0.1)])
        (folder / TRAIN_EPISODES_FILE).write_text("frames,env,length,return,cut,terminated,x,y\n" + "".join(
            f"{frames},0,{length},-1.0,{cut},0,{x},{y}\n" for frames, length, cut, x, y in episodes))
        if variant != "q_only":
            q, td_error = ([0, 0, 0, 10], [0, 0, 10, 10]) if least else ([0, 1, 2, 3], [0, 0, 0, 20])
            np.savez(folder / "least_snapshot_1000.npz", q=np.float32(q), td_error=np.float32(td_error),
                     frames=np.int64(1000), requested_frames=np.int64(1000))


@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("runs")
    for (task, variant, seed), scores in CURVES.items():
        write_run(root / "sweep" / f"{task}_{variant}_{seed}", task, variant, seed, scores)
    (root / "broken").mkdir()
    (root / "broken" / "config.yaml").write_text("env:\n  name: Hopper-v5\noptim:\n  alpha_init: 1.0\n")  # no log
    return root


def test_runs_are_found_and_grouped_by_what_differs(runs_dir):
    runs, skipped = find_runs(runs_dir)
    assert len(runs) == len(CURVES) and {run.source for run in runs} == {"csv"}
    assert [path.name for path, _ in skipped] == ["broken"]
    groups = group_runs(runs)
    labels = {(g.task, g.label): g.seeds for g in groups}
    assert labels == {
        ("pointmaze-medium", "SAC"): [0, 1], ("pointmaze-medium", "SAC+LEAST"): [0, 1],
        ("pointmaze-small", "SAC"): [0, 1], ("pointmaze-small", "SAC+LEAST"): [0, 1],
        ("pointmaze-small", "SAC+LEAST (Q-only)"): [0, 1],
    }
    q_only = next(g for g in groups if g.label.endswith("(Q-only)"))
    assert q_only.ablation == (("least.use_td_weight", False),)
    assert vanilla_of(q_only, groups).label == "SAC" and vanilla_of(q_only, groups).task == "pointmaze-small"


def test_report_command_writes_the_figures_and_the_known_numbers(runs_dir, tmp_path):
    out = tmp_path / "report"
    proc = subprocess.run(
        [sys.executable, "-m", "torchrl_least.report", str(runs_dir), "--out", str(out), "--bootstrap-reps", "500"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
        env=dict(os.environ, OMP_NUM_THREADS="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl")),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"wrote {out / 'report.md'}" in proc.stdout
    figures = ["learning_curves", "sample_efficiency", "final_scores", "noise_schedule", "least_stats",
               "cut_steps", "shadow_returns", "replay_quadrants", "maze_heatmaps", "critic_fau",
               "maze_end_positions", "maze_cuts", "maze_cuts_over_time"]
    for name in figures:
        assert (out / f"{name}.png").read_bytes()[:8] == PNG, name
        assert f"figure {out / name}.png" in proc.stdout
    report = (out / "report.md").read_text()
    assert "10 runs in 5 groups" in report and "`broken`" in report
    # Frames to the vanilla best (the paper's bar figure).
    assert "| pointmaze-small | SAC+LEAST | SAC | 50 | 3,000 | 2,000 | 0.667 |" in report
    assert "| pointmaze-small | SAC+LEAST (Q-only) | SAC | 50 | 3,000 | not reached | — |" in report
    assert "| pointmaze-medium | SAC+LEAST | SAC | 10 | 3,000 | 1,000 | 0.333 |" in report
    # IQM of the normalized final scores (score / 100): LEAST {0.8, 0.8, 0.2, 0.6} -> 0.7, vanilla -> 0.3.
    assert "| SAC+LEAST | pointmaze-medium, pointmaze-small | 4 | 0.700 [" in report
    assert "| SAC | pointmaze-medium, pointmaze-small | 4 | 0.300 [" in report
    assert "| SAC+LEAST (Q-only) | pointmaze-small | 2 | 0.300 [0.300, 0.300] |" in report
    # Quadrants, both agents split at the LEAST snapshot's means (2.5, 5).
    assert "| pointmaze-small | SAC+LEAST | 1,000 | 1 | SAC+LEAST | 0.5 | 0.25 | 0 | 0.25 |" in report
    assert "| pointmaze-small | SAC | 1,000 | 1 | SAC+LEAST | 0.75 | 0 | 0 | 0.25 |" in report
    assert "| pointmaze-small | SAC+LEAST | 1 | 2 | 50.0% |" in report  # half the episodes ended in the goal cell
    # The maze section: success, path and L2 scores of the final evaluation, the trap, the training ends
    assert "| pointmaze-small | SAC+LEAST | 0, 1 | 50.0 | 50.0 | 50.0 | 50.0 | 0.0 | 50.0 |" in report
    assert "| pointmaze-small | SAC | 0, 1 | 0.0 | 0.0 | 0.0 | 0.0 | 0.0 | 100.0 |" in report
    assert "| 0 | 0.2 | 10 | 5 | 0.0000 | 0.1000 | 0.1987 |" in report  # SAC's σ(β): σ* exactly at β = 0
    assert "| pointmaze-small | SAC | 2 | 0.5 | 0.35 |" in report  # FAU, first and last
    # What LEAST cut: cut share = the counters' cuts over episodes from the first active frame (2000)
    # on, (30 - 10) / (120 - 40); median cut step
    # per run from its histogram file (1 and 2), else the logged window medians (5); episode length
    # before → after the start: 50 → mean(40, 30, 20) for LEAST, 50 → 50 for vanilla.
    assert ("| pointmaze-small | SAC+LEAST | 2 | 0.3 ± 0 | 30 ± 0 | 0.25 ± 0 | 1.5 ± 0.5 | 50 ± 0 → 30 ± 0 "
            "| 300 ± 0 |") in report
    assert "| pointmaze-small | SAC | 2 | — | — | — | — | 50 ± 0 → 50 ± 0 | — |" in report
    assert "| pointmaze-medium | SAC+LEAST | 2 | 0.3 ± 0 | 30 ± 0 | 0.25 ± 0 | 5 ± 0 |" in report
    # The cut-step histogram, pooled over the two seeds: steps 1, 1, 2, 2, 2, 3.
    assert "| pointmaze-small | SAC+LEAST | 2 | 6 | 2 | 1 – 3 | 1.00 |" in report
    # The shadow evaluation: means over the evaluations from the start on (3 per run).
    assert "| pointmaze-small | SAC+LEAST | 2 | 6 | 0.2 ± 0 | -18 ± 0 | -3 ± 0 |" in report


def test_runs_of_the_first_version_read_as_the_column_clip_ablation(tmp_path):
    """A run saved with ``least.clip_threshold`` and ``least/frames_saved`` groups apart from band runs."""
    for name, clip in (("band", "band"), ("old", None)):
        folder = tmp_path / name
        overrides = ["env.name=pointmaze-small", "seed=0", f"logger.log_dir={folder}", "least.start_frames=2000"]
        cfg = resolve_config(compose("sac", overrides), "sac", overrides=overrides)
        folder.mkdir()
        if clip is None:  # what the first version wrote
            del cfg.least["clip"], cfg.least["omega_band"]
            cfg.least.clip_threshold = True
        OmegaConf.save(cfg, folder / "config.yaml")
        logger = get_logger("csv", logger_name=str(folder), experiment_name=cfg.logger.exp_name)
        counter = "least/frames_saved" if clip is None else "least/frames_to_time_limit"
        logger.log_metrics({"eval/normalized_score": 1.0, "least/num_cuts": 3.0, counter: 7.0}, step=1000)
    runs, _ = find_runs(tmp_path)
    old = next(run for run in runs if run.path.name == "old")
    assert old.config["least.clip"] == "column" and "least.clip_threshold" not in old.config
    assert old.scalars["least/frames_to_time_limit"][0, 1] == 7.0
    labels = sorted(group.label for group in group_runs(runs))
    assert labels == ["SAC+LEAST", "SAC+LEAST (column clip)"]

def test_the_two_by_two_arms_group_apart_and_read_as_what_acts(tmp_path):
    """Walker2d's arms: TD3, TD3+LEAST, cuts only (sigma_max = sigma_min) and noise only, each vs TD3."""
    arms = {"vanilla": ["least.enabled=false"], "least": [], "cuts": ["noise.sigma_max=0.1"],
            "noise": ["least.noise_only=true"]}
    for name, extra in arms.items():
        folder = tmp_path / f"{name}_seed0"
        overrides = ["env.name=Hopper-v5", "seed=0", f"logger.log_dir={folder}", *extra]
        cfg = resolve_config(compose("td3", overrides), "td3", overrides=overrides)
        folder.mkdir()
        OmegaConf.save(cfg, folder / "config.yaml")
        logger = get_logger("csv", logger_name=str(folder), experiment_name=cfg.logger.exp_name)
        logger.log_metrics({"eval/episode_return": 1.0}, step=1000)
    runs, _ = find_runs(tmp_path)
    groups = group_runs(runs)
    assert sorted(g.label for g in groups) == ["TD3", "TD3+LEAST", "TD3+LEAST (cuts only)", "TD3+LEAST (noise only)"]
    assert all(vanilla_of(g, groups).label == "TD3" for g in groups if g.least)
    run_pairs = _load_results_script("run_pairs")
    assert {run.path.name: run_pairs.arm(run) for run in runs} == {f"{name}_seed0": name for name in arms}


def test_the_four_arms_table_reads_scores_cuts_and_noise_per_arm(tmp_path):
    """results/walker2d_arms.py on seed 3's committed TD3 and TD3+LEAST, copied as the two other arms."""
    import shutil

    committed = ROOT / "results" / "walker2d_td3"
    skip = shutil.ignore_patterns("checkpoints")
    shutil.copytree(committed / "vanilla_seed3", tmp_path / "vanilla_seed3", ignore=skip)
    for name in ("least", "cuts", "noise"):
        shutil.copytree(committed / "least_seed3", tmp_path / f"{name}_seed3", ignore=skip)
    for name, old, new in (("cuts", "sigma_max: 0.3", "sigma_max: 0.1"), ("noise", "noise_only: false", "noise_only: true")):
        config = tmp_path / f"{name}_seed3" / "config.yaml"
        assert old in config.read_text()
        config.write_text(config.read_text().replace(old, new))
    arms = _load_results_script("walker2d_arms")
    (tmp_path / "missing_arms").mkdir()
    assert arms.table(tmp_path / "missing_arms") == "No seed has its four arms finished yet."
    rows = {row[0]: row for row in arms.arm_rows(arms.complete_seeds(tmp_path))}
    assert list(rows) == ["TD3", "TD3+LEAST", "cuts only", "noise only"]
    # the verdict's score: (971 + 768 + 1,650) / 3 against (608 + 651 + 920) / 3, normalized
    assert rows["TD3"][3] == "0.246 [0.246, 0.246]" and rows["TD3+LEAST"][3] == "0.158 [0.158, 0.158]"
    assert rows["TD3+LEAST"][4] == "0.00 [0.00, 0.00]" and rows["TD3"][4] == "—"
    assert rows["TD3+LEAST"][5] == "no" and rows["TD3"][5] == "—"  # the verdict's rule on P = 0.00
    assert rows["TD3+LEAST"][7] == "51.2 %"  # 619 of the 1,208 episodes that ended once active
    assert rows["TD3"][9] == "0.100" and rows["TD3+LEAST"][9] == "0.158"  # σ once active
    assert rows["TD3"][10] == "212" and rows["TD3+LEAST"][10] == "166"  # steps per training episode
    assert "**Plain answer**: not yet; it waits for seeds 0, 1, 2, 4 (1 of 5 have all four arms)." in arms.table(tmp_path)
    assert arms.plot_arms(tmp_path, tmp_path / "arms.png").stat().st_size > 0
    # the copies agree to the end but TD3 parts at 120k: the four share the evaluations through 100k
    assert "Seed 3: the four arms logged the same 5 evaluations, through 100,000 frames, as they must." in arms.table(
        tmp_path)


@pytest.mark.parametrize(("least", "cuts", "noise", "answer"), [
    ("no", "no", "no", "**neither** helps"),
    ("yes", "yes", "no", "**the cuts** help"),
    ("no", "unclear", "yes", "**the noise** helps"),
    ("yes", "yes", "yes", "**the cuts, and the noise, each alone** help"),
    ("yes", "unclear", "no", "**both together** help (no part alone is a yes)"),
    ("no", "unclear", "no", "it is **not settled** (unclear: cuts only)"),
])
def test_the_walker2d_plain_answer_follows_its_fixed_rule(least, cuts, noise, answer):
    arms = _load_results_script("walker2d_arms")
    text = arms.plain_answer({"least": least, "cuts": cuts, "noise": noise}, [0, 1, 2, 3, 4])
    assert text == (f"**Plain answer** (seeds 0–4, the verdict's rule per arm): on Walker2d at 300k frames, {answer}: "
                    f"TD3+LEAST {least}, cuts only {cuts}, noise only {noise}.")
    assert arms.plain_answer({"least": least, "cuts": cuts, "noise": noise}, [0, 1, 2, 3]).endswith(
        "waits for seed 4 (4 of 5 have all four arms).")
    with pytest.raises(ValueError, match="helps"):
        arms.plain_answer({"least": "maybe", "cuts": cuts, "noise": noise}, [0, 1, 2, 3, 4])


def test_report_fails_clearly_without_runs(tmp_path):
    from torchrl_least.report import main

    assert main([str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    with pytest.raises(ValueError, match="RUNS_DIR"):
        find_runs(tmp_path / "missing")


def test_statistics_on_known_values():
    assert iqm([0, 1, 2, 3, 4, 5, 6, 100]) == 3.5
    scores = [np.array([0.1, 0.4, 0.5, 0.9, 0.3]), np.array([0.2, 0.6, 0.7, 0.8, 0.4])]
    rliable = iqm_interval(scores, reps=2000, seed=0)
    assert rliable.method.startswith("rliable")
    assert rliable.iqm == pytest.approx(iqm(np.concatenate(scores)))
    assert rliable.low < rliable.iqm < rliable.high
    ragged = iqm_interval([scores[0], scores[1][:3]], reps=2000, seed=0)
    assert ragged.method.startswith("NumPy") and ragged.low <= ragged.iqm <= ragged.high
    assert iqm_interval(scores, reps=300, seed=1) == iqm_interval(scores, reps=300, seed=1)  # deterministic
    with pytest.raises(ValueError, match="confidence"):
        iqm_interval(scores, confidence=1.5)

    result = sample_efficiency((np.array(FRAMES), np.array([10, 40, 50, 50])), (np.array(FRAMES), np.array([20, 50, 70, 80])))
    assert result == {"best": 50.0, "vanilla_frames": 3000.0, "least_frames": 2000.0, "ratio": pytest.approx(2 / 3)}
    assert np.isnan(sample_efficiency((np.array(FRAMES), np.ones(4)), (np.array(FRAMES), np.zeros(4)))["least_frames"])

    q, td_error = np.array([0, 1, 2, 3, np.nan]), np.array([0, 0, 0, 20, 1])
    np.testing.assert_allclose(quadrant_fractions(q, td_error, 2.5, 5.0), [0.75, 0.0, 0.0, 0.25])  # NaN pair dropped
    np.testing.assert_allclose(normalize_scores("pointmaze-large", [50.0])[0], [0.5])
    np.testing.assert_allclose(normalize_scores("Hopper-v5", [-20.272305, 3234.3])[0], [0.0, 1.0])
    np.testing.assert_allclose(normalize_scores("walker-walk", [500.0])[0], [0.5])


def test_wandb_offline_run_is_read_like_a_csv_log(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    logger = get_logger("wandb", logger_name=str(tmp_path), experiment_name="run",
                        wandb_kwargs={"offline": True, "mode": "offline", "project": "test", "log_env_packages": False})
    for frames, value in [(100, 1.0), (200, 2.5), (300, 4.0)]:
        logger.log_metrics({"eval/episode_return": value, "least/num_cuts": 10 * value}, step=frames)
    logger.experiment.finish()
    metrics = read_wandb_scalars(tmp_path)
    np.testing.assert_array_equal(metrics["eval/episode_return"], [[100, 1.0], [200, 2.5], [300, 4.0]])
    np.testing.assert_array_equal(metrics["least/num_cuts"][:, 1], [10, 25, 40])
    with pytest.raises(FileNotFoundError, match="scalars"):
        read_scalars(tmp_path)


# -- sweeps and launchers -------------------------------------------------------------------------
def sweep_points(spec: dict) -> list[list[str]]:
    """The overrides wandb's grid gives the jobs (``key=value`` as its ``${args_no_hyphens}`` writes them).

    Every grid point of the parameters other than the seed, and every seed value at least once
    (the seed is cycled over the points): the seed cannot make a config invalid if one seed works.
    """
    params = spec["parameters"]
    fixed = {key: p["value"] for key, p in params.items() if "value" in p}
    grids = {key: p["values"] for key, p in params.items() if "values" in p and key != "seed"}
    seeds = params["seed"]["values"]
    points = [dict(zip(grids, values)) for values in itertools.product(*grids.values())]
    count = max(len(points), len(seeds))
    return [[f"{key}={value}" for key, value in {**fixed, **points[i % len(points)], "seed": seeds[i % len(seeds)]}.items()]
            for i in range(count)]


def test_the_papers_ablations_and_the_clip_each_have_a_sweep():
    assert {path.stem for path in SWEEPS} == {
        "omega_scale", "sigma_max", "early_step", "entropy_gamma", "start_frames", "init_episodes", "statistic",
        "q_only", "no_noise_schedule", "no_resizing", "clip",
    }


@pytest.mark.parametrize("path", SWEEPS, ids=[path.stem for path in SWEEPS])
def test_sweep_points_are_valid_recipe_overrides(path):
    spec = yaml.safe_load(path.read_text())
    assert spec["method"] == "grid"
    assert spec["command"] == ["${env}", "${interpreter}", "${program}", "${args_no_hyphens}"]
    assert spec["parameters"]["logger.backend"]["value"] == "wandb" and len(spec["parameters"]["seed"]["values"]) >= 5
    program = ROOT / spec["program"]
    assert program.is_file(), spec["program"]
    algorithm = program.stem.removesuffix("_least")
    swept = [key for key, p in spec["parameters"].items() if "values" in p and key not in ("seed", "env.name")]
    assert len(swept) == 1, swept
    seen = set()
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        for overrides in sweep_points(spec):
            cfg = resolve_config(hydra.compose(config_name=algorithm, overrides=overrides), algorithm, overrides=overrides)
            assert cfg.least.enabled and cfg.logger.backend == "wandb"
            seen.add(OmegaConf.select(cfg, swept[0]))
    assert len(seen) == len(spec["parameters"][swept[0]]["values"])  # every value reached the config


@pytest.mark.parametrize("launcher", ["local", "slurm"])
def test_launcher_configs_compose(launcher):
    plugin = {"local": "hydra_plugins.hydra_joblib_launcher", "slurm": "hydra_plugins.hydra_submitit_launcher"}
    pytest.importorskip(plugin[launcher], reason='pip install -e ".[sweep]"')
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        cfg = hydra.compose(config_name="sac", overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True)
        sized = hydra.compose(
            config_name="sac", return_hydra_config=True,
            overrides=[f"hydra/launcher={launcher}", "resources.cpus=8", "resources.gpus=1", "resources.time_min=600",
                       "resources.mem_gb=16"],
        )
    if launcher == "local":
        assert cfg.hydra.launcher._target_.endswith("JoblibLauncher") and cfg.hydra.launcher.n_jobs == 2
    else:
        assert cfg.hydra.launcher._target_.endswith("SlurmLauncher") and cfg.hydra.launcher.timeout_min == 2880
        assert "export OMP_NUM_THREADS=4" in list(cfg.hydra.launcher.setup) and cfg.hydra.launcher.cpus_per_task == 4
        # Per-job resources come from the recipe's `resources` group; a timed-out job is requeued.
        launcher_cfg = sized.hydra.launcher
        assert (launcher_cfg.cpus_per_task, launcher_cfg.gpus_per_node, launcher_cfg.timeout_min, launcher_cfg.mem_gb) == (
            8, 1, 600, 16)
        assert "export OMP_NUM_THREADS=8" in list(launcher_cfg.setup) and launcher_cfg.max_num_timeout >= 1


def test_multirun_gives_each_job_its_run_folder(tmp_path):
    sweep_dir = tmp_path / "sweep"
    overrides = [
        "-m", "seed=0,1", "env.name=pointmaze-small", "collector.total_frames=400", "collector.init_random_frames=200",
        "collector.frames_per_batch=100", "least.start_frames=200", "least.init_episodes=2",
        "network.hidden_sizes=[16,16]", "optim.batch_size=16", "optim.utd_ratio=0.1", "logger.log_every=1",
        "logger.eval_every=200", "logger.eval_episodes=1", "logger.snapshot_frames=[400]", "checkpoint.every=0",
        f"hydra.sweep.dir={sweep_dir}",
    ]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "sac_least.py"), *overrides], cwd=tmp_path, capture_output=True,
        text=True, timeout=300,
        env=dict(os.environ, OMP_NUM_THREADS="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl")),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for job, seed in (("0", 0), ("1", 1)):
        folder = sweep_dir / job
        cfg = OmegaConf.load(folder / "config.yaml")
        assert cfg.seed == seed and Path(cfg.logger.log_dir) == folder  # logger.log_dir=null: the job's folder
        metrics = read_scalars(folder)
        assert [frames for frames, _ in metrics["eval/normalized_score"]] == [200, 400]
        assert "train/critic_fau" in metrics and (folder / "eval_positions.csv").is_file()
        assert (folder / "least_snapshot_400.npz").is_file()
    runs, _ = find_runs(sweep_dir)
    assert [(g.label, g.seeds) for g in group_runs(runs)] == [("SAC+LEAST", [0, 1])]


def test_figures_plot_the_synthetic_runs_data(runs_dir, tmp_path, monkeypatch):
    """The figures' lines and bars hold the numbers of the synthetic runs, not just a PNG."""
    import torchrl_least.analysis.plots as analysis
    import torchrl_least.report.cuts as cuts
    import torchrl_least.report.maze as maze
    import torchrl_least.report.quadrants as quadrants
    import torchrl_least.report.scores as scores

    sections = (cuts, maze, quadrants, scores)
    from torchrl_least.report import write_report

    figures = {}
    original = analysis.save_figure

    def capture(fig, out_path):
        figures[Path(out_path).stem] = [
            {"title": ax.get_title(), "lines": {line.get_label(): (list(line.get_xdata()), list(line.get_ydata()))
                                                for line in ax.get_lines()},
             "bars": [patch.get_height() for patch in ax.patches],
             "points": {points.get_label(): sorted(map(tuple, points.get_offsets().tolist()))
                        for points in ax.collections if hasattr(points, "get_offsets")}}
            for ax in fig.axes
        ]
        return original(fig, out_path)

    monkeypatch.setattr(analysis, "save_figure", capture)
    for module in sections:
        monkeypatch.setattr(module, "save_figure", capture)
    write_report(runs_dir, tmp_path / "out", reps=200)

    def panel(figure, title):
        return next(ax for ax in figures[figure] if ax["title"] == title)

    # learning curves: the mean over seeds of the score curves of CURVES
    small = panel("learning_curves", "pointmaze-small")["lines"]
    assert small["SAC (n=2)"] == (FRAMES, [10.0, 40.0, 50.0, 50.0])
    assert small["SAC+LEAST (n=2)"] == (FRAMES, [20.0, 50.0, 70.0, 80.0])
    assert small["SAC+LEAST (Q-only) (n=2)"] == (FRAMES, [0.0, 10.0, 20.0, 30.0])
    # the sample-efficiency bars: vanilla frames, then LEAST frames (medium: 3,000 / 1,000; small: 3,000 / 2,000)
    bars = [ax for ax in figures["sample_efficiency"] if ax["bars"]][0]["bars"]
    assert sorted(bars) == sorted([3000.0, 3000.0, 3000.0, 1000.0, 2000.0, 0.0])
    # LEAST stats: β, the cut share and the episode length as logged
    stats = panel("least_stats", "pointmaze-small: share of training episodes cut")["lines"]
    assert stats["SAC+LEAST (n=2)"] == (FRAMES, [0.0, 0.25, 0.5, 0.75])
    lengths = panel("least_stats", "pointmaze-small: frames per training episode")["lines"]
    assert lengths["SAC (n=2)"][1] == [50.0] * 4 and lengths["SAC+LEAST (n=2)"][1] == [50.0, 40.0, 30.0, 20.0]
    # the cut-step histogram: the pooled counts [0, 2, 3, 1] of STOP_STEPS, its median at 2
    histogram = figures["cut_steps"][0]
    assert histogram["bars"] == [0.0, 2.0, 3.0, 1.0]
    assert histogram["lines"]["median 2"][0] == [2, 2]
    # shadow returns: would-cut -20 + i below kept -5 + i, the share at 0.2
    returns = panel("shadow_returns", "pointmaze-small: eval return, would-cut (x) vs kept (o), every seed")
    assert returns["points"]["SAC+LEAST: kept"] == sorted(zip(FRAMES * 2, [-5.0, -4.0, -3.0, -2.0] * 2))
    assert returns["points"]["SAC+LEAST: would-cut"] == sorted(zip(FRAMES * 2, [-20.0, -19.0, -18.0, -17.0] * 2))
    share = panel("shadow_returns", "pointmaze-small: share of eval episodes LEAST would cut")["lines"]
    assert share["SAC+LEAST"] == (FRAMES, [0.2] * 4)
    # FAU: 0.5 - 0.05 i for every run
    fau = panel("critic_fau", "pointmaze-small")["lines"]["SAC (n=2)"]
    np.testing.assert_allclose(fau[1], [0.5, 0.45, 0.4, 0.35])


def test_a_run_resumed_without_its_buffer_is_marked(runs_dir, tmp_path):
    from torchrl_least.report import write_report

    run_path = next(path for path in sorted((runs_dir / "sweep").iterdir()) if path.is_dir())
    (run_path / "resumes.csv").write_text("frames,buffer_restored\n1000,1\n3000,0\n")
    run = next(run for run in find_runs(runs_dir)[0] if run.path == run_path)
    assert run.resumes_without_buffer == [3000]
    text = write_report(runs_dir, tmp_path / "report", reps=50).read_text()
    assert "resumed without their replay buffer" in text and f"`sweep/{run_path.name}`: at 3,000 frames" in text


def _load_results_script(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "results" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _finished_pairs(folder: Path) -> set[str]:
    """The seeds under ``folder`` whose vanilla and LEAST runs both have their ``DONE`` file."""

    def seeds(agent: str) -> set[str]:
        return {path.parent.name.removeprefix(f"{agent}_seed") for path in folder.glob(f"{agent}_seed*/DONE")}

    return seeds("vanilla") & seeds("least")


def test_the_verdict_table_reads_the_committed_runs():
    """results/verdict.py: each run scored by its last three evaluations, the verdict by P(LEAST > vanilla)."""
    verdict = _load_results_script("verdict")
    rows = {row[0]: row for row in verdict.verdict_rows()}
    hopper = rows["Hopper-v5"]
    assert hopper[3] == "3 of 3" and hopper[4].startswith("0.271 ") and hopper[5].startswith("0.385 ")
    assert hopper[6].startswith("0.78 [") and hopper[7] == "0.402 vs 0.330"  # the single final evaluation's IQM
    assert hopper[8] == "300,000 vs 280,000 (0.93)" and hopper[-1] == "unclear"
    assert rows["HalfCheetah-v5"][-2] == "2.4 %" and rows["HalfCheetah-v5"][-1] == "no"
    walker = rows["Walker2d-v5"]  # the 2 × 2's corrected-code pairs; the falls-counted runs sit elsewhere
    paired = _finished_pairs(ROOT / "results" / "walker2d_td3")
    assert "3" in paired and walker[3] == f"{len(paired)} of 5"
    if len(paired) < 5:
        assert walker[-1].endswith(f"({len(paired)} of 5 seeds)")
    assert set(rows) == {"pointmaze-small", "Walker2d-v5", "Hopper-v5", "HalfCheetah-v5"}
    assert all(row[-1].split(" ")[0] in ("yes", "no", "unclear", "not run yet") for row in rows.values())


def test_a_score_and_a_cut_share_recomputed_from_the_committed_csvs():
    """One run's last-three score and one cut share, recomputed here from the CSV files themselves."""
    import csv

    verdict = _load_results_script("verdict")
    from torchrl_least.report import find_runs
    from torchrl_least.report.cuts import active_frame, cut_share

    def column(run_dir, name):
        (path,) = (ROOT / run_dir).glob(f"*/scalars/{name}.csv")
        with open(path) as file:
            return np.array([[float(value) for value in row] for row in csv.reader(file)])

    run_dir = "results/hopper_td3/band/least_seed2"
    (run,) = [run for run in find_runs(ROOT / run_dir)[0]]
    returns = column(run_dir, "eval/episode_return")
    assert returns[-3:, 0].tolist() == [260_000, 280_000, 300_000]
    assert verdict.last_evaluations_score(run, "eval/episode_return", 300_000) == pytest.approx(returns[-3:, 1].mean())
    # HalfCheetah seed 0: active only at 150k (start 75k, then 150 stored episodes of 1,000 steps); 5 of 153 cut
    run_dir = "results/halfcheetah_td3/least_seed0"
    (run,) = [run for run in find_runs(ROOT / run_dir)[0]]
    active, cuts, episodes = (column(run_dir, f"least/{name}") for name in ("active", "num_cuts", "episodes"))
    first = active[active[:, 1] == 1.0][0, 0]
    assert active_frame(run) == first == 150_000
    at = episodes[:, 0] == first
    assert (cuts[-1, 1] - cuts[at, 1][0], episodes[-1, 1] - episodes[at, 1][0]) == (5, 153)
    assert cut_share(run) == pytest.approx(5 / 153)
    with pytest.raises(ValueError, match="last 3 evaluations"):
        verdict.last_evaluations_score(run, "eval/episode_return", 320_000)


def test_the_maze_seed_table_reads_the_committed_runs():
    """results/maze_seeds.py: seed 1 of the small maze gives §3d's numbers, read from its run folders."""
    maze_seeds = _load_results_script("maze_seeds")
    rows = {(row[0], row[1]): row for row in maze_seeds.seed_rows(ROOT / "results" / "pointmaze_small")}
    assert {("0", "SAC"), ("0", "SAC+LEAST"), ("1", "SAC"), ("1", "SAC+LEAST")} <= set(rows)
    assert all(len(row) == len(maze_seeds.HEADER) for row in rows.values())
    vanilla, least = rows[("1", "SAC")], rows[("1", "SAC+LEAST")]
    assert vanilla[2:7] == ["70 %", "37.3 %", "60,000", "71.3", "85.4"] and vanilla[9] == "—"
    assert least[2:5] == ["70 %", "51.5 %", "35,000 (before LEAST's start)"]
    assert least[9] == "2,521 of 7,526 (33.5 %)" and least[10] == "13 (12–19)"
    assert least[11] == "200,000: 0.404, 0.186, 0.234, 0.176"
    # seed 0: both trapped, LEAST never cut
    assert rows[("0", "SAC+LEAST")][7:11] == ["100 %", "100 %", "0 of 3,200 (0.0 %)", "—"]
    # seeds 0-2 tie on final success, so 4 of 5 is out of reach: the large maze is not run
    condition = maze_seeds.large_maze_condition(maze_seeds.seed_rows(ROOT / "results" / "pointmaze_small"))
    assert condition.startswith("not met: ") and "the large maze needs 4 of 5" in condition
    assert maze_seeds.large_maze_condition([], planned=5, needed=4).startswith("still open: ")


def test_the_mujoco_seed_table_reads_the_committed_runs():
    """results/mujoco_seeds.py: HalfCheetah's finals are §2's hand-typed ones; Walker2d seed 3's cuts the verdict's."""
    mujoco_seeds = _load_results_script("mujoco_seeds")
    cheetah = {(row[0], row[1]): row for row in mujoco_seeds.seed_rows(ROOT / "results" / "halfcheetah_td3")}
    assert len(cheetah) == 6 and all(len(row) == len(mujoco_seeds.HEADER) for row in cheetah.values())
    assert [cheetah[(seed, "TD3")][2] for seed in "012"] == ["8,452", "8,362", "7,209"]
    assert [cheetah[(seed, "TD3+LEAST")][2] for seed in "012"] == ["8,280", "8,435", "7,037"]
    assert [cheetah[(seed, "TD3")][3].split(" ")[0] for seed in "012"] == ["8,452", "8,389", "7,209"]
    # §2: the shadow view would cut 5.8 % of the evaluation episodes once active, the mean over the three seeds
    shares = [float(cheetah[(seed, "TD3+LEAST")][10].removesuffix(" %")) for seed in "012"]
    assert abs(np.mean(shares) - 5.8) < 0.05
    assert cheetah[("0", "TD3")][5:7] == ["—", "—"]  # vanilla: no cut columns
    walker = {(row[0], row[1]): row for row in mujoco_seeds.seed_rows(ROOT / "results" / "walker2d_td3")}
    # the seeds whose TD3 and TD3+LEAST runs have both finished, however many have landed
    assert {seed for seed, _ in walker} == _finished_pairs(ROOT / "results" / "walker2d_td3") >= {"3"}
    least = walker[("3", "TD3+LEAST")]
    assert least[2] == "920" and least[5] == "619 of 1,208 (51.2 %)" and least[6] == "103 (46–256)"
    assert walker[("3", "TD3")][3] == "1,650 (300,000)" and least[4] == "not reached"


def test_a_readme_block_needs_its_two_markers():
    from torchrl_least.report.tables import replace_block

    content = "intro\n<!-- seeds:start -->\nold\n<!-- seeds:end -->\nafter"
    assert replace_block(content, "seeds", "a \\1 b") == "intro\n<!-- seeds:start -->\na \\1 b\n<!-- seeds:end -->\nafter"
    with pytest.raises(ValueError, match="one <!-- other:start -->"):
        replace_block(content, "other", "new")
    with pytest.raises(ValueError, match="found 2 start"):
        replace_block(content + "\n<!-- seeds:start -->", "seeds", "new")


def test_mean_after_takes_the_values_from_the_start_frame_on():
    """report.cuts.mean_after: only frames >= start count, NaN when none is finite, any reduction."""
    from torchrl_least.report.cuts import mean_after
    from torchrl_least.report.runs import Run

    logged = np.array([[0.0, 9.0], [100.0, 1.0], [200.0, np.nan], [300.0, 3.0]])
    run = Run(path=ROOT, config={}, algorithm="TD3", scalars={"least/stop_rate": logged}, source="csv")
    assert mean_after(run, "least/stop_rate", 100.0, np.nanmean) == 2.0
    assert mean_after(run, "least/stop_rate", 100.0, np.nanmax) == 3.0
    assert np.isnan(mean_after(run, "least/stop_rate", 100.0))  # the plain mean keeps a NaN
    assert np.isnan(mean_after(run, "least/stop_rate", 400.0, np.nanmean))  # nothing logged after 400
    assert np.isnan(mean_after(run, "train/sigma", 0.0))  # never logged


def test_the_cut_share_counts_the_episodes_after_the_start():
    """results/run_pairs.py: cut_share and its 'N of M' text count only episodes that ended after the start."""
    run_pairs = _load_results_script("run_pairs")
    episodes = {"frames": np.array([50, 100, 150, 200, 250]), "cut": np.array([1, 1, 0, 1, 0])}
    assert run_pairs.cut_share(episodes, 100) == 1 / 3
    assert run_pairs.cuts_text(episodes, 100) == "1 of 3 (33.3 %)"
    assert np.isnan(run_pairs.cut_share(episodes, 250))
    assert run_pairs.cuts_text(episodes, 250) == "0 of 0 (—)"


def test_scores_of_runs_shorter_than_the_references_are_not_normalized_by_them(caplog):
    """HalfCheetah with 100-step episodes: D4RL's 1,000-step references would read its returns as near 0."""
    from torchrl_least.report.runs import Group, Run
    from torchrl_least.report.scores import _normalized_finals

    def group(label, steps, returns):
        runs = [Run(Path(f"{label}{seed}"), {"env.name": "HalfCheetah-v5", "env.max_episode_steps": steps}, "td3",
                    {"eval/episode_return": np.array([[1000.0, value]])}, "csv") for seed, value in enumerate(returns)]
        return Group(label, "td3", "HalfCheetah-v5", label.endswith("LEAST"), (), runs)

    with caplog.at_level("WARNING", logger="torchrl_least.report"):
        finals, how = _normalized_finals([group("TD3", 100, [50.0, 100.0]), group("TD3+LEAST", 100, [25.0])])
    assert finals["TD3"]["HalfCheetah-v5"].tolist() == [0.5, 1.0] and finals["TD3+LEAST"]["HalfCheetah-v5"].tolist() == [0.25]
    assert "NOT D4RL's normalized score" in how["HalfCheetah-v5"] and "100-step episodes" in how["HalfCheetah-v5"]
    assert "not normalized by D4RL's references" in caplog.text
    finals, how = _normalized_finals([group("TD3", 1000, [12135.0])])  # the reference length: D4RL's scale
    assert finals["TD3"]["HalfCheetah-v5"].tolist() == pytest.approx([1.0]) and "D4RL" in how["HalfCheetah-v5"]
    finals, how = _normalized_finals([group("TD3", 100, [-5.0])])  # nothing positive to scale by: raw, marked
    assert finals["TD3"]["HalfCheetah-v5"].tolist() == [-5.0] and how["HalfCheetah-v5"].startswith("raw returns, NOT")
