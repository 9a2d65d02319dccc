"""How the reports write numbers."""

from __future__ import annotations


def fmt(value: object, digits: int = 2, unit: str = "") -> str:
    """A value as a report prints it: floats to ``digits`` places, "-" when there is none."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"
