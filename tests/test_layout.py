"""The house's limits: short modules, classes and functions, and docs that live in the repository.

No module of ``torchrl_least/`` over 400 lines (aim for 300), no class over 300, no function over 80
(the recipes' ``main`` aside: they are not in the package). The modules still over a limit are
listed with the size they may not grow past; splitting one removes its line here, and a new
module over a limit fails at once.
"""

from __future__ import annotations

import ast
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "torchrl_least"
MODULE_LINES, CLASS_LINES, FUNCTION_LINES = 400, 300, 80

# Modules still to split (one concern per module), with the most lines each may have until it is: none left.
OVERSIZED_MODULES: dict[str, int] = {}
OVERSIZED_FUNCTIONS: dict[tuple[str, str], int] = {}


def package_modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", package_modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_modules_classes_and_functions_stay_short(path):
    name = path.relative_to(PACKAGE).as_posix()
    source = path.read_text()
    lines = len(source.splitlines())
    assert lines <= OVERSIZED_MODULES.get(name, MODULE_LINES), f"{name}: {lines} lines"
    for node in ast.walk(ast.parse(source)):
        length = getattr(node, "end_lineno", 0) - getattr(node, "lineno", 0) + 1
        if isinstance(node, ast.ClassDef):
            assert length <= CLASS_LINES, f"{name}: class {node.name} has {length} lines"
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            limit = OVERSIZED_FUNCTIONS.get((name, node.name), FUNCTION_LINES)
            assert length <= limit, f"{name}: {node.name}() has {length} lines"


def test_the_allowances_only_shrink():
    """An allowance above the module's size is stale: lower it to what the module has now."""
    for name, allowed in OVERSIZED_MODULES.items():
        lines = len((PACKAGE / name).read_text().splitlines())
        assert lines > MODULE_LINES, f"{name} is within the limit now ({lines}): remove it from OVERSIZED_MODULES"
        assert lines == allowed, f"{name} has {lines} lines: set its allowance to that"


def test_the_rule_reads_in_one_short_file():
    """What a reader checks against the paper: the rule's state and decisions, and the transform's wiring."""
    for name in ("stop_rule.py", "transforms/least.py", "transforms/least_base.py", "functional.py"):
        assert len((PACKAGE / name).read_text().splitlines()) <= 300, name


def test_nothing_points_outside_the_repository_for_its_design():
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    if not tracked:
        pytest.skip("not a git checkout")
    offenders = []
    for name in tracked:
        if not name.endswith((".py", ".md", ".yaml", ".sh", ".toml", ".txt")) or name == "tests/test_layout.py":
            continue
        if not (ROOT / name).exists():  # deleted in the working tree, not yet committed
            continue
        text = (ROOT / name).read_text(errors="ignore")
        if "shared/" in text or "DESIGN.md" in text or "DESIGN §" in text:
            offenders.append(name)
    assert not offenders, f"these files send the reader outside the repository: {offenders}"
    design = (ROOT / "docs" / "design.md").read_text()
    for section in ("## 2. Parts and data flow", "## 3. The stopping rule", "## 5. Shadow mode", "## 6. Runs"):
        assert section in design
