"""Report tables: the one writer of Markdown tables (and their plain-text twin) in the package.

Every report, summary and benchmark renders its tables here, so a value looks the same
everywhere: a missing or non-finite number is :data:`MISSING` (``n/a``), an integer is written
as one, a float with ``digits`` decimals, a string as it is (pre-formatted cells such as
``"2.31 / 4.10 m"`` pass through).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from gnss_outliers.features.lazy import lazy_module

pd = lazy_module("pandas")

MISSING = "n/a"


def cell(value, digits: int = 2) -> str:
    """One table cell (see the module docstring)."""
    if value is None:
        return MISSING
    if isinstance(value, str):
        return value
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return str(bool(value))
    if hasattr(value, "item") and not isinstance(value, (int, float)):  # a numpy scalar
        value = value.item()
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.{digits}f}" if math.isfinite(value) else MISSING
    return str(value)


def _rows(table, columns: Sequence[str] | None) -> tuple[list[str], list[list]]:
    if isinstance(table, pd.DataFrame):
        cols = [str(c) for c in table.columns]
        return cols, [list(r) for r in table.itertuples(index=False, name=None)]
    if columns is None:
        raise ValueError("rows without a DataFrame need their column names")
    return [str(c) for c in columns], [list(r) for r in table]


def markdown_header(columns: Sequence[str]) -> str:
    """The header and rule lines of a Markdown table (a table streamed row by row, as a
    benchmark prints it, is this and then :func:`markdown_row` per row)."""
    return "| " + " | ".join(map(str, columns)) + " |\n" + "|" + "---|" * len(columns)


def markdown_row(values: Sequence, digits: int = 2) -> str:
    """One Markdown table row."""
    return "| " + " | ".join(cell(v, digits) for v in values) + " |"


def markdown_table(table, columns: Sequence[str] | None = None, digits: int = 2) -> str:
    """A Markdown table of a DataFrame, or of ``rows`` (an iterable of sequences) under
    ``columns``."""
    cols, rows = _rows(table, columns)
    return "\n".join([markdown_header(cols), *(markdown_row(r, digits) for r in rows)])


def text_table(table, columns: Sequence[str] | None = None, digits: int = 2) -> str:
    """The same table as aligned plain text (first column left, the others right)."""
    cols, rows = _rows(table, columns)
    cells = [cols] + [[cell(v, digits) for v in r] for r in rows]
    w = [max(len(row[i]) for row in cells) for i in range(len(cols))]
    out = []
    for j, row in enumerate(cells):
        out.append("  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i])
                             for i, c in enumerate(row)))
        if j == 0:
            out.append("  ".join("-" * x for x in w))
    return "\n".join(out)
