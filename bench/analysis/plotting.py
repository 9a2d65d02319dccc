"""Matplotlib for files, not screens, and the one way the reports save a figure."""

from __future__ import annotations

import json
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display on a bench host or a sweep worker

import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from bench.errors import OutputError

DPI = 90


def save_figure(fig: Figure, path: Path) -> str:
    """Write ``fig`` as a PNG and free it; the path as a report links it."""
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return f"figures/{path.name}"


#: a figure's job: where it goes, and what draws it (None: the run has no data for it)
FigureJob = tuple[Path, Callable[[], Figure | None]]


def save_figures(jobs: Sequence[FigureJob]) -> list[str]:
    """Draw and save every job's figure; the links of those made, in the jobs' order.

    A figure takes 0.15-0.3 s to render and a run's report has six or more: where the
    system forks, every other job is drawn by a child process while this one draws the
    rest, so that a report on two cores waits for half of them."""
    if len(jobs) < 2 or not hasattr(os, "fork"):
        return [link for link in (_draw(job) for job in jobs) if link is not None]
    mine, theirs = list(range(0, len(jobs), 2)), list(range(1, len(jobs), 2))
    read_end, write_end = os.pipe()
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # the child: its figures, then the indices of those it made
        os.close(read_end)
        code = 1
        try:
            made = [k for k in theirs if _draw(jobs[k]) is not None]
            os.write(write_end, json.dumps(made).encode())
            code = 0
        except BaseException:  # the parent reports it; the child only says what happened
            traceback.print_exc()
        finally:
            os._exit(code)
    os.close(write_end)
    try:
        made = [k for k in mine if _draw(jobs[k]) is not None]
    finally:
        with os.fdopen(read_end, "rb") as pipe:
            answer = pipe.read()
        _, status = os.waitpid(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        raise OutputError(f"drawing the report's figures failed (its process exited with {code})")
    made += json.loads(answer)
    return [f"figures/{jobs[k][0].name}" for k in sorted(made)]


def _draw(job: FigureJob) -> str | None:
    path, draw = job
    fig = draw()
    if fig is None:
        return None
    fig.tight_layout()
    return save_figure(fig, path)
