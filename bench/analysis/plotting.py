"""Matplotlib for files, not screens, and the one way the reports save a figure."""

from __future__ import annotations

import json
import os
import signal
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


def save_figures(jobs: Sequence[FigureJob], drawing: Drawing | None = None) -> list[str]:
    """Draw and save every job's figure; the links of those made, in the jobs' order.

    A figure takes 0.15-0.3 s to render and a run's report has six or more: where the
    system forks, every other job is drawn by a child process while this one draws the
    rest, so that a report on two cores waits for half of them. ``drawing``: some of the
    jobs, already being drawn (:class:`Drawing`), are not drawn again."""
    others = [drawing] if drawing is not None else []
    started = {path for d in others for path in d.paths}
    rest = [job for job in jobs if job[0] not in started]
    try:
        others.append(Drawing(rest[1::2]))
        mine = [_draw(job) for job in rest[0::2]]
    except BaseException:
        for d in others:
            d.abandon()
        raise
    links = dict(zip((job[0] for job in rest[0::2]), mine, strict=True))
    for d in others:
        links.update(zip(d.paths, d.results(), strict=True))
    return [link for link in (links.get(path) for path, _ in jobs) if link is not None]


class Drawing:
    """Figures drawn by a child process while this one goes on (where the system forks;
    elsewhere at once, here): a report starts those that need only the run's data before
    it computes its metrics. :meth:`results` waits for them."""

    def __init__(self, jobs: Sequence[FigureJob]) -> None:
        self.paths = [path for path, _ in jobs]
        self._pid: int | None = None
        self._pipe = -1
        self._done: list[str | None] | None = None
        if not jobs or not hasattr(os, "fork"):
            self._done = [_draw(job) for job in jobs]
            return
        read_end, write_end = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the child: its figures, then their links
            os.close(read_end)
            code = 1
            try:
                os.write(write_end, json.dumps([_draw(job) for job in jobs]).encode())
                code = 0
            except BaseException:  # the parent reports it; the child only says what happened
                traceback.print_exc()
            finally:
                os._exit(code)
        os.close(write_end)
        self._pid, self._pipe = pid, read_end

    def results(self) -> list[str | None]:
        """Each job's link (None: no data for it), in the jobs' order; OutputError if the
        child failed."""
        if self._done is not None:
            return self._done
        with os.fdopen(self._pipe, "rb") as pipe:
            answer = pipe.read()
        _, status = os.waitpid(self._pid, 0)
        code = os.waitstatus_to_exitcode(status)
        if code != 0:
            raise OutputError(
                f"drawing the report's figures failed (its process exited with {code})"
            )
        self._done = json.loads(answer)
        return self._done

    def abandon(self) -> None:
        """This process failed meanwhile: the child's figures are not wanted, but it is
        waited for (no zombie)."""
        if self._done is None and self._pid is not None:
            os.kill(self._pid, signal.SIGKILL)
            os.close(self._pipe)
            os.waitpid(self._pid, 0)
            self._done = [None] * len(self.paths)


def _draw(job: FigureJob) -> str | None:
    path, draw = job
    fig = draw()
    if fig is None:
        return None
    fig.tight_layout()
    return save_figure(fig, path)
