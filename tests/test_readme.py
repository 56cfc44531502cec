"""The README's adoption snippet runs as written."""

from __future__ import annotations

import pathlib
import re

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def test_readme_snippet_runs(capsys):
    text = README.read_text()
    match = re.search(r"<!-- readme-snippet[^>]*-->\s*```python\n(.*?)```", text, re.S)
    assert match, "the README lost its runnable snippet"
    namespace: dict = {}
    exec(compile(match.group(1), "README.md", "exec"), namespace)  # noqa: S102 - our own README
    rollout = namespace["rollout"]
    assert rollout["next", "least", "q"].shape == (5, 1)
    # the policy's noise module wrote σ = σ* (nothing cut yet, β = 0)
    assert rollout["least", "sigma"].eq(0.1).all()
    assert not rollout["next", "least", "stopped"].any()
    assert "torch.Size([5, 1])" in capsys.readouterr().out

    shadow = re.search(r"<!-- readme-snippet-shadow[^>]*-->\s*```python\n(.*?)```", text, re.S)
    assert shadow, "the README lost its shadow-mode snippet"
    exec(compile(shadow.group(1), "README.md", "exec"), namespace)  # noqa: S102 - our own README
    from torchrl_least import LEAST

    watching = namespace["watched"].transform[-1]
    assert isinstance(watching, LEAST) and watching.shadow
    watched = namespace["watched_rollout"]
    assert watched["next", "least", "would_stop"].shape == (5, 1) and not watched["next", "least", "stopped"].any()
    assert namespace["view"].reflection_set is namespace["least"].reflection_set
    would_stop = namespace["would_stop"]
    assert would_stop.shape == (5, 1) and not would_stop.any()  # LEAST is not active yet (start 250,000)


def test_readme_snippet_cuts_once_least_is_active():
    """The snippet's own lines, with short episodes and LEAST active from the start, really cut."""
    text = README.read_text()
    snippet = re.search(r"<!-- readme-snippet[^>]*-->\s*```python\n(.*?)```", text, re.S).group(1)
    edits = {"StepCounter(max_steps=1000)": "StepCounter(max_steps=40)", "max_episode_steps=1000": "max_episode_steps=40",
             "start_frames=250_000, init_episodes=150": "start_frames=0, init_episodes=3",
             "rollout = env.rollout(5, policy)": "rollout = env.rollout(800, policy, break_when_any_done=False)"}
    for old, new in edits.items():
        assert old in snippet, f"the README snippet no longer has {old!r}"
        snippet = snippet.replace(old, new)
    import torch

    torch.manual_seed(0)
    namespace: dict = {}
    exec(compile(snippet, "README.md", "exec"), namespace)  # noqa: S102 - our own README
    rollout, least = namespace["rollout"], namespace["env"].transform[-1]
    stopped = rollout["next", "least", "stopped"].squeeze(-1)
    assert stopped.sum() == least.num_cuts > 0  # LEAST cut episodes, and the env restarted after each
    assert rollout["next", "truncated"].squeeze(-1)[stopped].all()
    assert not rollout["next", "terminated"].any()  # HalfCheetah never terminates; a cut is no termination
    assert least.stop_step_counts.sum() == least.num_cuts
    finite = torch.isfinite(rollout["next", "least", "threshold"]).squeeze(-1)
    assert not finite[:120].any() and finite[120:].any()  # active once 3 episodes (120 steps) are stored
