"""The log readers and plots on small synthetic CSV logs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_least import LEAST, LEAST_KEYS
from torchrl_least.analysis import aligned_curves, plot_learning_curves, read_scalars, self_cuts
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


def _stored_set(seed=0, episodes=12, steps=6, center=3.0):
    rng = np.random.default_rng(seed)
    rs = ReflectionSet(max_episodes=episodes, max_episode_steps=steps, init_episodes=episodes)
    lengths = rng.integers(2, steps + 1, episodes)
    rs.push(rng.normal(center, 1.0, (episodes, steps)), rng.exponential(1.0, (episodes, steps)), lengths,
            rng.normal(0.0, 10.0, episodes))
    rows = rs.active_rows()
    return rs, rs.q_history[rows].numpy(), rs.td_error_history[rows].numpy(), rs.episode_lengths[rows].numpy()


def _first_would_stop(view: LEAST, q: np.ndarray, td_error: np.ndarray, length: int) -> int:
    """Plays one episode of (Q̂, G) values through a LEAST transform's env hooks; its first would-stop step."""
    step_count = torch.zeros(1, 1, dtype=torch.long)
    view._reset(None, TensorDict({"step_count": step_count}, [1]))
    for i in range(length):
        next_count = step_count + 1
        last = torch.tensor([[i + 1 == length]])
        next_td = TensorDict({
            "step_count": next_count, "terminated": last, "truncated": torch.zeros(1, 1, dtype=torch.bool),
            "done": last, "reward": torch.ones(1, 1),
            LEAST_KEYS.q: torch.tensor([[q[i]]], dtype=torch.float32),
            LEAST_KEYS.td_error: torch.tensor([[td_error[i]]], dtype=torch.float32),
        }, [1])
        next_td = view._step(TensorDict({"step_count": step_count}, [1]), next_td)
        if next_td[LEAST_KEYS.would_stop].item():
            return i
        step_count = next_count
    return -1


@pytest.mark.parametrize("center", [3.0, -3.0])
@pytest.mark.parametrize("clip, use_td_weight", [("band", True), ("column", True), ("none", True), ("column", False)])
def test_self_cuts_matches_the_transform_itself(clip, use_td_weight, center):
    """Each stored episode's first cut is where a LEAST transform holding the same set says stop.

    The transform judges through a shadow view (so replaying episode k leaves the set as it
    was, and k takes part in its own statistics as in self_cuts), on both signs of ε.
    """
    rs, q, td_error, lengths = _stored_set(seed=1, episodes=40, steps=8, center=center)
    options = dict(omega_scale=0.5, statistic="median", use_td_weight=use_td_weight, clip=clip)
    train = LEAST(None, max_episode_steps=8, init_episodes=40, max_episodes=40, entropy_gamma=None, **options)
    train.reflection_set.load_state_dict(rs.state_dict())
    assert train.active
    view = train.shadow_view()
    cuts = self_cuts(q, td_error, lengths, rs.episode_returns[rs.active_rows()].numpy(), **options)
    expected = [_first_would_stop(view, q[k], td_error[k], int(lengths[k])) for k in range(len(q))]
    assert cuts.first_cut.tolist() == expected
    assert 0 < cuts.cut_fraction() < 1  # both outcomes are exercised
    assert cuts.cut_fraction() == np.mean(cuts.first_cut >= 0)
    assert cuts.cut_fraction(before=1) == np.mean(cuts.first_cut == 0)
    returns = rs.episode_returns[rs.active_rows()].numpy()
    hit = np.array(expected) >= 0
    assert cuts.mean_returns() == pytest.approx((returns[hit].mean(), returns[~hit].mean()))
    assert cuts.median_cut_step() == np.sort(np.array(expected)[hit])[(hit.sum() - 1) // 2]


def test_self_cuts_clip_modes_and_cut_reasons():
    # five episodes of two steps; at step 0 ε = 3 (lower median), median G = 1. Step 1 is each
    # episode's own end, never a cut, whatever its Q̂
    q = np.array([[1.0, -9.0], [2.0, 9.0], [3.0, 9.0], [4.0, 9.0], [5.0, 9.0]])
    td_error = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0], [0.1, 1.0], [1.0, 1.0]])
    lengths = np.full(5, 2)
    assert self_cuts(q[:, :1], td_error[:, :1], np.ones(5, dtype=int)).first_cut.tolist() == [-1] * 5
    # column clip: episode 3 has ω = 0.5 · 1 / 0.1 = 5 → τ = 15, clipped to max 5 → 4 < 5 cuts;
    # the others have ω = 0.5 → τ = 1.5: only episode 0 (Q̂ = 1) is below
    cuts = self_cuts(q, td_error, lengths, clip="column")
    assert cuts.first_cut.tolist() == [0, -1, -1, 0, -1]
    assert cuts.omega_above_one.tolist() == [False, False, False, True, False]
    assert cuts.q_below_center.tolist() == [True, False, False, False, False]
    # the band (Appendix B's bounds [0.75, 2.25]): episode 3's τ = 2.25 < 4 no longer cuts it
    assert self_cuts(q, td_error, lengths).first_cut.tolist() == [0, -1, -1, -1, -1]
    # negative rewards: ε = -3, the bounds mirror to [-12, -4], below ε: τ = ε/ω = -6 for G at the
    # median and -0.6 → -4 for episode 3, so no Q̂ in [-5, -1] is cut (unmirrored bounds
    # [-0.75, -2.25] would put every τ at -2.25, above ε, and cut the three lowest)
    mirrored = self_cuts(-q, td_error, lengths, clip="band")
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
    with pytest.raises(ValueError, match="returns must have shape"):
        self_cuts(q, q, np.ones(3, dtype=int), np.ones(2))
    with pytest.raises(ValueError, match="omega_band must have low <= high"):
        self_cuts(q, q, np.ones(3, dtype=int), omega_band=(0.8, 0.2))
    assert np.isnan(self_cuts(q, q, np.ones(3, dtype=int)).mean_returns()).all()  # returns unknown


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
    np.testing.assert_array_equal(cached["returns"], rs.episode_returns[rs.active_rows()].numpy())
    band = self_cuts(q, td_error, lengths, cached["returns"])
    cut_return, kept_return = band.mean_returns()
    assert (f"| {diagnose.VARIANTS[0][0]} | {band.cut_fraction():.2f} ± 0.00 | {band.cut_fraction(before=3):.2f} ± 0.00 |"
            in table)
    band_row = next(line for line in table.splitlines() if line.startswith(f"| {diagnose.VARIANTS[0][0]}"))
    assert f"| {cut_return:,.0f} | {kept_return:,.0f} |" in band_row
    assert len([line for line in table.splitlines() if line.startswith("| ")]) == 1 + len(diagnose.VARIANTS)


def test_committed_hopper_sets_the_band_cuts_a_clearly_smaller_share_than_the_column_rule():
    """The three reflection sets at LEAST's start of results/README.md §2, replayed with each rule."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "results" / "hopper_td3" / "seeds_0_1_2"
    sets = sorted(root.glob("*/reflection_set_100000.npz"))
    assert len(sets) == 3
    for path in sets:
        with np.load(path) as data:
            band = self_cuts(data["q"], data["td_error"], data["lengths"], omega_scale=0.5)
            column = self_cuts(data["q"], data["td_error"], data["lengths"], omega_scale=0.5, clip="column")
        assert column.cut_fraction() > 0.95 and column.median_cut_step() <= 2
        assert band.cut_fraction() < column.cut_fraction() - 0.1
        assert band.cut_fraction(before=1) == 0.0 and band.median_cut_step() > 50
