"""A resume continues only the run the request describes; a mismatch changes nothing on disk; a run folder is never mixed."""

from __future__ import annotations

import ast
import gc
import hashlib
import os
import subprocess
import sys
import weakref
from pathlib import Path

import hydra
import pytest
from omegaconf import OmegaConf

from torchrl_least.training import (
    Counters,
    ResumeMismatch,
    RunFinished,
    begin_run,
    configure_run,
    find_checkpoint,
    finish_run,
    prepare_run_dir,
    resolve_config,
    save_checkpoint,
)
from torchrl_least.training.resume import config_differences, flatten_config
from torchrl_least.training.run_folder import previous_run_files

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"
ARGS = ("collector.total_frames=2000", "collector.init_random_frames=100", "collector.frames_per_batch=100",
        "env.name=Hopper-v5")


def resolve(algorithm: str, *overrides: str):
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        cfg = hydra.compose(config_name=algorithm, overrides=list(overrides))
    return resolve_config(cfg, algorithm, overrides=list(overrides))


def folder_digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def run_dir(tmp_path):
    """A folder holding a SAC Hopper run's checkpoint at 1000 of 2000 frames (seed 0), and its config.yaml."""
    run = tmp_path / "run"
    config = OmegaConf.to_container(resolve("sac", *ARGS, f"logger.log_dir={run}"))
    save_checkpoint({"config": config, "counters": {"frames": 1000, "updates": 900, "batches": 10}, "algorithm": "sac"},
                    run / "checkpoints" / "ckpt_0000001000.pt")
    OmegaConf.save(OmegaConf.create(config), run / "config.yaml")
    return run


def test_the_same_command_resumes_and_a_fresh_folder_starts(tmp_path, run_dir):
    assert resolve("sac", *ARGS, f"logger.log_dir={tmp_path / 'other'}").resume is None
    resumed = resolve("sac", *ARGS, f"logger.log_dir={run_dir}")
    assert resumed.resume == str(run_dir / "checkpoints" / "ckpt_0000001000.pt") and resumed.seed == 0
    assert resolve("sac", *ARGS, f"logger.log_dir={run_dir}", "resume=null").resume is None  # null: always afresh


@pytest.mark.parametrize(
    ("change", "listed"),
    [
        (["seed=1"], ["seed: 0 → 1"]),
        (["env.name=Walker2d-v5"], ["env.name: 'Hopper-v5' → 'Walker2d-v5'"]),
        (["least.enabled=false"], ["least.enabled: True → False"]),
        (["optim.gamma=0.9", "seed=7"], ["optim.gamma: 0.99 → 0.9", "seed: 0 → 7"]),
        (["logger.eval_episodes=3"], ["logger.eval_episodes"]),  # the evaluation schedule defines the run
    ],
)
def test_resume_auto_refuses_another_run_listing_every_key_and_changes_nothing(run_dir, change, listed):
    before = folder_digest(run_dir)
    args = [a for a in ARGS if not any(a.startswith(c.split("=")[0] + "=") for c in change)]
    with pytest.raises(ResumeMismatch) as error:
        resolve("sac", *args, *change, f"logger.log_dir={run_dir}")
    message = str(error.value)
    for line in listed:
        assert line in message
    assert "resume=null" in message and "logger.log_dir" in message  # the two ways out
    assert folder_digest(run_dir) == before


def test_a_default_left_out_on_the_command_line_is_compared_too(tmp_path):
    """seed=3 at the start, then the same command without it: the default seed 0 is another run."""
    run = tmp_path / "run"
    config = OmegaConf.to_container(resolve("sac", *ARGS, "seed=3", f"logger.log_dir={run}"))
    save_checkpoint({"config": config, "counters": {"frames": 1000}, "algorithm": "sac"}, run / "checkpoints" / "ckpt_1.pt")
    with pytest.raises(ResumeMismatch, match="seed: 3 → 0"):
        resolve("sac", *ARGS, f"logger.log_dir={run}")


def test_an_explicit_resume_compares_only_the_keys_given(run_dir):
    assert resolve("sac", f"resume={run_dir}").env.name == "Hopper-v5"  # a plain resume=DIR: the run as it was
    with pytest.raises(ResumeMismatch, match="optim.lr: 0.0003 → 0.001"):
        resolve("sac", f"resume={run_dir}", "optim.lr=1e-3")


def test_budget_logging_and_resources_may_differ(run_dir, caplog):
    with caplog.at_level("INFO", logger="torchrl_least.training"):
        resumed = resolve("sac", *[a for a in ARGS if "total_frames" not in a], "collector.total_frames=3000",
                          "logger.backend=none", "checkpoint.every=500", "num_threads=2", f"logger.log_dir={run_dir}")
    assert resumed.collector.total_frames == 3000 and resumed.logger.backend == "none"
    assert resumed.checkpoint.every == 500 and resumed.num_threads == 2
    assert "2000 → 3000: extending the run" in caplog.text
    assert "logger.backend: 'csv' → 'none'" in caplog.text
    assert "num_threads: 1 → 2" in caplog.text and "last bits" in caplog.text


def test_only_the_same_config_of_a_finished_run_is_already_finished(tmp_path):
    run = tmp_path / "run"
    config = OmegaConf.to_container(resolve("sac", *ARGS, f"logger.log_dir={run}"))
    save_checkpoint({"config": config, "counters": {"frames": 2000}, "algorithm": "sac"}, run / "checkpoints" / "ckpt_2.pt")
    with pytest.raises(RunFinished, match="already finished"):
        resolve("sac", *ARGS, f"logger.log_dir={run}")
    with pytest.raises(ResumeMismatch, match="seed: 0 → 1"):
        resolve("sac", *ARGS, "seed=1", f"logger.log_dir={run}")
    with pytest.raises(ValueError, match="pass a larger collector.total_frames"):
        resolve("sac", *[a for a in ARGS if "total_frames" not in a], "collector.total_frames=1500",
                f"logger.log_dir={run}")
    extended = resolve("sac", *[a for a in ARGS if "total_frames" not in a], "collector.total_frames=3000",
                       f"logger.log_dir={run}")
    assert extended.resume.endswith("ckpt_2.pt") and extended.collector.total_frames == 3000


def test_a_checkpoint_of_another_algorithm_is_refused(run_dir):
    with pytest.raises(ValueError, match="is a sac run, not td3"):
        resolve("td3", *ARGS, f"logger.log_dir={run_dir}")


def test_config_differences_sorts_keys_into_their_groups():
    saved = {"seed": 0, "collector": {"total_frames": 10}, "logger": {"backend": "csv", "eval_every": 5},
             "num_threads": None, "checkpoint": {"every": 1}, "only_old": 1}
    requested = {"seed": 1, "collector": {"total_frames": 20}, "logger": {"backend": "wandb", "eval_every": 6},
                 "num_threads": 2, "checkpoint": {"every": 2}, "only_new": 1}
    groups = config_differences(saved, requested)
    assert groups == {
        "defining": {"seed": (0, 1), "logger.eval_every": (5, 6)},
        "budget": {"collector.total_frames": (10, 20)},
        "warned": {"num_threads": (None, 2)},
        "free": {"logger.backend": ("csv", "wandb"), "checkpoint.every": (1, 2)},
    }
    assert config_differences(saved, requested, keys=["only_new"])["defining"] == {"only_new": ("<absent>", 1)}
    assert flatten_config({"a": {"b": [1]}}) == {"a.b": [1]}


def test_an_explicit_resume_writes_into_the_folder_it_was_given(run_dir, tmp_path):
    """A copied run folder resumes into the copy; another logger.log_dir beside it is refused, naming both."""
    import shutil

    copy = tmp_path / "copied_run"
    shutil.copytree(run_dir, copy)
    for given in (copy, copy / "checkpoints", sorted((copy / "checkpoints").glob("ckpt_*.pt"))[-1]):
        assert Path(resolve("sac", f"resume={given}").logger.log_dir) == copy.absolute()
    with pytest.raises(ValueError, match=f"found in {copy}.*logger.log_dir={tmp_path / 'elsewhere'}"):
        resolve("sac", f"resume={copy}", f"logger.log_dir={tmp_path / 'elsewhere'}")


# -- the run folder: never wiped, never mixed ----------------------------------------------------
def test_logs_without_a_checkpoint_are_compared_like_a_checkpoint(tmp_path, caplog):
    """A run killed before its first checkpoint left its config.yaml and logs: only the same run starts there."""
    run = tmp_path / "run"
    run.mkdir()
    OmegaConf.save(resolve("sac", *ARGS, f"logger.log_dir={run}"), run / "config.yaml")
    (run / "train_episodes.csv").write_text("frames,env,length,return,cut,terminated,x,y\n100,0,20,1.0,0,1,,\n")
    before = folder_digest(run)
    with pytest.raises(ResumeMismatch, match="stopped before its first checkpoint") as error:
        resolve("sac", *ARGS, "seed=1", f"logger.log_dir={run}")
    assert "seed: 0 → 1" in str(error.value) and "Nothing was changed on disk" in str(error.value)
    assert folder_digest(run) == before
    with caplog.at_level("INFO", logger="torchrl_least.training"):
        fresh = resolve("sac", *ARGS, f"logger.log_dir={run}")
    assert fresh.resume is None and "starts again from frame 0" in caplog.text
    assert resolve("sac", *ARGS, "seed=1", f"logger.log_dir={run}", "resume=null").seed == 1  # null: asked afresh
    assert folder_digest(run) == before


def _fake_run(folder: Path, exp_name: str, frames: tuple[int, ...]) -> None:
    (folder / exp_name / "scalars" / "eval").mkdir(parents=True)
    (folder / exp_name / "scalars" / "eval" / "return.csv").write_text("".join(f"{f},1.0\n" for f in frames))
    for name in ("config.yaml", "run.log", "train_episodes.csv", "resumes.csv", "least_snapshot_100.npz",
                 "reflection_set_100.npz", "eval_positions.csv", "least_stop_steps.csv"):
        (folder / name).write_text(name)
    for f in frames:
        save_checkpoint({"frames": f}, folder / "checkpoints" / f"ckpt_{f:010d}.pt")


def test_a_fresh_start_moves_the_earlier_run_aside_and_deletes_nothing(tmp_path, caplog):
    run = tmp_path / "run"
    _fake_run(run, "sac_x", (100, 200))
    (run / "notes.txt").write_text("mine")  # not a run's file: stays
    before = folder_digest(run)
    cfg = OmegaConf.create({"logger": {"log_dir": str(run), "exp_name": "sac_x"}, "seed": 0})
    with caplog.at_level("WARNING", logger="torchrl_least.training"):
        prepare_run_dir(cfg, None, previous_run_files(run, "sac_x"))
    assert "2 checkpoint(s) of the run there moved" in caplog.text and "least_snapshot_100.npz" in caplog.text
    assert find_checkpoint_or_none(run) is None and not (run / "sac_x").exists()
    (replaced,) = (run / "replaced").iterdir()
    (replaced_checkpoints,) = (run / "checkpoints" / "replaced").iterdir()
    moved = {**{f"{p.relative_to(replaced)}": d for p, d in _digests(replaced)},
             **{f"checkpoints/{p.relative_to(replaced_checkpoints)}": d for p, d in _digests(replaced_checkpoints)}}
    assert moved == {k: v for k, v in before.items() if k != "notes.txt"}  # every file kept, byte for byte
    assert (run / "notes.txt").read_text() == "mine"
    assert OmegaConf.load(run / "config.yaml").seed == 0  # the new run's


def _digests(folder: Path):
    return [(p, hashlib.sha256(p.read_bytes()).hexdigest()) for p in sorted(folder.rglob("*")) if p.is_file()]


def find_checkpoint_or_none(run: Path):
    try:
        return find_checkpoint(run)
    except ValueError:
        return None


def test_a_resume_from_an_older_checkpoint_moves_the_abandoned_branch_aside(tmp_path, caplog):
    """Resumed from 100 with 200 and 300 on disk: a later resume=auto must find this branch, not the old one."""
    run = tmp_path / "run"
    _fake_run(run, "sac_x", (100, 200, 300))
    cfg = OmegaConf.create({"logger": {"log_dir": str(run), "exp_name": "sac_x"}})
    with caplog.at_level("INFO", logger="torchrl_least.training"):
        prepare_run_dir(cfg, resume_frames=100)
    assert find_checkpoint(run).name == "ckpt_0000000100.pt"
    (aside,) = (run / "checkpoints" / "replaced").iterdir()
    assert sorted(p.name for p in aside.iterdir()) == ["ckpt_0000000200.pt", "ckpt_0000000300.pt"]
    assert "belong to the branch this resume abandons" in caplog.text
    assert "dropped the 2 CSV rows" in caplog.text
    assert (run / "sac_x" / "scalars" / "eval" / "return.csv").read_text() == "100,1.0\n"
    assert (run / "train_episodes.csv").exists()  # a resume keeps the run's files (their rows are trimmed as read)


def test_resume_auto_looks_in_the_folder_a_fresh_run_would_write(tmp_path, monkeypatch):
    """Outside Hydra, with logger.log_dir left null, both use outputs/<exp_name>: one place decides."""
    monkeypatch.chdir(tmp_path)
    fresh = resolve("sac", *ARGS)
    assert fresh.logger.log_dir == str(tmp_path / "outputs" / "sac_Hopper-v5_least_seed0") and fresh.resume is None
    save_checkpoint({"config": OmegaConf.to_container(fresh), "counters": {"frames": 1000}, "algorithm": "sac"},
                    Path(fresh.logger.log_dir) / "checkpoints" / "ckpt_0000001000.pt")
    assert resolve("sac", *ARGS).resume.endswith("ckpt_0000001000.pt")


def test_no_import_cycle_among_the_package_modules():
    """Every import, at the top or inside a function, between two modules that are not a package's ``__init__``."""
    package = Path(__file__).resolve().parents[1] / "torchrl_least"
    names = {".".join(p.relative_to(package.parent).with_suffix("").parts): p
             for p in package.rglob("*.py") if p.name != "__init__.py"}
    graph = {}
    for name, path in names.items():
        imported = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                imported |= {node.module, *(f"{node.module}.{alias.name}" for alias in node.names)}
            elif isinstance(node, ast.Import):
                imported |= {alias.name for alias in node.names}
        graph[name] = imported & set(names) - {name}

    def cycle_from(start, node, seen):
        for nxt in graph[node]:
            if nxt == start:
                return [start, node]
            if nxt not in seen:
                seen.add(nxt)
                if found := cycle_from(start, nxt, seen):
                    return found
        return None

    cycles = {name: cycle_from(name, name, set()) for name in graph}
    assert not {name: c for name, c in cycles.items() if c}


def test_a_config_error_is_one_line_and_leaves_no_folder(tmp_path):
    """Through the command line: the message alone, a non-zero exit, no outputs/<date>/<time>/ left."""
    env = {**os.environ, "MUJOCO_GL": "egl"}
    recipe = Path(__file__).resolve().parents[1] / "recipes" / "sac_least.py"
    for override, message in (("seed=abc", "config error: seed must be an int >= 0, got 'abc'"),
                              ("least.start_frame=5", "did you mean least.start_frames?")):
        proc = subprocess.run([sys.executable, str(recipe), override], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr[-2000:]
        assert list(tmp_path.iterdir()) == []


def test_configure_run_exits_on_a_config_error_and_returns_none_when_finished(tmp_path):
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        cfg = hydra.compose(config_name="sac", overrides=["least.start_frames=-5"])
    with pytest.raises(SystemExit, match="config error: least.start_frames must be an int >= 0, got -5"):
        configure_run(cfg, "sac")
    run = tmp_path / "run"
    config = OmegaConf.to_container(resolve("sac", *ARGS, f"logger.log_dir={run}"))
    save_checkpoint({"config": config, "counters": {"frames": 2000}, "algorithm": "sac"}, run / "checkpoints" / "ckpt_2.pt")
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        cfg = hydra.compose(config_name="sac", overrides=[*ARGS, f"logger.log_dir={run}"])
    assert configure_run(cfg, "sac", lambda c: resolve_config(c, "sac", [*ARGS, f"logger.log_dir={run}"])) is None


class _Node:
    """An object that can sit in a reference cycle and be watched through a weak reference."""


class _SavingCheckpointer:
    """What begin_run and finish_run use of a Checkpointer: a folder and a save that records its call."""

    def __init__(self, directory: Path) -> None:
        self.directory, self.saved = directory, 0

    def save(self, counters, parts, replay_buffer) -> None:
        self.saved += 1


def test_a_run_freezes_what_it_built_for_its_loop_and_unfreezes_it_at_the_end(tmp_path):
    """Full collections in the loop skip the objects alive at its start; a sweep's next run gets them back."""
    run = tmp_path / "run"
    cfg = resolve("td3", *ARGS, f"logger.log_dir={run}")
    checkpointer = _SavingCheckpointer(run / "checkpoints")
    assert gc.get_freeze_count() == 0
    gc.disable()  # only begin_run's own collection may free the build's garbage below
    try:
        garbage = _Node()
        garbage.itself = garbage
        build_garbage = weakref.ref(garbage)
        del garbage
        begin_run(cfg, checkpointer)
    finally:
        gc.enable()
    try:
        assert build_garbage() is None  # freed before the freeze, not frozen with what is alive
        frozen = gc.get_freeze_count()
        cycle = _Node()  # garbage the loop makes in a reference cycle is still collected
        cycle.itself = cycle
        collected = weakref.ref(cycle)
        del cycle
        gc.collect()
        assert frozen > 1000 and collected() is None and gc.get_freeze_count() == frozen
    finally:
        finish_run(checkpointer, Counters(frames=10), {}, None, None, {})
    assert gc.get_freeze_count() == 0 and checkpointer.saved == 1 and (run / "config.yaml").exists()
