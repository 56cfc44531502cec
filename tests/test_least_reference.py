"""LEAST's decisions equal an independent NumPy reference of docs/design.md §3 on random streams.

The transform is driven step by step through its ``_step`` / ``_reset`` hooks with
hand-built tensordicts (a batch of envs with random terminations, a time limit, partial
resets), so every ablation switch is checked on thousands of decisions.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_least import LEAST, LEAST_KEYS

L = 20  # max_episode_steps


class NumpyLEAST:
    """A plain re-implementation of docs/design.md §3, one env at a time, in float32."""

    def __init__(self, *, start_frames, init_episodes, max_episodes, omega_scale, statistic,
                 use_td_weight, clip, entropy_gamma, entropy_every, resize_step,
                 noise_window, early_step, omega_band=(0.25, 0.75), entropy_bins=32):
        self.__dict__.update(locals())
        self.q_episodes: list[np.ndarray] = []  # oldest first, each (L,)
        self.td_episodes: list[np.ndarray] = []
        self.returns: list[float] = []
        self.active_size = init_episodes
        self.frames = 0
        self.next_entropy_frame = entropy_every
        self.baseline = None
        self.early_flags: list[bool] = []

    def _active(self):
        k = min(len(self.q_episodes), self.active_size)
        return np.array(self.q_episodes[-k:]), np.array(self.td_episodes[-k:])

    def _center(self, column):
        column = column[~np.isnan(column)]
        if column.size == 0:
            return np.float32(np.nan)
        if self.statistic == "mean":
            return np.float32(column.astype(np.float64).mean())
        return np.sort(column)[(column.size - 1) // 2]

    def threshold(self, step, q, td):
        if not (self.frames >= self.start_frames and len(self.q_episodes) >= self.init_episodes):
            return np.float32(np.nan)
        q_active, td_active = self._active()
        eps = self._center(q_active[:, step])
        if np.isnan(eps):
            return np.float32(np.nan)
        if self.use_td_weight:
            td_center = self._center(td_active[:, step])
            omega = np.float32(self.omega_scale) * td_center / np.maximum(td, np.float32(1e-8))
            if self.clip == "band":  # docs/design.md §3 step 4: ω clipped to the band, then Eq. 2
                omega = np.float32(min(max(omega, self.omega_band[0]), self.omega_band[1]))
            tau = omega * eps if eps >= 0 else eps / omega
        else:
            tau = eps
        if self.clip == "column":
            column = q_active[:, step]
            column = column[~np.isnan(column)]
            tau = min(max(tau, column.min()), column.max())
        return np.float32(tau)

    def push(self, episodes):
        """episodes: list of (q_trace, td_trace, length, early, return) in env order."""
        stored = self.q_episodes[-self.max_episodes:]
        new_real = []
        for q_trace, _, length, _, _ in episodes:
            real = np.full(L, np.nan, np.float32)
            real[:length] = q_trace[:length]
            new_real.append(real)
        pool = np.array(stored + new_real) if stored or new_real else np.zeros((0, L))
        with np.errstate(all="ignore"):
            col_min = np.where(np.isnan(pool).all(0), np.nan, np.nanmin(np.where(np.isnan(pool), np.inf, pool), 0))
        for (_, td_trace, length, early, episode_return), real in zip(episodes, new_real):
            filled = real.copy()
            filled[length:] = col_min[length:]
            td = np.full(L, np.nan, np.float32)
            td[:length] = td_trace[:length]
            self.q_episodes.append(filled.astype(np.float32))
            self.td_episodes.append(td)
            self.early_flags.append(early)
            self.returns.append(episode_return)
        self.q_episodes = self.q_episodes[-self.max_episodes:]
        self.td_episodes = self.td_episodes[-self.max_episodes:]
        self.returns = self.returns[-self.max_episodes:]

    def after_step(self, num_envs):
        self.frames += num_envs
        if self.entropy_gamma is not None and self.frames >= self.next_entropy_frame:
            if self.frames >= self.start_frames and len(self.q_episodes) >= self.init_episodes:
                values = self._active()[0].ravel()
                values = values[np.isfinite(values)]
                if values.size == 0 or values.min() == values.max():
                    entropy = 0.0
                else:
                    counts, _ = np.histogram(values, bins=self.entropy_bins, range=(values.min(), values.max()))
                    p = counts[counts > 0] / counts.sum()
                    entropy = float(-(p * np.log(p)).sum())
                if self.baseline is None:
                    self.baseline = entropy
                elif entropy > (1 + self.entropy_gamma) * self.baseline:
                    self.active_size = min(self.active_size + self.resize_step, self.max_episodes)
                elif entropy < self.baseline / (1 + self.entropy_gamma):
                    self.active_size = max(self.active_size - self.resize_step, self.init_episodes)
            self.next_entropy_frame = (self.frames // self.entropy_every + 1) * self.entropy_every

    @property
    def stop_rate(self):
        window = self.early_flags[-self.noise_window:]
        return float(np.mean(window)) if window else 0.0


def drive(transform, reference, q_stream, td_stream, terminate_stream, step_count=None, t0=0):
    """Run both through the same stream; returns the per-step outputs of both (``out``).

    ``step_count`` (the ``out["step_count"]`` of an earlier drive) continues the episodes in
    progress without a reset, ``t0`` the reward stream; the reference then starts its episodes
    afresh, so compare only the transform.
    """
    steps_total, num_envs = q_stream.shape
    if step_count is None:
        step_count = torch.zeros(num_envs, 1, dtype=torch.long)
        transform._reset(None, _reset_td(num_envs, step_count))
    traces_q = np.full((num_envs, L), np.nan, np.float32)
    traces_td = np.full((num_envs, L), np.nan, np.float32)
    return_sums = np.zeros(num_envs)
    out = {k: np.zeros((steps_total, num_envs), dtype) for k, dtype in
           [("stop", bool), ("ref_stop", bool), ("thr", np.float32), ("ref_thr", np.float32),
            ("rate", np.float32), ("ref_rate", np.float32), ("step", np.int64), ("would", bool),
            ("done", bool)]}
    for t in range(steps_total):
        next_count = step_count + 1
        terminated = torch.from_numpy(terminate_stream[t]).view(num_envs, 1)
        truncated = next_count >= L
        next_td = TensorDict(
            {
                "step_count": next_count,
                "terminated": terminated,
                "truncated": truncated,
                "done": terminated | truncated,
                LEAST_KEYS.q: torch.from_numpy(q_stream[t]).view(num_envs, 1),
                LEAST_KEYS.td_error: torch.from_numpy(td_stream[t]).view(num_envs, 1),
                "reward": torch.from_numpy(_reward(t0 + t, num_envs)).view(num_envs, 1),
            },
            batch_size=[num_envs],
        )
        next_td = transform._step(TensorDict({"step_count": step_count}, [num_envs]), next_td)
        out["stop"][t] = next_td[LEAST_KEYS.stopped].squeeze(-1).numpy()
        out["thr"][t] = next_td[LEAST_KEYS.threshold].squeeze(-1).numpy()
        out["rate"][t] = next_td[LEAST_KEYS.stop_rate].squeeze(-1).numpy()
        out["step"][t] = step_count.squeeze(-1).numpy()
        out["done"][t] = next_td["done"].squeeze(-1).numpy()
        if transform.shadow:
            out["would"][t] = next_td[LEAST_KEYS.would_stop].squeeze(-1).numpy()
        assert not (next_td["terminated"] & ~terminated).any(), "LEAST must never set terminated"
        natural_end = (terminated | truncated).squeeze(-1).numpy()
        assert not (out["stop"][t] & natural_end).any(), "a natural end is never a cut"
        if transform.shadow:
            assert not (next_td[LEAST_KEYS.would_stop].squeeze(-1).numpy() & natural_end).any()

        finished = []
        for b in range(num_envs):
            i = int(step_count[b])
            q, td = q_stream[t, b], td_stream[t, b]
            finite = np.isfinite(q) and np.isfinite(td)
            traces_q[b, i] = q if finite else np.nan
            traces_td[b, i] = td if finite else np.nan
            return_sums[b] += _reward(t0 + t, num_envs)[b]
            tau = reference.threshold(i, traces_q[b, i], traces_td[b, i])
            ends_by_itself = bool(terminated[b]) or i + 1 >= L  # a natural end is never a cut
            stop = bool(np.isfinite(tau) and finite and q < tau and not ends_by_itself)
            out["ref_thr"][t, b], out["ref_stop"][t, b] = tau, stop
            if stop or ends_by_itself:
                finished.append((traces_q[b].copy(), traces_td[b].copy(), i + 1, stop and i < reference.early_step,
                                 return_sums[b]))
                traces_q[b], traces_td[b], return_sums[b] = np.nan, np.nan, 0.0
        if finished:
            reference.push(finished)
        reference.after_step(num_envs)
        out["ref_rate"][t] = reference.stop_rate

        done = next_td["done"]
        step_count = torch.where(done, 0, next_count)
        if done.any():
            reset_td = _reset_td(num_envs, step_count)
            transform._reset(TensorDict({"_reset": done}, [num_envs]), reset_td)
    out["step_count"] = step_count
    return out


def _reward(t, num_envs):
    """A deterministic reward stream: float32, different per env and step."""
    return (np.sin(0.1 * t + np.arange(num_envs)) + 0.5).astype(np.float32)


def _reset_td(num_envs, step_count):
    return TensorDict({"step_count": step_count}, [num_envs])


def make_stream(seed, steps_total=900, num_envs=3, nonfinite=False):
    rng = np.random.default_rng(seed)
    base = rng.normal(size=num_envs).astype(np.float32)
    q = (base + 0.3 * rng.normal(size=(steps_total, num_envs))).astype(np.float32)
    q += np.linspace(-1, 2, steps_total, dtype=np.float32)[:, None]  # the agent improves
    td = np.abs(rng.normal(size=(steps_total, num_envs))).astype(np.float32) + 0.05
    if nonfinite:
        q[rng.random(q.shape) < 0.02] = np.nan
        td[rng.random(td.shape) < 0.01] = np.inf
    terminate = rng.random((steps_total, num_envs)) < 0.03
    return q, td, terminate


SWITCHES = list(itertools.product(["median", "mean"], [True, False], ["band", "column", "none"], [None, 0.05]))


@pytest.mark.parametrize("statistic, use_td_weight, clip, entropy_gamma", SWITCHES)
def test_decisions_match_numpy_reference(statistic, use_td_weight, clip, entropy_gamma):
    config = dict(start_frames=60, init_episodes=5, max_episodes=12, omega_scale=0.7, statistic=statistic,
                  use_td_weight=use_td_weight, clip=clip, entropy_gamma=entropy_gamma,
                  entropy_every=30, resize_step=2, noise_window=7, early_step=8)
    transform = LEAST(None, max_episode_steps=L, **config)
    reference = NumpyLEAST(**config)
    q, td, terminate = make_stream(seed=SWITCHES.index((statistic, use_td_weight, clip, entropy_gamma)))
    out = drive(transform, reference, q, td, terminate)
    np.testing.assert_array_equal(out["stop"], out["ref_stop"])
    np.testing.assert_allclose(out["thr"], out["ref_thr"], rtol=1e-5, atol=1e-6, equal_nan=True)
    np.testing.assert_allclose(out["rate"], out["ref_rate"], atol=1e-6)
    # the stream is rich enough to exercise the rule: cuts, no-cuts, early cuts
    assert 5 < out["stop"].sum() < out["stop"].size / 4
    assert out["rate"].max() > 0
    assert transform.num_cuts == out["stop"].sum()
    assert transform.reflection_set.active_size == reference.active_size
    # every stored episode's return beside its trace, newest first
    rs = transform.reflection_set
    np.testing.assert_allclose(rs.episode_returns[rs.active_rows()].numpy(),
                               np.array(reference.returns[::-1][: rs.num_active], np.float32), rtol=1e-5)
    # the histogram of cut steps counts every cut at its step
    expected = np.bincount(out["step"][out["stop"]], minlength=L)
    np.testing.assert_array_equal(transform.stop_step_counts.numpy(), expected)
    if entropy_gamma is not None:
        assert transform.entropy_baseline is not None


def test_entropy_rule_resizes_the_active_set_both_ways():
    config = dict(start_frames=0, init_episodes=3, max_episodes=10, omega_scale=0.5, statistic="median",
                  use_td_weight=True, clip="column", entropy_gamma=0.05, entropy_every=10,
                  resize_step=2, noise_window=5, early_step=5)
    transform = LEAST(None, max_episode_steps=L, **config)
    reference = NumpyLEAST(**config)
    sizes = []
    q, td, terminate = make_stream(seed=3, steps_total=1500, num_envs=2)
    # alternate calm and noisy phases so the entropy crosses the baseline both ways
    q[300:700] *= 8.0
    q[1000:] = np.round(q[1000:])
    original = transform.rule.update_active_size

    def spy():
        original()
        sizes.append(transform.reflection_set.active_size)

    transform.rule.update_active_size = spy
    out = drive(transform, reference, q, td, terminate)
    np.testing.assert_array_equal(out["stop"], out["ref_stop"])
    assert max(sizes) > config["init_episodes"]
    assert any(b < a for a, b in zip(sizes, sizes[1:])), "the active set never shrank"
    assert transform.reflection_set.active_size == reference.active_size


def test_nonfinite_values_never_cut_are_counted_and_warn_once():
    config = dict(start_frames=0, init_episodes=3, max_episodes=6, omega_scale=0.5, statistic="median",
                  use_td_weight=True, clip="column", entropy_gamma=None, entropy_every=10,
                  resize_step=1, noise_window=5, early_step=5)
    transform = LEAST(None, max_episode_steps=L, **config)
    q, td, terminate = make_stream(seed=4, nonfinite=True)
    with pytest.warns(RuntimeWarning, match="non-finite") as record:
        out = drive(transform, NumpyLEAST(**config), q, td, terminate)
    assert len([w for w in record if "non-finite" in str(w.message)]) == 1
    bad = ~(np.isfinite(q) & np.isfinite(td))
    assert not out["stop"][bad].any()
    assert transform.num_nonfinite == bad.sum()
    np.testing.assert_array_equal(out["stop"], out["ref_stop"])


def test_nothing_is_cut_before_start_frames_or_init_episodes_but_all_is_recorded():
    q, td, terminate = make_stream(seed=5, steps_total=400)
    q[:] = -100.0  # anything active would cut everything
    late = LEAST(None, max_episode_steps=L, start_frames=10_000, init_episodes=2, entropy_gamma=None)
    few = LEAST(None, max_episode_steps=L, start_frames=0, init_episodes=10_000, max_episodes=10_000,
                entropy_gamma=None)
    for transform in (late, few):
        config = dict(start_frames=transform.start_frames, init_episodes=transform.reflection_set.init_episodes,
                      max_episodes=transform.reflection_set.max_episodes, omega_scale=0.5, statistic="median",
                      use_td_weight=True, clip="column", entropy_gamma=None, entropy_every=10,
                      resize_step=1, noise_window=5, early_step=5)
        out = drive(transform, NumpyLEAST(**config), q, td, terminate)
        assert not out["stop"].any()
        assert np.isnan(out["thr"]).all()
        assert transform.episodes_seen > 20
        assert transform.reflection_set.num_stored == min(transform.episodes_seen, transform.reflection_set.max_episodes)


def test_state_dict_round_trip_makes_the_same_decisions():
    config = dict(start_frames=30, init_episodes=4, max_episodes=9, omega_scale=0.5, statistic="median",
                  use_td_weight=True, clip="column", entropy_gamma=0.05, entropy_every=25,
                  resize_step=2, noise_window=6, early_step=6)
    q, td, terminate = make_stream(seed=6, steps_total=1200)
    half = 600
    original = LEAST(None, max_episode_steps=L, **config)
    reference = NumpyLEAST(**config)
    first = drive(original, reference, q[:half], td[:half], terminate[:half])
    restored = LEAST(None, max_episode_steps=L, **config)
    restored.load_state_dict(original.state_dict())
    assert restored.frames_seen == original.frames_seen and restored.num_cuts == original.num_cuts
    assert restored.stop_rate == original.stop_rate
    # both continue on the same stream from a fresh reset (the drive helper resets first)
    second_a = drive(original, reference, q[half:], td[half:], terminate[half:])
    second_b = drive(restored, NumpyLEAST(**config), q[half:], td[half:], terminate[half:])
    assert first["stop"].any() and second_a["stop"].any()
    np.testing.assert_array_equal(second_a["stop"], second_b["stop"])
    np.testing.assert_array_equal(second_a["thr"], second_b["thr"])
    assert math.isclose(original.stop_rate, restored.stop_rate)


SHADOW_CONFIG = dict(start_frames=60, init_episodes=5, max_episodes=12, omega_scale=0.7, statistic="median",
                     use_td_weight=True, clip="band", entropy_gamma=0.05, entropy_every=30, resize_step=2,
                     noise_window=7, early_step=8)


def test_shadow_would_stop_equals_the_cutting_rule_until_its_first_cut_and_never_ends_an_episode():
    q, td, terminate = make_stream(seed=11)
    cutting = LEAST(None, max_episode_steps=L, **SHADOW_CONFIG)
    shadow = LEAST(None, max_episode_steps=L, shadow=True, **SHADOW_CONFIG)
    cut = drive(cutting, NumpyLEAST(**SHADOW_CONFIG), q, td, terminate)
    watched = drive(shadow, NumpyLEAST(**SHADOW_CONFIG), q, td, terminate)
    first = int(np.flatnonzero(cut["stop"].any(1))[0])  # after it the two streams of episodes differ
    assert first >= 60 // 3  # start_frames count the frames of all 3 envs
    np.testing.assert_array_equal(watched["would"][: first + 1], cut["stop"][: first + 1])
    assert watched["would"][first + 1 :].sum() > 5  # it goes on judging
    # it never cuts: done only by termination or the time limit, β stays 0
    assert not watched["stop"].any()
    np.testing.assert_array_equal(watched["done"], terminate | (watched["step"] + 1 >= L))
    assert shadow.num_cuts == 0 and shadow.stop_rate == 0.0 and not watched["rate"].any()
    # every episode it flagged is counted once, at its first would-stop step
    assert shadow.num_would_cut == shadow.stop_step_counts.sum() > 0
    assert shadow.num_would_cut <= shadow.episodes_seen
    # it fills its own reflection sets as usual, none of them cut
    assert shadow.reflection_set.num_stored == min(shadow.episodes_seen, 12)


def test_shadow_view_judges_with_the_shared_sets_and_never_changes_them():
    q, td, terminate = make_stream(seed=12, steps_total=1500)
    train = LEAST(None, max_episode_steps=L, **SHADOW_CONFIG)
    reference = NumpyLEAST(**SHADOW_CONFIG)
    drive(train, reference, q[:700], td[:700], terminate[:700])
    assert train.active
    before = {key: value.clone() if torch.is_tensor(value) else value for key, value in train.state_dict().items()}
    view = train.shadow_view()
    assert view.reflection_set is train.reflection_set and view.is_shadow_view
    assert not any(key.startswith("reflection_set.") for key in view.state_dict())
    watched = drive(view, NumpyLEAST(**SHADOW_CONFIG), q[700:], td[700:], terminate[700:])
    after = train.state_dict()
    assert before.keys() == after.keys()
    for key, value in before.items():
        if torch.is_tensor(value):
            torch.testing.assert_close(after[key], value, rtol=0, atol=0, equal_nan=True, msg=key)
        else:
            assert value == after[key], key
    # its decisions are the frozen training set's rule (the reference, not pushed to)
    q_view, td_view = q[700:], td[700:]
    expected = np.zeros_like(watched["would"])
    for t, b in itertools.product(range(len(q_view)), range(q_view.shape[1])):
        tau = reference.threshold(int(watched["step"][t, b]), q_view[t, b], td_view[t, b])
        expected[t, b] = bool(np.isfinite(tau) and np.isfinite(q_view[t, b]) and q_view[t, b] < tau
                              and not watched["done"][t, b])
    np.testing.assert_array_equal(watched["would"], expected)
    assert 0 < watched["would"].sum() and not watched["stop"].any()
    # judge(): the same decisions for the whole recorded stream at once, and still no change to the sets
    recorded = TensorDict({"next": TensorDict({
        "step_count": torch.from_numpy(watched["step"] + 1).unsqueeze(-1),
        "done": torch.from_numpy(watched["done"]).unsqueeze(-1),
        LEAST_KEYS.q: torch.from_numpy(q_view).unsqueeze(-1),
        LEAST_KEYS.td_error: torch.from_numpy(td_view).unsqueeze(-1),
    }, batch_size=q_view.shape)}, batch_size=q_view.shape)
    judged = view.judge(recorded)
    assert judged.shape == (*q_view.shape, 1) and judged.dtype == torch.bool
    np.testing.assert_array_equal(judged.squeeze(-1).numpy(), watched["would"])
    np.testing.assert_array_equal(train.judge(recorded).numpy(), judged.numpy())  # the source judges alike
    # without done in the rollout, every transition is judged as one after which the episode went on
    del recorded["next", "done"]
    assert (view.judge(recorded).squeeze(-1).numpy() >= watched["would"]).all()
    assert torch.equal(train.reflection_set.history.nan_to_num(7.0), before["reflection_set.history"].nan_to_num(7.0))
    assert view.frames_seen == 800 * 3 and view.num_would_cut > 0
    with pytest.raises(ValueError, match="shadow view"):
        view.shadow_view()


def test_shadow_state_dict_round_trip_makes_the_same_judgements():
    q, td, terminate = make_stream(seed=13, steps_total=1200)
    original = LEAST(None, max_episode_steps=L, shadow=True, **SHADOW_CONFIG)
    drive(original, NumpyLEAST(**SHADOW_CONFIG), q[:600], td[:600], terminate[:600])
    restored = LEAST(None, max_episode_steps=L, shadow=True, **SHADOW_CONFIG)
    restored.load_state_dict(original.state_dict())
    assert restored.num_would_cut == original.num_would_cut > 0
    assert torch.equal(restored.stop_step_counts, original.stop_step_counts)
    a = drive(original, NumpyLEAST(**SHADOW_CONFIG), q[600:], td[600:], terminate[600:])
    b = drive(restored, NumpyLEAST(**SHADOW_CONFIG), q[600:], td[600:], terminate[600:])
    assert a["would"].any()
    np.testing.assert_array_equal(a["would"], b["would"])
    assert restored.num_would_cut == original.num_would_cut


def test_an_episode_that_ends_by_itself_is_never_cut_however_low_its_value():
    """A fall (terminated) or the time limit with a low Q̂ is the episode's own end: no cut, no β."""
    config = dict(start_frames=0, init_episodes=3, max_episodes=6, omega_scale=0.5, statistic="median",
                  use_td_weight=True, clip="band", entropy_gamma=None, entropy_every=10,
                  resize_step=1, noise_window=5, early_step=L)
    q, td, terminate = make_stream(seed=21, steps_total=1500)
    q[terminate] = -100.0  # every fall has by far the lowest Q̂ of its step
    transform = LEAST(None, max_episode_steps=L, **config)
    out = drive(transform, NumpyLEAST(**config), q, td, terminate)
    judged = np.isfinite(out["thr"]) & terminate
    # the rule's test says stop at most judged falls (the fill carries -100 into a few columns)
    assert transform.active and (q[judged] < out["thr"][judged]).sum() > 20
    # ... and at the time limit, where the stream's values are as usual, for some episodes
    at_limit = np.isfinite(out["thr"]) & (out["step"] + 1 == L)
    assert (q[at_limit] < out["thr"][at_limit]).any()
    # none of them is a cut: not in the stops, the count, the histogram, β or the frames to the limit
    assert not out["stop"][terminate | at_limit].any() and out["stop"].any()
    assert transform.num_cuts == out["stop"].sum()
    np.testing.assert_array_equal(transform.stop_step_counts.numpy(), np.bincount(out["step"][out["stop"]], minlength=L))
    assert transform.frames_to_time_limit == (L - 1 - out["step"][out["stop"]]).sum()
    np.testing.assert_array_equal(out["stop"], out["ref_stop"])
    np.testing.assert_allclose(out["rate"], out["ref_rate"], atol=1e-6)
    shadow = LEAST(None, max_episode_steps=L, shadow=True, **config)
    watched = drive(shadow, NumpyLEAST(**config), q, td, terminate)
    assert watched["would"].any() and not watched["would"][terminate | (watched["step"] + 1 == L)].any()


def test_noise_only_lets_the_would_cuts_drive_beta_and_never_cuts():
    """``shadow_drives_noise``: β counts each episode whose first would-stop came before ``early_step``."""
    q, td, terminate = make_stream(seed=14)
    noise_only = LEAST(None, max_episode_steps=L, shadow=True, shadow_drives_noise=True, **SHADOW_CONFIG)
    plain_shadow = LEAST(None, max_episode_steps=L, shadow=True, **SHADOW_CONFIG)
    watched = drive(noise_only, NumpyLEAST(**SHADOW_CONFIG), q, td, terminate)
    plain = drive(plain_shadow, NumpyLEAST(**SHADOW_CONFIG), q, td, terminate)
    # the same judgements as a plain shadow, and nothing is cut
    np.testing.assert_array_equal(watched["would"], plain["would"])
    assert not watched["stop"].any() and noise_only.num_cuts == 0
    np.testing.assert_array_equal(watched["done"], terminate | (watched["step"] + 1 >= L))
    # β from the would-cuts, recomputed episode by episode
    num_envs, window, early_step = q.shape[1], SHADOW_CONFIG["noise_window"], SHADOW_CONFIG["early_step"]
    first = np.full(num_envs, -1)
    flags, expected = [], np.zeros(len(q), np.float32)
    for t in range(len(q)):
        first = np.where(watched["would"][t] & (first < 0), watched["step"][t], first)
        for b in np.flatnonzero(watched["done"][t]):
            flags.append(0 <= first[b] < early_step)
            first[b] = -1
        expected[t] = np.mean(flags[-window:]) if flags else 0.0
    np.testing.assert_allclose(watched["rate"][:, 0], expected, atol=1e-6)
    assert watched["rate"].max() > 0.3 and not plain["rate"].any()
    assert noise_only.num_would_cut == plain_shadow.num_would_cut > 0
    with pytest.raises(ValueError, match="shadow_drives_noise"):
        LEAST(None, max_episode_steps=L, shadow_drives_noise=True)


def _assert_same_state(a, b):
    state_a, state_b = a.state_dict(), b.state_dict()
    assert state_a.keys() == state_b.keys()
    for key, value in state_a.items():
        if torch.is_tensor(value):
            torch.testing.assert_close(state_b[key], value, rtol=0, atol=0, equal_nan=True, msg=key)
        else:
            assert state_b[key] == value, key


def _copies(transform):
    """The ways a transform is copied: deepcopy, pickle (a ParallelEnv worker), torch.save, assign-load."""
    import copy
    import io
    import pickle

    buffer = io.BytesIO()
    torch.save(transform, buffer)
    buffer.seek(0)
    assigned = LEAST(None, max_episode_steps=L, **SHADOW_CONFIG)
    assigned.load_state_dict({key: value.clone() if torch.is_tensor(value) else value
                              for key, value in transform.state_dict().items()}, assign=True)
    return {"deepcopy": copy.deepcopy(transform), "pickle": pickle.loads(pickle.dumps(transform)),
            "torch.save": torch.load(buffer, weights_only=False), "assign": assigned, "clone": transform.clone()}


@pytest.mark.parametrize("how", ["deepcopy", "pickle", "torch.save", "assign", "clone"])
def test_a_copied_transform_decides_and_saves_like_the_original(how):
    """After a copy, pushes and counters go to the copy's own tensors, and its state_dict saves them.

    A NumPy view cached on the old tensor would take the pushes while ``state_dict()`` saved
    the copy's untouched (NaN) history.
    """
    q, td, terminate = make_stream(seed=15, steps_total=1200)
    original = LEAST(None, max_episode_steps=L, **SHADOW_CONFIG)
    first = drive(original, NumpyLEAST(**SHADOW_CONFIG), q[:600], td[:600], terminate[:600])
    copied = _copies(original)[how]
    assert copied.rule is not original.rule and copied.reflection_set is not original.reflection_set
    before = original.reflection_set.history.clone()
    a = drive(original, NumpyLEAST(**SHADOW_CONFIG), q[600:], td[600:], terminate[600:], step_count=first["step_count"])
    b = drive(copied, NumpyLEAST(**SHADOW_CONFIG), q[600:], td[600:], terminate[600:], step_count=first["step_count"])
    # (both continue at t = 0 of the reward stream: the same rewards for both)
    assert a["stop"].any()
    np.testing.assert_array_equal(a["stop"], b["stop"])
    np.testing.assert_array_equal(a["thr"], b["thr"])
    _assert_same_state(original, copied)
    assert not torch.equal(copied.reflection_set.history.nan_to_num(7.0), before.nan_to_num(7.0))


def test_a_state_dict_round_trip_mid_episode_continues_the_same_episodes():
    """Saved in the middle of episodes and loaded into a fresh transform: no reset, the same decisions."""
    q, td, terminate = make_stream(seed=16, steps_total=1200)
    uninterrupted = LEAST(None, max_episode_steps=L, **SHADOW_CONFIG)
    whole = drive(uninterrupted, NumpyLEAST(**SHADOW_CONFIG), q, td, terminate)
    first_half = LEAST(None, max_episode_steps=L, **SHADOW_CONFIG)
    first = drive(first_half, NumpyLEAST(**SHADOW_CONFIG), q[:601], td[:601], terminate[:601])
    assert (first["step_count"] > 0).all()  # every env is in the middle of an episode
    restored = LEAST(None, max_episode_steps=L, **SHADOW_CONFIG)
    restored.load_state_dict(first_half.state_dict())
    second = drive(restored, NumpyLEAST(**SHADOW_CONFIG), q[601:], td[601:], terminate[601:],
                   step_count=first["step_count"], t0=601)
    np.testing.assert_array_equal(second["stop"], whole["stop"][601:])
    np.testing.assert_array_equal(second["thr"], whole["thr"][601:])
    np.testing.assert_array_equal(second["rate"], whole["rate"][601:])
    _assert_same_state(uninterrupted, restored)
