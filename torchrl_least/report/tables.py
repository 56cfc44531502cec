"""Markdown tables and number formats shared by the report's sections."""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

__all__ = [
    "replace_block",
    "table",
]


def _fmt(value: float, digits: int = 3) -> str:
    """A number for a table: 3 significant digits, ``—`` for NaN."""
    if value is None or not np.isfinite(value):
        return "—"
    return f"{value:.{digits}g}" if abs(value) < 1e5 else f"{value:.3e}"


def _frames(value: float) -> str:
    """Frames with thousands separators, ``not reached`` for NaN."""
    return "not reached" if not np.isfinite(value) else f"{value:,.0f}"


def _mean_std(values) -> str:
    """``mean ± std`` of the finite values (one value: itself; none: ``—``)."""
    values = np.asarray([v for v in values if np.isfinite(v)], dtype=np.float64)
    if values.size == 0:
        return "—"
    return f"{_fmt(values.mean())} ± {_fmt(values.std())}" if values.size > 1 else _fmt(values[0])


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """A markdown table's lines."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]


def replace_block(content: str, name: str, block: str) -> str:
    """``content`` with the text between its ``<!-- NAME:start -->`` and ``<!-- NAME:end -->`` markers set to ``block``.

    How results/README.md keeps tables that scripts read from the run folders: the prose around
    the markers is hand-written, the block between them is rewritten on every rebuild.

    Examples:
        >>> replace_block("a\\n<!-- t:start -->\\nold\\n<!-- t:end -->\\nb", "t", "new")
        'a\\n<!-- t:start -->\\nnew\\n<!-- t:end -->\\nb'
    """
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    if content.count(start) != 1 or content.count(end) != 1:
        raise ValueError(f"expected one {start} ... {end} pair of markers, found {content.count(start)} start "
                         f"and {content.count(end)} end markers")
    # a function as the replacement: the block is inserted as it is (a backslash in it is not an escape)
    return re.sub(re.escape(start) + ".*?" + re.escape(end), lambda _: f"{start}\n{block}\n{end}", content,
                  flags=re.S)
