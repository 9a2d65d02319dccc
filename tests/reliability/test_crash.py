"""Node crashes in a real-time run: each node is killed with SIGKILL in turn while the train
brakes; the supervisor must notice within 1 s, restart it (the plant, brake unit and driver
from their checkpoints), mark the run degraded, keep the candump logs readable, and the
restarted estimator must be right again within 2 s. And with ``--on-node-failure abort``
the first crash ends the run cleanly."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from bench.codec import Catalogue
from bench.codec.receiver import TIMEOUT_CYCLES

from ..conftest import REPO

#: wall-clock rigs: real node processes on a real bus (pytest -m realtime)
pytestmark = pytest.mark.realtime

#: C1 (low adhesion, emergency, full load) from 140 km/h: ~46 s of braking, so that every
#: node can be killed while the train brakes and the WSP works (the last kill at 36 s).
SCENARIO = """
name = "crash"
description = "C1 from 140 km/h, for the crash test"
[train]
initial_speed_kmh = 140
load = "full"
[adhesion]
condition = "low"
[[brake]]
at_s = 0
mode = "emergency"
"""
#: (node, seconds after the brake command): the order of the issue, 6 s apart.
KILLS = [
    ("estimator", 6.0),
    ("plant", 12.0),
    ("brake_unit", 18.0),
    ("gateway", 24.0),
    ("recorder", 30.0),
    ("driver", 36.0),
]
LEAD_IN_S = 2.0


def _bench(out: Path, scenario: Path, port: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench",
            "run",
            "--scenario",
            str(scenario),
            "--out",
            str(out),
            "--transport",
            "udp_multicast",
            "--udp-port",
            str(port),
            *extra,
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.02)


def _kill(out: Path, node: str) -> dict:
    pid = int((out / "nodes" / f"{node}.ready").read_text())
    os.kill(pid, signal.SIGKILL)
    return {"node": node, "pid": pid, "monotonic": time.monotonic(), "epoch": time.time()}


@pytest.fixture(scope="module")
def crashed_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    base = tmp_path_factory.mktemp("crash")
    scenario = base / "crash.toml"
    scenario.write_text(SCENARIO)
    out = base / "run"
    # each restart is a Python start-up (~0.3 s of a core) competing with the plant for the
    # machine's two cores: a few more missed 1 ms deadlines than a quiet run is allowed
    proc = _bench(out, scenario, 20000 + 2 * (os.getpid() % 19000), "--max-overruns", "0.05")
    kills = []
    try:
        _wait_for(out / "nodes" / "driver.ready", proc)
        braking = time.monotonic() + LEAD_IN_S
        for node, at in KILLS:
            while time.monotonic() < braking + at:
                time.sleep(0.005)
            kills.append(_kill(out, node))
        stdout, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    reference = base / "lockstep"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "bench",
            "run",
            "--lockstep",
            "--scenario",
            str(scenario),
            "--out",
            str(reference),
            "--no-report",
        ],
        cwd=REPO,
        check=True,
        capture_output=True,
        timeout=120,
    )
    from bench.analysis.report import make_report

    return {
        "reference": make_report(reference)["stopping"]["stopping_distance_m"],
        "out": out,
        "code": proc.returncode,
        "stdout": stdout,
        "kills": kills,
        "manifest": json.loads((out / "manifest.json").read_text()),
        "metrics": json.loads((out / "metrics.json").read_text()),
    }


@pytest.mark.timeout(300)
def test_every_crash_detected_within_a_second_and_restarted(crashed_run: dict) -> None:
    assert crashed_run["code"] == 0, crashed_run["stdout"][-3000:]
    manifest = crashed_run["manifest"]
    assert manifest["outcome"]["reason"] == "train stopped"
    assert manifest["degraded"] is True
    events = manifest["events"]
    assert [e["node"] for e in events] == [k["node"] for k in crashed_run["kills"]]
    for event, kill in zip(events, crashed_run["kills"], strict=True):
        assert event["action"] == "restart"
        assert event["exit_code"] == -signal.SIGKILL
        assert 0.0 <= event["detected_monotonic"] - kill["monotonic"] <= 1.0, event
        if event["node"] != "recorder":  # the recorder has no heartbeat
            # a warm spare takes over: no Python start-up (2.3-2.5 s here without one)
            assert event["back_after_s"] is not None and event["back_after_s"] < 1.0, event
    assert manifest["restarts"] == {k["node"]: 1 for k in crashed_run["kills"]}
    # each failure was in events.jsonl as it happened (the live page reads it), and no
    # warm spare outlived the run or left its marker
    lines = (crashed_run["out"] / "events.jsonl").read_text().splitlines()
    published = [json.loads(line) for line in lines]
    assert [(e["node"], e["action"]) for e in published] == [
        (e["node"], e["action"]) for e in events
    ]
    assert [e["detected_epoch"] for e in published] == [e["detected_epoch"] for e in events]
    assert _processes_with(f"--standby {crashed_run['out']}") == []
    assert not list((crashed_run["out"] / "nodes").glob("*.spare"))


def _processes_with(text: str) -> list[int]:
    """Pids of the processes whose command line contains ``text``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                argv = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if text in argv:
                found.append(int(entry.name))
    return found


@pytest.mark.timeout(300)
def test_metrics_say_degraded_and_the_estimator_reconverged(crashed_run: dict) -> None:
    metrics = crashed_run["metrics"]
    assert metrics["degraded"] is True
    restart = next(e for e in metrics["faults"]["events"] if e["node"] == "estimator")
    assert restart["reconverged_after_s"] is not None, restart
    assert restart["reconverged_after_s"] <= 2.0, restart
    assert (crashed_run["out"] / "figures" / "estimator-restart-1.png").stat().st_size > 10_000
    assert "## Faults" in (crashed_run["out"] / "report.md").read_text()
    # the outages as the other nodes saw them: timeouts, and what each did about them
    faults = metrics["faults"]
    reactions = faults["reactions"]
    assert reactions["brake_unit"]["speed_invalid_events"] >= 1  # the plant was down
    # the driver was down, but its warm spare may be back on the bus before the brake
    # unit's command timeout: the unit must call the command invalid exactly when the bus
    # was silent for longer (one CI run: a 46 ms gap against the 60 ms timeout)
    gap, timeout = _command_outage(crashed_run["out"], metrics["faults"]["events"])
    invalid = reactions["brake_unit"]["command_invalid_events"]
    if gap > timeout + 0.02:  # past the timeout by more than the unit's checking period
        assert invalid >= 1, (gap, timeout)
    elif gap < timeout:
        assert invalid == 0, (gap, timeout)
    assert reactions["plant"]["pressure_hold_events"] >= 1  # the brake unit was down
    assert min(reactions["estimator"]["held_events"]) >= 1  # its inputs were down
    for node in ("brake_unit", "plant", "estimator"):
        assert faults["timeouts"][node] >= 1, faults["timeouts"]
    for node in ("Plant", "BrakeUnit", "Estimator"):  # said so in its heartbeat
        assert faults["degraded_heartbeat_s"][node] > 0.0, faults["degraded_heartbeat_s"]


def _command_outage(out: Path, events: list[dict]) -> tuple[float, float]:
    """The longest silence of BrakeCommand on the vehicle bus around the driver's kill, and
    the receivers' timeout for it (3 cycles), from the recorded log and the DBC."""
    catalogue = Catalogue.load()
    spec = catalogue["BrakeCommand"]
    killed = next(e for e in events if e["node"] == "driver")["detected_epoch"]
    stamps = [
        m.timestamp
        for m in can.LogReader(str(out / "vehicle.log"))
        if m.arbitration_id == spec.frame_id and killed - 1.0 < m.timestamp < killed + 2.0
    ]
    gap = max(b - a for a, b in itertools.pairwise(stamps))
    return gap, TIMEOUT_CYCLES * spec.cycle_time


@pytest.mark.timeout(300)
def test_resumed_nodes_carried_on_from_their_checkpoints(crashed_run: dict) -> None:
    out = crashed_run["out"]
    for node in ("plant", "brake_unit", "driver"):
        report = json.loads((out / "nodes" / f"{node}.json").read_text())
        assert report["resumed"] == {"from_checkpoint": True}, node
    # the train is one train throughout: distance never goes back, speed never jumps up
    frames = [
        (m.timestamp, m.data)
        for m in can.LogReader(str(out / "plant.log"))
        if m.arbitration_id == 0x148  # GroundTruthTrain
    ]
    from bench.codec import Catalogue

    spec = Catalogue.load()["GroundTruthTrain"]
    values = [spec.codec.unpack(bytes(d)) for _, d in frames]
    speed = [v["Speed"] for v in values]
    distance = [v["Distance"] for v in values]
    assert all(b >= a - 0.05 for a, b in itertools.pairwise(distance))
    assert all(b <= a + 0.05 for a, b in itertools.pairwise(speed))
    # and it stopped about where the same train stops without crashes (the lock-step run of
    # the scenario): six outages of 0.1-0.5 s cost the WSP some distance, not the stop. How
    # much depends on where in a slide each kill lands: measured up to 10.5 % longer on
    # these two cores (1054 m against 954 m)
    stop = crashed_run["metrics"]["stopping"]["stopping_distance_m"]
    assert abs(stop / crashed_run["reference"] - 1.0) < 0.15, (stop, crashed_run["reference"])


@pytest.mark.timeout(300)
def test_candump_logs_readable_across_the_recorder_crash(crashed_run: dict) -> None:
    out = crashed_run["out"]
    killed = next(k for k in crashed_run["kills"] if k["node"] == "recorder")["epoch"]
    for segment in ("plant", "vehicle"):
        stamps = [m.timestamp for m in can.LogReader(str(out / f"{segment}.log"))]
        before = [t for t in stamps if t <= killed]
        after = [t for t in stamps if t > killed]
        assert before and after
        assert killed - before[-1] < 0.2  # flushed every 50 ms: little lost to the kill
        assert after[0] - killed < 5.0  # the restarted recorder appends
        # time never goes back, across the restart too (the recorder puts frames that
        # reach its socket out of their kernel stamps' order back in order)
        backward = [(a, b) for a, b in itertools.pairwise(stamps) if b < a]
        assert not backward, (len(backward), backward[:5])
        part = out / f"{segment}.1.blf"
        assert part.exists()
        blf = [m.timestamp for m in can.BLFReader(str(part))]
        assert len(blf) > 1000
        assert all(b >= a for a, b in itertools.pairwise(blf))
    # frames that came later than the recorder's reorder window (written at an earlier
    # frame's stamp), as the restarted recorder counted them: for the record
    report = json.loads((out / "nodes" / "recorder.json").read_text())
    print("recorder, frames later than its reorder window:", report["host"].get("late"))


@pytest.mark.timeout(180)
def test_abort_policy_ends_the_run_on_the_first_crash(tmp_path: Path, udp_port: int) -> None:
    scenario = tmp_path / "crash.toml"
    scenario.write_text(SCENARIO)
    out = tmp_path / "run"
    proc = _bench(out, scenario, udp_port, "--on-node-failure", "abort", "--no-report")
    try:
        _wait_for(out / "nodes" / "driver.ready", proc)
        time.sleep(LEAD_IN_S + 2.0)  # a duration: the crash comes while the train brakes
        kill = _kill(out, "plant")
        stdout, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    ended = time.monotonic()
    assert proc.returncode == 1, stdout
    assert "FAILED: plant exited with code -9" in stdout
    manifest = json.loads((out / "manifest.json").read_text())
    (event,) = manifest["events"]
    assert event["node"] == "plant" and event["action"] == "abort"
    assert event["detected_monotonic"] - kill["monotonic"] <= 1.0
    assert ended - kill["monotonic"] < 15.0  # everything stopped promptly
    for ready in (out / "nodes").glob("*.ready"):
        pid = int(ready.read_text())
        assert (
            not Path(f"/proc/{pid}").exists()
            or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
        ), ready.stem
    assert not (out / "nodes" / "plant.json").exists()  # killed: it never wrote a report


@pytest.mark.timeout(120)
def test_a_killed_supervisor_takes_its_rig_with_it(tmp_path: Path, udp_port: int) -> None:
    """SIGKILL cannot be caught: the children must notice their parent is gone (and stop
    cleanly, with their reports) instead of running on forever."""
    out = tmp_path / "run"
    proc = _bench(out, Path("smoke"), udp_port, "--no-report")
    _wait_for(out / "nodes" / "driver.ready", proc)
    pids = {r.stem: int(r.read_text()) for r in (out / "nodes").glob("*.ready")}
    assert len(pids) == 6
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 15.0
    alive = dict(pids)
    while alive and time.monotonic() < deadline:
        alive = {n: p for n, p in alive.items() if _running(p)}
        time.sleep(0.1)
    assert not alive, f"still running after their supervisor died: {sorted(alive)}"
    assert len(list((out / "nodes").glob("*.json"))) == 6  # each stopped cleanly


def _running(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "zombie" not in status.lower()
