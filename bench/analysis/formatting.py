"""How the reports write numbers and tables, so report.md of a run and of a sweep agree."""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def fmt(value: object, digits: int = 2, unit: str = "") -> str:
    """A value as a report prints it: floats to ``digits`` places, "-" when there is none."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """The lines of a markdown table."""
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines
