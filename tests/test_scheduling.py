"""How a node is scheduled: ``--rt-priority auto / off / N`` in a real node process, with
and without the privilege of SCHED_FIFO, and the deadline verdict of a run."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench.rig.supervisor import deadline_verdict
from bench.runtime.clock import (
    AUTO_PRIORITY,
    RT_PRIORITY_ENV,
    auto_priority,
    parse_rt_priority,
)

from .conftest import REPO
from .support.cli import bench
from .support.flood import fifo_allowed

#: as root, a child without CAP_SYS_NICE (util-linux's setpriv, part of every Debian)
WITHOUT_SYS_NICE = ("setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice")


def test_rt_priority_words_and_numbers() -> None:
    assert parse_rt_priority("auto") == "auto"
    assert parse_rt_priority(" OFF ") == "off"
    assert parse_rt_priority("42") == 42
    for bad in ("0", "100", "-3", "high", "", "1.5"):
        with pytest.raises(ValueError, match="priority"):
            parse_rt_priority(bad)


def test_auto_priorities_are_rate_monotonic() -> None:
    gateway, plant, brake_unit, estimator = (
        auto_priority(0.002, timed_events=True),
        auto_priority(0.001),
        auto_priority(0.002),
        auto_priority(0.005),
    )
    assert gateway > plant > brake_unit > estimator == AUTO_PRIORITY == auto_priority(0.01)
    assert AUTO_PRIORITY >= 1 and gateway <= 99
    assert auto_priority(0.01, keeps_deadlines=False) is None  # the recorder


def test_the_default_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(RT_PRIORITY_ENV, raising=False)
    assert parse_rt_priority(None) == "auto"
    monkeypatch.setenv(RT_PRIORITY_ENV, "off")
    assert parse_rt_priority(None) == "off"
    assert parse_rt_priority("30") == 30  # the option given wins
    monkeypatch.setenv(RT_PRIORITY_ENV, "soon")
    with pytest.raises(ValueError, match=r"\$BENCH_RT_PRIORITY='soon'"):
        parse_rt_priority(None)


def _driver(
    tmp_path: Path,
    port: int,
    *extra: str,
    prefix: tuple[str, ...] = (),
    env_priority: str | None = None,
):
    """A real driver process for half a second (it needs no other node), its command
    line after ``prefix``, with ``$BENCH_RT_PRIORITY`` set to ``env_priority`` (or unset)."""
    report = tmp_path / f"driver-{len(extra)}-{len(prefix)}-{env_priority}.json"
    env = {k: v for k, v in os.environ.items() if k != RT_PRIORITY_ENV}
    if env_priority is not None:
        env[RT_PRIORITY_ENV] = env_priority
    result = subprocess.run(
        [
            *prefix,
            sys.executable,
            "-m",
            "bench.driver",
            "--scenario",
            "smoke",
            "--transport",
            "udp_multicast",
            "--udp-port",
            str(port),
            "--duration",
            "0.5",
            "--report",
            str(report),
            *extra,
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    return result, (json.loads(report.read_text()) if report.exists() else None)


@pytest.mark.realtime
def test_auto_takes_sched_fifo_where_permitted(tmp_path: Path, udp_port: int) -> None:
    result, report = _driver(tmp_path, udp_port)
    assert result.returncode == 0, result.stderr
    if fifo_allowed():
        assert report["rt_policy"] == f"SCHED_FIFO {AUTO_PRIORITY}"
    else:
        assert report["rt_policy"].startswith("SCHED_OTHER (SCHED_FIFO not permitted")
    assert report["cpu_s"] > 0.0
    result, report = _driver(tmp_path, udp_port, "--rt-priority", "off")
    assert result.returncode == 0, result.stderr
    assert report["rt_policy"] == "SCHED_OTHER (--rt-priority off)"
    result, report = _driver(tmp_path, udp_port, env_priority="off")
    assert result.returncode == 0, result.stderr
    assert report["rt_policy"] == "SCHED_OTHER (--rt-priority off)"


@pytest.mark.realtime
def test_a_bad_default_in_the_environment_is_a_clear_error(tmp_path: Path, udp_port: int) -> None:
    result, report = _driver(tmp_path, udp_port, env_priority="urgent")
    assert result.returncode == 2 and report is None
    assert "BENCH_RT_PRIORITY" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.realtime
def test_without_the_privilege_auto_falls_back_and_a_number_is_a_clear_error(
    tmp_path: Path, udp_port: int
) -> None:
    """As root the node runs without CAP_SYS_NICE (on a machine where this session is not
    root and has no such capability, it is unprivileged as it is)."""
    prefix: tuple[str, ...] = ()
    if os.geteuid() == 0:
        if shutil.which(WITHOUT_SYS_NICE[0]) is None:
            pytest.fail("running as root without util-linux's setpriv: cannot drop SYS_NICE")
        prefix = WITHOUT_SYS_NICE
    elif fifo_allowed():
        pytest.fail("not root, yet SCHED_FIFO is permitted: no unprivileged case to test")
    result, report = _driver(tmp_path, udp_port, prefix=prefix)
    assert result.returncode == 0, result.stderr
    assert report["rt_policy"].startswith("SCHED_OTHER (SCHED_FIFO not permitted"), report
    result, report = _driver(tmp_path, udp_port, "--rt-priority", "20", prefix=prefix)
    assert result.returncode == 2 and report is None
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "--rt-priority" in lines[0] and "SCHED_FIFO" in lines[0]
    assert "Traceback" not in result.stderr


def test_bad_rt_priority_is_refused_before_anything_starts(tmp_path: Path) -> None:
    result = bench("run", "--rt-priority", "urgent", "--out", str(tmp_path / "never"))
    assert result.returncode == 2 and "--rt-priority" in result.stderr, result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "never").exists()


def _report(ticks: int, overruns: int, p99: float = 0.2) -> dict:
    return {"report": {"ticks": ticks, "overruns": overruns, "lateness": {"p99_ms": p99}}}


def test_a_failed_run_names_every_node_over_the_limit() -> None:
    nodes = {
        "gateway": _report(64091, 1309, 1.5),
        "plant": _report(88000, 4752, 0.9),
        "brake_unit": _report(44000, 1320, 0.8),
        "estimator": _report(17000, 10),
        "recorder": _report(9000, 9000),  # flushes only: never judged
    }
    ok, reason = deadline_verdict(nodes, 0.02, "train stopped")
    assert not ok
    assert "by 3 nodes" in reason
    assert "gateway missed 1309 of 64091 (2.0 %, lateness p99 1.50 ms)" in reason
    assert "plant missed 4752 of 88000 (5.4 %" in reason
    assert "brake_unit missed 1320 of 44000 (3.0 %" in reason
    assert "estimator" not in reason and "recorder" not in reason
    nodes["plant"] = {"exit_code": -9}
    assert deadline_verdict(nodes, 0.02, "train stopped") == (False, "plant left no report")
    del nodes["plant"], nodes["gateway"], nodes["brake_unit"]
    assert deadline_verdict(nodes, 0.02, "train stopped") == (True, "train stopped")


def _unprivileged() -> tuple[str, ...]:
    """A command prefix under which SCHED_FIFO is refused: root without CAP_SYS_NICE (a
    process that is not root and has no such capability is refused as it is)."""
    if os.geteuid() == 0:
        if shutil.which(WITHOUT_SYS_NICE[0]) is None:
            pytest.fail("running as root without util-linux's setpriv: cannot drop SYS_NICE")
        return WITHOUT_SYS_NICE
    if fifo_allowed():
        pytest.fail("not root, yet SCHED_FIFO is permitted: no unprivileged case to test")
    return ()


@pytest.mark.realtime
@pytest.mark.timeout(300)
def test_a_run_refused_sched_fifo_falls_back_to_half_speed_and_says_so(
    tmp_path: Path, udp_port: int
) -> None:
    """Where the nodes are refused SCHED_FIFO, bench run keeps its deadlines on the normal
    scheduler at half speed (C1 on these 2 cores missed 7.6-18 % of the plant's deadlines
    at full speed) and says why, how to get real time, and records it."""
    out = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k != RT_PRIORITY_ENV}
    result = subprocess.run(
        [
            *_unprivileged(),
            sys.executable, "-m", "bench", "run", "--scenario", "smoke",
            "--transport", "udp_multicast", "--udp-port", str(udp_port),
            "--out", str(out), "--no-report",
        ],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=280,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    notes = [line for line in result.stdout.splitlines() if "SCHED_FIFO is refused" in line]
    assert len(notes) == 1, result.stdout[-3000:]
    assert "0.5 x real time" in notes[0] and "For real time:" in notes[0]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["transport"]["time_scale"] == 0.5
    assert "SCHED_FIFO is refused" in manifest["transport"]["time_scale_reason"]
    nodes = {k: v for k, v in manifest["realtime"].items() if k != "recorder"}
    assert nodes and all("SCHED_FIFO not permitted" in p for p in nodes.values()), nodes
