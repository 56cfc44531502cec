"""Markdown tables and number formats shared by the report's sections."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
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
