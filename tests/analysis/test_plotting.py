"""Saving a report's figures on two processes: the same files and links as one, in order."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

from bench.analysis import plotting
from bench.analysis.plotting import plt, save_figures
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
