"""The log readers and plots on small synthetic CSV logs."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_least.analysis import aligned_curves, plot_learning_curves, read_scalars, self_cuts
from torchrl_least.functional import loss_ratio_weight, stop_decision, stop_threshold
from torchrl_least.reflection_set import ReflectionSet


def write_run(root, name, frames, values):
    path = root / "exp" / "scalars" / f"{name}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        for frame, value in zip(frames, values):
            f.write(f"{frame},{value}\n")


def test_read_scalars_nested_names_sorted_last_value_wins(tmp_path):
    write_run(tmp_path, "eval/episode_return", [200, 100], [2.0, 1.0])
    write_run(tmp_path, "eval/episode_return", [200], [5.0])  # a resumed run logs frame 200 again
    metrics = read_scalars(tmp_path)
    np.testing.assert_array_equal(metrics["eval/episode_return"], [[100, 1.0], [200, 5.0]])
    with pytest.raises(FileNotFoundError, match="scalars"):
        read_scalars(tmp_path / "nowhere")


def test_aligned_curves_interpolate_on_the_common_range():
    runs = [{"m": np.array([[0, 0.0], [100, 10.0]])}, {"m": np.array([[50, 5.0], [150, 15.0]])}, {"other": None}]
    frames, values = aligned_curves(runs, "m", num_points=3)
    np.testing.assert_array_equal(frames, [50, 75, 100])
    np.testing.assert_allclose(values, [[5, 7.5, 10], [5, 7.5, 10]])
    assert aligned_curves(runs, "missing")[1].size == 0


def test_plot_learning_curves_writes_a_png(tmp_path):
    run = {"eval/score": np.array([[0, 1.0], [10, 2.0]])}
    out = plot_learning_curves({"A": [run, run], "B": [run]}, ["eval/score"], tmp_path / "fig" / "curves.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _stored_set(seed=0, episodes=12, steps=6):
    rng = np.random.default_rng(seed)
    rs = ReflectionSet(max_episodes=episodes, max_episode_steps=steps, init_episodes=episodes)
    lengths = rng.integers(2, steps + 1, episodes)
    rs.push(rng.normal(3.0, 1.0, (episodes, steps)), rng.exponential(1.0, (episodes, steps)), lengths)
    rows = rs.active_rows()
    return rs, rs.q_history[rows].numpy(), rs.td_error_history[rows].numpy(), rs.episode_lengths[rows].numpy()


@pytest.mark.parametrize("use_td_weight", [True, False])
def test_self_cuts_matches_the_transforms_per_step_rule(use_td_weight):
    """Each episode's first cut is the first step where the production statistics + rule say stop."""
    rs, q, td_error, lengths = _stored_set()
    cuts = self_cuts(q, td_error, lengths, use_td_weight=use_td_weight)
    for k in range(q.shape[0]):
        expected = -1
        for i in range(int(lengths[k])):
            stats = rs.statistics(np.array([i]))
            omega = loss_ratio_weight(stats.td_error_center, td_error[k, i : i + 1]) if use_td_weight else None
            if stop_decision(q[k, i : i + 1], stop_threshold(stats.q_center, omega, stats.q_min, stats.q_max))[0]:
                expected = i
                break
        assert cuts.first_cut[k] == expected
    assert cuts.cut_fraction() == np.mean(cuts.first_cut >= 0)
    assert cuts.cut_fraction(before=1) == np.mean(cuts.first_cut == 0)


def test_self_cuts_clip_modes_and_cut_reasons():
    # one step, five episodes: ε = 3 (lower median), median G = 1
    q = np.array([[1.0], [2.0], [3.0], [4.0], [5.0]])
    td_error = np.array([[1.0], [1.0], [1.0], [0.1], [1.0]])
    lengths = np.ones(5, dtype=int)
    # column clip: episode 3 has ω = 0.5 · 1 / 0.1 = 5 → τ = 15, clipped to max 5 → 4 < 5 cuts;
    # the others have ω = 0.5 → τ = 1.5: only episode 0 (Q̂ = 1) is below
    cuts = self_cuts(q, td_error, lengths)
    assert cuts.first_cut.tolist() == [0, -1, -1, 0, -1]
    assert cuts.omega_above_one.tolist() == [False, False, False, True, False]
    assert cuts.q_below_center.tolist() == [True, False, False, False, False]
    # Appendix B's bounds [0.75, 2.25]: episode 3's τ = 2.25 < 4 no longer cuts it
    assert self_cuts(q, td_error, lengths, clip="median_fraction").first_cut.tolist() == [0, -1, -1, -1, -1]
    # negative rewards: ε = -3, the bounds mirror to [-12, -4], below ε: τ = ε/ω = -6 for G at the
    # median and -0.6 → -4 for episode 3, so no Q̂ in [-5, -1] is cut (unmirrored bounds
    # [-0.75, -2.25] would put every τ at -2.25, above ε, and cut the three lowest)
    mirrored = self_cuts(-q, td_error, lengths, clip="median_fraction")
    assert mirrored.first_cut.tolist() == [-1, -1, -1, -1, -1]
    # no clip: τ = 15 for episode 3, 1.5 for the rest
    assert self_cuts(q, td_error, lengths, clip="none").first_cut.tolist() == [0, -1, -1, 0, -1]


def test_self_cuts_rejects_bad_input():
    q = np.zeros((3, 2))
    with pytest.raises(ValueError, match="clip must be one of"):
        self_cuts(q, q, np.ones(3, dtype=int), clip="max")
    with pytest.raises(ValueError, match="statistic must be one of"):
        self_cuts(q, q, np.ones(3, dtype=int), statistic="mode")
    with pytest.raises(ValueError, match="one shape"):
        self_cuts(q, q[:, :1], np.ones(3, dtype=int))
    with pytest.raises(ValueError, match="lengths must have shape"):
        self_cuts(q, q, np.ones(2, dtype=int))


def test_diagnose_stop_rule_script_extracts_the_active_set_and_tabulates(tmp_path, monkeypatch, capsys):
    import importlib.util
    from pathlib import Path

    import yaml

    from torchrl_least.training.checkpoint import save_checkpoint

    script = Path(__file__).resolve().parents[1] / "results" / "diagnose_stop_rule.py"
    spec = importlib.util.spec_from_file_location("diagnose_stop_rule", script)
    diagnose = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(diagnose)

    rs, q, td_error, lengths = _stored_set(seed=3)
    least = {"start_frames": 500, "omega_scale": 0.5, "statistic": "median", "early_step": 3, "init_episodes": 12}
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"least": least}))
    state = {f"reflection_set.{key}": value for key, value in rs.state_dict().items()}
    save_checkpoint({"state_dicts": {"least": state}, "config": {"least": least}}, run / "checkpoints" / "ckpt_0000000500.pt")

    monkeypatch.setattr("sys.argv", ["diagnose_stop_rule.py", str(run)])
    diagnose.main()
    table = capsys.readouterr().out
    cached = np.load(run / "reflection_set_500.npz")
    np.testing.assert_array_equal(cached["q"], q)
    np.testing.assert_array_equal(cached["lengths"], lengths)
    expected = self_cuts(q, td_error, lengths).cut_fraction(before=3)
    assert f"| {diagnose.VARIANTS[0][0]} | {expected:.2f} ± 0.00 |" in table
    assert len([line for line in table.splitlines() if line.startswith("| ")]) == 1 + len(diagnose.VARIANTS)
