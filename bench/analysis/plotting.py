"""Matplotlib for files, not screens, and the one way the reports save a figure."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display on a bench host or a sweep worker

import matplotlib.pyplot as plt
from matplotlib.figure import Figure

DPI = 90


def save_figure(fig: Figure, path: Path) -> str:
    """Write ``fig`` as a PNG and free it; the path as a report links it."""
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return f"figures/{path.name}"
