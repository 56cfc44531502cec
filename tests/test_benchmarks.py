"""The benchmark scripts' plumbing: their recipe commands are valid configs, the device check runs on CPU.

No timing is asserted here (figures live in benchmarks/README.md); these only keep the scripts
from rotting between the sessions that run them.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import hydra
import pytest

from torchrl_least import LEAST_KEYS
from torchrl_least.training import resolve_config

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import collection_overhead  # noqa: E402
import droq_fused  # noqa: E402
import gc_pauses  # noqa: E402
import layer_forms  # noqa: E402
import least_overhead  # noqa: E402
import plain_loop  # noqa: E402
import policy_draw  # noqa: E402
import threads  # noqa: E402
import throughput  # noqa: E402
import update_device_check  # noqa: E402


@pytest.mark.parametrize("algorithm", ["td3", "sac", "redq"])
@pytest.mark.parametrize("least", [False, True])
def test_throughput_recipe_commands_are_valid_configs(tmp_path, algorithm, least):
    args = throughput.parse_args(["--train-frames", "400", "--warmup-frames", "1000"])
    command = throughput.recipe_command(algorithm, least, args, tmp_path / "run", seed=1, threads=1)
    assert command[1].endswith(f"{algorithm}_least.py")
    overrides = [item for item in command[2:] if not item.startswith("hydra.")]
    with hydra.initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        cfg = hydra.compose(algorithm, overrides=overrides)
    cfg = resolve_config(cfg, algorithm, overrides=overrides)
    assert cfg.least.enabled is least and cfg.num_threads == 1 and cfg.seed == 1
    assert cfg.collector.total_frames == 1400 and cfg.optim.batch_size == 256


@pytest.mark.parametrize("algorithm", ["td3", "sac", "droq"])
def test_plain_loop_trains_on_halfcheetah(algorithm):
    """The yardstick loop runs end to end (warm-up, then one update per frame) and its critic trains."""
    result = plain_loop.train(algorithm, "HalfCheetah-v5", warmup_frames=256, train_frames=40, seed=0, capacity=1000)
    assert result["training_fps"] > 0
    assert 0 < result["critic_loss"] < float("inf")


def test_plain_droq_critics_are_the_recipes_layer_for_layer():
    """Dropout then LayerNorm before each ReLU, as TorchRL's MLP builds preset=droq's critics; 20 updates a frame."""
    import torch

    from torchrl_least.training import make_critic

    with hydra.initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        cfg = hydra.compose("sac", overrides=["preset=droq", "logger.backend=none"])
    cfg = resolve_config(cfg, "sac", overrides=["preset=droq"])
    critic = make_critic(cfg, 17, 6, torch.device("cpu"), dropout=cfg.network.critic_dropout,
                         layer_norm=cfg.network.critic_layer_norm)
    agent = plain_loop.DroQ(17, 6)
    recipe_layers = [type(m) for m in critic.module.modules() if not list(m.children())]
    assert [type(m) for m in agent.q1] == recipe_layers
    assert sum(p.numel() for p in agent.q1.parameters()) == sum(p.numel() for p in critic.parameters())
    assert agent.q1[1].p == cfg.network.critic_dropout and agent.updates_per_frame == cfg.optim.utd_ratio == 20
    with pytest.raises(ValueError, match="algorithm must be one of"):
        plain_loop.train("redq", "HalfCheetah-v5", warmup_frames=256, train_frames=1, seed=0)


@pytest.mark.parametrize("algorithm", ["td3", "sac"])
def test_plain_loop_value_forwards_compute_least_values(algorithm):
    """--value-forwards runs the hook's forwards at each training frame: a finite Q̂ comes out."""
    result = plain_loop.train(algorithm, "HalfCheetah-v5", warmup_frames=256, train_frames=5, seed=0, capacity=1000,
                              value_forwards=True)
    assert math.isfinite(result["last_q"])
    with pytest.raises(ValueError, match="value_forwards"):
        plain_loop.train("droq", "HalfCheetah-v5", warmup_frames=256, train_frames=5, seed=0, value_forwards=True)


def test_plain_td3_values_are_the_hooks_arithmetic():
    """The floor's Q̂ and G: the min of both critics at (s, a), G from the target actor and target critics."""
    import torch

    agent = plain_loop.TD3(3, 2)
    obs, action, next_obs = torch.randn(4, 3), torch.rand(4, 2) * 2 - 1, torch.randn(4, 3)
    reward, terminated = torch.randn(4, 1), torch.tensor([[0.0], [1.0], [0.0], [1.0]])
    q, td_error = agent.values(obs, action, reward, next_obs, terminated)
    with torch.no_grad():
        q_in = torch.cat([obs, action], -1)
        expected_q = torch.min(agent.q1(q_in), agent.q2(q_in))
        target_actor, target_q1, target_q2 = agent.targets
        next_in = torch.cat([next_obs, target_actor(next_obs).tanh()], -1)
        next_value = torch.min(target_q1(next_in), target_q2(next_in))
    torch.testing.assert_close(q, expected_q)
    torch.testing.assert_close(td_error[[1, 3]], (reward - expected_q).abs()[[1, 3]])  # terminal: no bootstrap
    torch.testing.assert_close(td_error[[0, 2]], (reward + 0.99 * next_value - expected_q).abs()[[0, 2]])


def test_plain_loop_rejects_bad_budgets():
    with pytest.raises(ValueError, match="warmup_frames must be >= the batch size 256"):
        plain_loop.train("td3", "HalfCheetah-v5", warmup_frames=10, train_frames=10, seed=0)
    with pytest.raises(ValueError, match="train_frames must be >= 1"):
        plain_loop.train("td3", "HalfCheetah-v5", warmup_frames=256, train_frames=0, seed=0)


def test_plain_sac_log_prob_is_the_tanh_normal_one():
    """The hand-written tanh correction equals torch's TanhTransform log-probability."""
    import torch
    from torch.distributions import Normal, TransformedDistribution
    from torch.distributions.transforms import TanhTransform

    torch.manual_seed(0)
    agent = plain_loop.SAC(obs_dim=5, action_dim=3)
    obs = torch.randn(64, 5)
    torch.manual_seed(1)
    action, log_prob = agent.sample(obs)
    mean, pre_scale = agent.actor(obs).chunk(2, -1)
    std = torch.nn.functional.softplus(pre_scale + plain_loop.SOFTPLUS_BIAS).clamp_min(plain_loop.SCALE_LB)
    reference = TransformedDistribution(Normal(mean, std), [TanhTransform()])
    torch.manual_seed(1)
    expected_action = reference.rsample()
    torch.testing.assert_close(action, expected_action)
    torch.testing.assert_close(log_prob, reference.log_prob(expected_action.clamp(-1 + 1e-6, 1 - 1e-6)).sum(-1, keepdim=True),
                               atol=1e-3, rtol=1e-3)


@pytest.mark.parametrize("algorithm", ["td3", "sac"])
def test_plain_loop_networks_are_the_recipes_sizes(algorithm):
    """The yardstick does the recipe's work: its actor and each critic have the recipe's parameter counts."""
    import torch
    from torchrl.data import Bounded

    from torchrl_least.training import make_critic, make_tanh_normal_actor

    recipe = update_device_check._recipe(algorithm)
    with hydra.initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        cfg = hydra.compose(algorithm, overrides=["logger.backend=none"])
    cfg = resolve_config(cfg, algorithm, overrides=[])
    obs_dim, action_dim, device = 17, 6, torch.device("cpu")
    spec = Bounded(-torch.ones(action_dim), torch.ones(action_dim), (action_dim,))
    actor = (recipe.make_td3_actor(cfg, obs_dim, spec, device) if algorithm == "td3"
             else make_tanh_normal_actor(cfg, obs_dim, spec, device))
    critic = make_critic(cfg, obs_dim, action_dim, device)
    agent = (plain_loop.TD3 if algorithm == "td3" else plain_loop.SAC)(obs_dim, action_dim)

    def count(module):
        return sum(p.numel() for p in module.parameters())

    assert count(agent.actor) == count(actor)
    assert count(agent.q1) == count(agent.q2) == count(critic)


def test_throughput_table_gives_ours_over_the_plain_loop_and_sb3(monkeypatch, capsys):
    fps = {("plain", False): 100.0, ("plain", True): 97.0, ("sb3", False): 50.0, ("ours", False): 120.0,
           ("ours", True): 114.0}
    monkeypatch.setattr(throughput, "RUNNERS", {name: (lambda algorithm, args, workdir, least, name=name: throughput.Run(
        fps[(name, least)], 1.0)) for name in ("sb3", "plain")})
    monkeypatch.setattr(throughput, "run_recipe", lambda algorithm, least, args, workdir, precision: throughput.Run(
        fps[("ours", least)], 1.0))
    throughput.table(throughput.parse_args(["--algorithms", "sac", "--repeats", "1"]))
    rows = {line.split(" | ")[0].strip("| "): line.split(" | ") for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ") and "frames/s" not in line}
    assert rows["ours SAC"][2:4] == ["1.20", "2.40"]  # × plain loop, × SB3
    assert rows["ours SAC + LEAST"][2:5] == ["1.14", "2.28", "0.950"]  # and LEAST on / off
    assert rows["plain loop SAC + LEAST's value forwards"][4] == "0.970"  # the floor of on / off
    assert rows["plain loop SAC"][4] == ""
    assert set(rows) == {"ours SAC", "ours SAC + LEAST", "plain loop SAC", "plain loop SAC + LEAST's value forwards",
                         "SB3 SAC"}


def test_throughput_pairs_each_repeats_on_with_its_off(monkeypatch, capsys):
    on_fps, off_fps = iter([90.0, 120.0]), iter([100.0, 80.0])
    monkeypatch.setattr(throughput, "run_recipe", lambda algorithm, least, args, workdir, precision: throughput.Run(
        next(on_fps if least else off_fps), 1.0))
    throughput.table(throughput.parse_args(["--algorithms", "td3", "--repeats", "2", "--no-sb3", "--no-plain"]))
    out = capsys.readouterr().out
    assert "ours TD3, LEAST on / off repeat by repeat: 0.900 1.500; median 1.200, mean 1.200 ± 0.300" in out
    assert "/ plain loop repeat by repeat" not in out  # --no-plain: no plain runs to pair with
    assert "a one-thread 256³ matmul took" in out  # how busy the machine was, before and after
    assert "| ours TD3 + LEAST | 105.0 |  |  | 1.167 |" in out  # the medians' ratio, beside the pairs'
    with pytest.raises(ValueError, match="one run per repeat"):
        throughput.paired_ratios([throughput.Run(1.0, 1.0)], [])


def test_throughput_pairs_ours_with_the_plain_loop_of_the_same_repeat(monkeypatch, capsys):
    """Ours / plain loop repeat by repeat, as on / off is: a drift in machine load cancels within a repeat."""
    fps = {("ours", False): iter([110.0, 90.0, 100.0]), ("plain", False): iter([100.0, 100.0, 100.0]),
           ("ours", True): iter([99.0] * 3), ("plain", True): iter([98.0] * 3)}
    monkeypatch.setitem(throughput.RUNNERS, "plain", lambda algorithm, args, workdir, least: throughput.Run(
        next(fps[("plain", least)]), 1.0))
    monkeypatch.setattr(throughput, "run_recipe", lambda algorithm, least, args, workdir, precision: throughput.Run(
        next(fps[("ours", least)]), 1.0))
    throughput.table(throughput.parse_args(["--algorithms", "td3", "--repeats", "3", "--no-sb3"]))
    out = capsys.readouterr().out
    assert "ours TD3 / plain loop repeat by repeat: 1.100 0.900 1.000; median 1.000, mean 1.000 ± 0.058" in out
    assert out.count("/ plain loop repeat by repeat") == 1  # LEAST on is paired with its off, not the plain loop


@pytest.mark.parametrize("choice", list(threads.CHOICES))
def test_thread_choices_are_valid_recipe_configs(tmp_path, choice):
    """threads.py's choices: 1 thread, or torch's default (null) whatever the recipe's own default."""
    args = threads.parse_args(["--choices", choice])
    count, env = threads.CHOICES[choice]
    command = throughput.recipe_command(args.algorithm, False, args, tmp_path / "run", threads=count)
    overrides = [item for item in command[2:] if not item.startswith("hydra.")]
    with hydra.initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        cfg = hydra.compose(args.algorithm, overrides=overrides)
    assert resolve_config(cfg, args.algorithm, overrides=overrides).num_threads == count
    assert env == ({"OMP_WAIT_POLICY": "PASSIVE"} if choice == "all-passive" else {})
    with pytest.raises(SystemExit):
        threads.parse_args(["--timeout", "0"])


def test_droq_fused_commands_compare_the_two_update_paths(tmp_path):
    args = droq_fused.parse_args([])
    for path, value in droq_fused.PATHS.items():
        overrides = droq_fused.command(value, args, tmp_path / "run")[2:]
        with hydra.initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
            cfg = resolve_config(hydra.compose("sac", overrides=overrides), "sac", overrides=overrides)
        assert cfg.preset == "droq" and cfg.optim.utd_ratio == 20 and cfg.network.critic_dropout == 0.01
        assert cfg.optim.fused_loss is (value == "true") and cfg.least.enabled is False, path
    with pytest.raises(SystemExit):
        droq_fused.parse_args(["--train-frames", "70", "--frames-per-batch", "50"])
    plain = droq_fused.plain_command(args)
    assert plain[1].endswith("plain_loop.py") and plain[plain.index("--algorithm") + 1] == "droq"
    assert plain[plain.index("--train-frames") + 1] == str(args.train_frames)


def test_throughput_rejects_bad_arguments():
    with pytest.raises(SystemExit):
        throughput.parse_args(["--repeats", "0"])
    with pytest.raises(SystemExit):
        throughput.parse_args(["--train-frames", "300", "--frames-per-batch", "200"])
    # 8 envs share 1,000 warm-up frames: no env finishes an episode, LEAST could never start
    with pytest.raises(SystemExit):
        throughput.parse_args(["--num-envs", "8", "--warmup-frames", "1000"])


def test_throughput_gives_least_the_warm_up_episodes_that_finish():
    """At 8 envs, 8,000 warm-up frames finish 8 episodes (one per env): LEAST starts on those."""
    args = throughput.parse_args(["--num-envs", "8", "--warmup-frames", "8000"])
    assert throughput.warmup_episodes(args) == 8
    assert "least.init_episodes=8" in throughput.recipe_command("sac", True, args, Path("run"))
    assert throughput.warmup_episodes(throughput.parse_args(["--warmup-frames", "2000"])) == 2


def test_throughput_fails_a_least_run_whose_least_never_started(tmp_path):
    scalars = tmp_path / "run" / "scalars" / "least"
    scalars.mkdir(parents=True)
    (scalars / "active.csv").write_text("1000,0.0\n2000,0.0\n")
    with pytest.raises(RuntimeError, match="LEAST was not active"):
        throughput.check_least_active(tmp_path, "sac (LEAST on)")
    (scalars / "active.csv").write_text("1000,0.0\n2000,1.0\n")
    throughput.check_least_active(tmp_path, "sac (LEAST on)")
    with pytest.raises(RuntimeError, match="logged no least/active"):
        throughput.check_least_active(tmp_path / "elsewhere", "sac (LEAST on)")


@pytest.mark.parametrize("algorithm", ["td3", "sac", "redq"])
def test_update_device_check_times_both_paths_on_cpu(algorithm, monkeypatch):
    import torch

    # bf16 too on every CPU: emulated where it is not native (slow, not at these sizes), never dropped
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)
    variants = ("TorchRL", "fused", "fused bf16")
    results = update_device_check.time_updates(algorithm, "cpu", updates=2, repeats=1, batch_size=32, variants=variants)
    assert set(results) == set(variants)
    assert all(ms > 0 for ms in results.values())


def test_update_device_check_plain_td3_reference_trains_and_is_td3_only():
    """The hand-written TD3 update (the eager floor beside the recipe's) runs, and its critic loss falls."""
    import torch
    from tensordict import TensorDict

    results = update_device_check.time_updates("td3", "cpu", updates=2, repeats=1, batch_size=32, variants=("plain",))
    assert set(results) == {"plain"} and results["plain"] > 0
    with hydra.initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        cfg = resolve_config(hydra.compose("td3", overrides=["logger.backend=none"]), "td3", overrides=[])
    torch.manual_seed(0)
    update = update_device_check.plain_td3_update(cfg, 3, 1, torch.device("cpu"))
    batch = TensorDict({"observation": torch.randn(64, 3), "action": torch.rand(64, 1) * 2 - 1,
                        "next": {"observation": torch.randn(64, 3), "reward": torch.randn(64, 1),
                                 "terminated": torch.zeros(64, 1, dtype=torch.bool)}}, [64])
    losses = [float(update(batch)["loss_qvalue"]) for _ in range(60)]
    assert losses[-1] < losses[0]
    with pytest.raises(ValueError, match="td3 only"):
        update_device_check.time_updates("sac", "cpu", updates=1, repeats=1, variants=("plain",))


@pytest.mark.slow
def test_checkpoint_buffer_benchmark_round_trips_the_recipes_transition_layout(tmp_path):
    """The layout comes from a real TD3 run (the default saves its buffer), and random transitions fill it."""
    import checkpoint_buffer
    import torch

    layout, config = checkpoint_buffer.transition_layout("Hopper-v5", tmp_path / "layout")
    assert layout["observation"] == ((11,), torch.float32) and layout["action"] == ((3,), torch.float32)
    assert "next.reward" in layout and config["checkpoint"]["save_buffer"] is True  # the default
    transitions = checkpoint_buffer.random_transitions(layout, 64)
    assert transitions.batch_size == torch.Size([64]) and transitions["next", "done"].dtype == torch.bool


@pytest.mark.slow
def test_update_device_check_trains_td3_and_sac_with_least_on_the_device(tmp_path):
    """The GPU check's end-to-end part, run on the CPU: both trainings finish with LEAST active."""
    import os
    import subprocess

    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "update_device_check.py"), "--device", "cpu", "--algorithm", "td3",
         "--train-frames", "400", "--updates", "1", "--repeats", "1"],
        cwd=tmp_path, env=dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1"), capture_output=True, text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for algorithm in ("td3", "sac"):
        assert f"recipes/{algorithm}_least.py on cpu, LEAST on (env on the CPU)" in proc.stdout
    assert proc.stdout.count("least/active 1,") == 2


def test_reruns_compares_never_set_nan_counters_as_equal():
    """A float counter that is NaN in both states (never set) is no difference; a real change still is."""
    import math

    import reruns

    assert reruns.differences({"last_entropy": math.nan}, {"last_entropy": math.nan}) == []
    assert reruns.differences({"last_entropy": math.nan}, {"last_entropy": 0.5}) == ["/last_entropy"]
    assert reruns.differences({"beta": 0.25}, {"beta": 0.5}) == ["/beta"]


def test_least_overhead_floor_computes_what_the_hook_computes():
    """The plain-PyTorch floor times the hook's own arithmetic: same Q̂ and G, and it follows weight updates."""
    import torch

    from torchrl_least import LEAST_KEYS, LEASTValueHook

    torch.manual_seed(0)
    _, loss = least_overhead.make_td3(hidden=(32, 32))
    hook = LEASTValueHook.from_loss(loss)
    floor = least_overhead.plain_hook_floor(loss)
    root, nxt = least_overhead.step_inputs(4, 5, with_values=False)
    nxt["terminated"] = torch.tensor([[False], [True], [False], [True]])

    def both():
        out = hook(root.clone(False).set("next", nxt.clone(False)))
        q, td_error = floor(root["observation"], root["action"], nxt["observation"], nxt["reward"], nxt["terminated"])
        return out[LEAST_KEYS.q], out[LEAST_KEYS.td_error], q, td_error

    hook_q, hook_g, floor_q, floor_g = both()
    torch.testing.assert_close(floor_q, hook_q)
    torch.testing.assert_close(floor_g, hook_g)
    with torch.no_grad():  # an optimiser-like in-place step on a target critic: both must see it
        loss.target_qvalue_network_params["module", "4", "bias"].add_(1.0)
    moved = both()
    assert not torch.allclose(moved[3], floor_g)
    torch.testing.assert_close(moved[2], moved[0])
    torch.testing.assert_close(moved[3], moved[1])


@pytest.mark.parametrize("count", [1, 2])
def test_layer_forms_compute_the_same_values_and_gradients(count):
    """The two timed forms of the critics are one computation: same outputs, same gradients."""
    import torch

    critics = layer_forms.twin_critics(seed=0, hidden=16, count=count)
    stacked = layer_forms.stacked_parameters(critics)
    fused, split = layer_forms.fused_forward(stacked), layer_forms.split_forward(critics)
    x, target = torch.randn(8, layer_forms.OBS_DIM + layer_forms.ACT_DIM), torch.randn(8, 1)
    torch.testing.assert_close(fused(x), split(x))
    fused_params = [tensor for pair in stacked for tensor in pair]
    split_params = [parameter for critic in critics for parameter in critic.parameters()]
    layer_forms._loss_step(fused, x, target, fused_params)
    layer_forms._loss_step(split, x, target, split_params)
    linears = [[layer for layer in critic if isinstance(layer, torch.nn.Linear)] for critic in critics]
    for (weight, bias), layers in zip(stacked, zip(*linears)):
        for critic, layer in enumerate(layers):
            torch.testing.assert_close(weight.grad[critic], layer.weight.grad)
            torch.testing.assert_close(bias.grad[critic], layer.bias.grad)


def test_collection_overhead_times_an_active_least_in_batched_envs(capsys):
    """Two envs, 10-step episodes: each LEAST mode is active after the warm-up; nothing is timed here."""
    medians = collection_overhead.main(["--num-envs", "2", "--frames-per-batch", "20", "--repeats", "2",
                                        "--max-episode-steps", "10"])
    assert set(medians) == set(collection_overhead.MODES) and all(value > 0 for value in medians.values())
    out = capsys.readouterr().out
    assert "2 env(s)" in out and "LEAST's cost:" in out and "the hook's forward itself:" in out
    args = collection_overhead.parse_args(["--num-envs", "2", "--frames-per-batch", "20", "--max-episode-steps", "10"])
    collector, least = collection_overhead.build("td3", "full hook", args)
    assert next(collector).batch_size == (2, 10) and least.value_hook is not None  # two envs stepped together
    # the entries-only transform carries LEAST's five entries, with no decision in them
    collector, entries_only = collection_overhead.build("td3", "entries only", args)
    batch = next(collector)
    assert isinstance(entries_only, collection_overhead.EntriesOnly)
    five = (LEAST_KEYS.q, LEAST_KEYS.td_error, LEAST_KEYS.threshold, LEAST_KEYS.stopped, LEAST_KEYS.stop_rate)
    assert set(batch["next", "least"].keys()) == {key[1] for key in five}
    assert batch["next", *LEAST_KEYS.threshold].isnan().all() and not batch["next", *LEAST_KEYS.stopped].any()
    collector, _ = collection_overhead.build("td3", "stop rate only", args)
    assert set(next(collector)["next", "least"].keys()) == {LEAST_KEYS.stop_rate[1]}  # what the policy reads, alone
    # the stand-in's constant Q̂ never cuts (main raises if it does), so its episodes run to the limit
    collector, stand_in = collection_overhead.build("td3", "stand-in hook", args)
    for _ in range(3):
        batch = next(collector)
    assert stand_in.active and stand_in.num_cuts == 0 and not batch["next", "truncated"][:, :-1].any()
    with pytest.raises(SystemExit):
        collection_overhead.parse_args(["--num-envs", "8", "--frames-per-batch", "500"])


def test_cpu_model_tells_cpu_types_with_one_name_apart():
    def cpuinfo(family, flags):
        return f"processor\t: 0\nmodel name\t: AMD EPYC\ncpu family\t: {family}\nmodel\t\t: 1\nflags\t\t: {flags}\n"

    old, new = throughput.cpu_model(cpuinfo(23, "fpu avx2 fma")), throughput.cpu_model(cpuinfo(26, "avx2 avx512f avx512_bf16"))
    assert old == "AMD EPYC (family 23 model 1; AVX2)"
    assert new == "AMD EPYC (family 26 model 1; AVX2, AVX-512, AVX512-BF16)"
    assert "AMX-BF16" in throughput.cpu_model(cpuinfo(6, "avx2 avx512f avx512_bf16 amx_bf16"))


def test_matmul_share_finds_the_products_of_both_update_forms():
    """The fused form runs baddbmm, the plain one addmm / mm: both must be counted (nothing is timed)."""
    functions, batch = update_device_check.make_updates("td3", "cpu", batch_size=32, variants=("fused", "plain"))
    for update in functions.values():
        assert update_device_check.matmul_ms(update, batch, updates=2) > 0.0


def test_matmul_probe_times_one_thread_and_gives_the_threads_back():
    import torch

    threads = torch.get_num_threads()
    assert throughput.matmul_probe_us(size=32, calls=5) > 0.0
    assert torch.get_num_threads() == threads


def test_gc_pauses_runs_the_recipe_with_its_freeze_and_without(capsys):
    """Two tiny TD3 runs in fresh processes: the run as it is freezes its built objects, the other arm none."""
    results = gc_pauses.main(["--repeats", "1", "--warmup-frames", "100", "--train-frames", "200",
                              "--frames-per-batch", "100"])
    freeze, no_freeze = results["freeze"][0], results["no freeze"][0]
    assert freeze["frozen"] > 10_000 and no_freeze["frozen"] == 0
    for result in (freeze, no_freeze):
        assert result["loop_s"] > 0 and 0 <= result["share"] < 1 and len(result["counts"]) == 3
    assert "| freeze |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        gc_pauses.parse_args(["--train-frames", "150", "--frames-per-batch", "100"])


def test_policy_draw_times_the_actor_and_the_sampler_on_the_same_draws(capsys):
    """A tiny run: both modules timed at each batch, after the check that they draw the same actions."""
    results = policy_draw.main(["--batches", "1", "3", "--calls", "5", "--repeats", "2"])
    assert set(results) == {1, 3} and all(set(times) == {"actor", "sampler"} for times in results.values())
    assert all(value > 0.0 for times in results.values() for value in times.values())
    assert "| 3 |" in capsys.readouterr().out


def test_policy_draw_times_the_call_inside_the_sac_recipe():
    """One tiny pair of recipe runs: every training frame's policy call timed, for the actor and the sampler."""
    loop = policy_draw.in_loop(pairs=1, train_frames=20, warmup_frames=100)
    assert set(loop) == {"actor", "sampler"}
    assert all(len(values) == 1 and values[0] > 0.0 for values in loop.values())


def test_policy_draw_rejects_bad_arguments():
    for argv in (["--calls", "0"], ["--repeats", "0"], ["--batches", "0"], ["--in-loop", "-1"],
                 ["--in-loop-frames", "0"], ["--in-loop-warmup", "0"]):
        with pytest.raises(SystemExit):
            policy_draw.parse_args(argv)
