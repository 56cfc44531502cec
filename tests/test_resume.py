"""A resume continues only the run the request describes; a mismatch changes nothing on disk."""

from __future__ import annotations

import hashlib
from pathlib import Path

import hydra
import pytest
from omegaconf import OmegaConf

from torchrl_least.training import ResumeMismatch, RunFinished, resolve_config, save_checkpoint
from torchrl_least.training.resume import config_differences, flatten_config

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
                          "logger.backend=none", "checkpoint.every=500", "num_threads=1", f"logger.log_dir={run_dir}")
    assert resumed.collector.total_frames == 3000 and resumed.logger.backend == "none"
    assert resumed.checkpoint.every == 500 and resumed.num_threads == 1
    assert "2000 → 3000: extending the run" in caplog.text
    assert "logger.backend: 'csv' → 'none'" in caplog.text
    assert "num_threads: None → 1" in caplog.text and "last bits" in caplog.text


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
