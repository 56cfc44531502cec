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

    assert isinstance(namespace["watch"], LEAST) and namespace["watch"].shadow
    assert namespace["view"].reflection_set is namespace["least"].reflection_set
    would_stop = namespace["would_stop"]
    assert would_stop.shape == (5, 1) and not would_stop.any()  # LEAST is not active yet (start 250,000)
