"""Saving a report's figures on two processes: the same files and links as one, in order."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

from bench.analysis import plotting
from bench.analysis.plotting import Drawing, plt, save_figures
from bench.errors import OutputError


def _line(k: int):
    def draw():
        fig, ax = plt.subplots(figsize=(4, 3))
        t = np.linspace(0.0, 10.0, 500)
        ax.plot(t, np.sin((k + 1) * t))
        ax.set_title(f"figure {k}")
        return fig

    return draw


def _jobs(folder: Path) -> list:
    """Five figures, the fourth with no data (None): four made."""
    jobs = [(folder / f"f{k}.png", _line(k)) for k in range(5)]
    jobs[3] = (folder / "f3.png", lambda: None)
    return jobs


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the two-process path needs fork")
def test_two_processes_save_what_one_does(tmp_path: Path, monkeypatch) -> None:
    (tmp_path / "two").mkdir()
    (tmp_path / "one").mkdir()
    two = save_figures(_jobs(tmp_path / "two"))
    monkeypatch.delattr(plotting.os, "fork")  # this system, as one that cannot fork
    one = save_figures(_jobs(tmp_path / "one"))
    assert two == one == [f"figures/f{k}.png" for k in (0, 1, 2, 4)]
    assert _digests(tmp_path / "two") == _digests(tmp_path / "one")
    assert len(_digests(tmp_path / "one")) == 4


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the two-process path needs fork")
def test_a_figure_that_fails_in_the_child_is_a_clear_error(tmp_path: Path) -> None:
    def broken():
        raise ValueError("no such column")

    jobs = _jobs(tmp_path)
    jobs[1] = (tmp_path / "f1.png", broken)  # the child draws every other job: 1 and 3
    with pytest.raises(OutputError, match="drawing the report's figures failed"):
        save_figures(jobs)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the background drawing needs fork")
def test_figures_started_before_are_the_same_files_and_links_in_order(tmp_path: Path) -> None:
    """A report starts the figures of the run's data alone before its metrics: the rest
    are drawn after, and the links come in the jobs' order as if all were drawn at once."""
    (tmp_path / "all").mkdir()
    (tmp_path / "started").mkdir()
    at_once = save_figures(_jobs(tmp_path / "all"))
    jobs = _jobs(tmp_path / "started")
    drawing = Drawing([jobs[2], jobs[3]])  # one with data, one without
    assert save_figures(jobs, drawing) == at_once == [f"figures/f{k}.png" for k in (0, 1, 2, 4)]
    assert _digests(tmp_path / "started") == _digests(tmp_path / "all")


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the background drawing needs fork")
def test_an_abandoned_drawing_leaves_no_process(tmp_path: Path) -> None:
    drawing = Drawing(_jobs(tmp_path))
    pid = drawing._pid
    assert pid is not None
    drawing.abandon()
    with pytest.raises(ChildProcessError):  # reaped: no zombie left behind
        os.waitpid(pid, os.WNOHANG)
    assert drawing.results() == [None] * 5
