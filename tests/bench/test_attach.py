"""The attach handshake with real processes on a real bus: ``bench run --attach`` and a
``bench agent`` per node, as the compose rig runs them (tests/docker runs the containers)."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import pytest

from bench.rig import attach
from bench.rig.processes import ChildSpec

from ..conftest import Processes, open_test_bus, wait_for_file, wait_until
from ..support.cli import bench

ATTACHED = ("gateway", "plant", "brake_unit", "estimator")


def _bus(udp_port: int) -> list[str]:
    return ["--transport", "udp_multicast", "--udp-port", str(udp_port)]


@pytest.mark.realtime
@pytest.mark.timeout(300)
def test_a_run_with_every_node_attached_through_agents(
    tmp_path: Path, udp_port: int, procs: Processes
) -> None:
    runs = tmp_path / "runs"
    agents = {
        name: procs.spawn(["-m", "bench", "agent", name, "--runs", str(runs)], f"agent-{name}")
        for name in ATTACHED
    }
    result = bench(
        "run", "--scenario", "smoke", "--no-report", *_bus(udp_port), "--out", str(runs / "s"),
        "--attach", ",".join(ATTACHED), "--max-overruns", "0.05",
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    (out,) = [p for p in runs.iterdir() if p.is_dir()]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["outcome"]["ok"] and manifest["attached"] == sorted(ATTACHED)
    for name in ("recorder", "driver", *ATTACHED):
        assert manifest["nodes"][name]["exit_code"] == 0, (name, manifest["nodes"][name])
        report = json.loads((out / "nodes" / f"{name}.json").read_text())
        assert report["buses_closed"] and report["ticks"] > 100, name
    for name, agent in agents.items():
        assert (out / "nodes" / f"{name}.claim").read_text().split()[0] == manifest["run_id"]
        wait_until(lambda a=agent: a.poll() is not None, 15, f"agent {name} to exit")
        assert agent.returncode == 0, procs.log(agent)
        assert "(the run is over)" in procs.log(agent)
    assert not (runs / attach.INVITATION).exists()


@pytest.mark.realtime
@pytest.mark.timeout(120)
def test_no_agent_means_a_start_up_failure_that_says_so(tmp_path: Path, udp_port: int) -> None:
    out = tmp_path / "runs" / "smoke"
    result = bench(
        "run", "--scenario", "smoke", "--no-report", *_bus(udp_port), "--attach", "plant",
        "--out", str(out), "--startup-timeout", "3",
    )  # fmt: skip
    assert result.returncode == 1
    assert "no agent took plant within 3 s" in result.stdout and "bench agent" in result.stdout


@pytest.mark.realtime
@pytest.mark.timeout(120)
def test_a_rig_already_on_the_bus_is_refused(
    tmp_path: Path, udp_port: int, procs: Processes, catalogue
) -> None:
    """An earlier run's node still up (its heartbeat on the bus) must not pass for one of
    this run: the supervisor refuses before it starts anything."""
    stale = procs.spawn(["-m", "plant", "--scenario", "smoke", *_bus(udp_port)], "stale-plant")
    watch = open_test_bus(_bus(udp_port), "plant", catalogue, watch=("PlantStatus",))
    try:
        deadline = time.monotonic() + 60
        while watch.recv(timeout=0.5) is None:
            assert stale.poll() is None and time.monotonic() < deadline, procs.log(stale)
    finally:
        watch.shutdown()
    out = tmp_path / "run"
    result = bench("run", "--scenario", "smoke", "--no-report", *_bus(udp_port),
                   "--out", str(out))  # fmt: skip
    assert result.returncode == 1, result.stdout[-2000:]
    assert "the bus already carries a rig: heartbeats of Plant" in result.stdout
    assert not (out / "nodes" / "recorder.ready").exists()  # nothing of this run started
    assert stale.poll() is None


def _stand_in_node() -> list[str]:
    """A process that does what the agent needs of a node, and nothing else: writes its
    ready file (the argument after --ready-file) and waits for SIGTERM."""
    code = (
        "import signal, sys, pathlib;"
        "pathlib.Path(sys.argv[sys.argv.index('--ready-file') + 1]).write_text('up');"
        "signal.signal(signal.SIGTERM, lambda *a: sys.exit(0));"
        "signal.pause()"
    )
    return [sys.executable, "-c", code]


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_an_agent_stops_its_node_when_the_supervisor_is_gone(
    tmp_path: Path, procs: Processes
) -> None:
    """A supervisor killed mid-run stops touching its invitation: within STALE_S the agent
    stops its node and exits (a node of a dead run never outlives it)."""
    runs, run_dir = tmp_path / "runs", tmp_path / "runs" / "r1"
    agent = procs.spawn(["-m", "bench", "agent", "plant", "--runs", str(runs)], "agent")
    inviter = attach.Inviter(runs, run_dir, [ChildSpec("plant", _stand_in_node(), None)])
    inviter.publish()
    wait_for_file(run_dir / "nodes" / "plant.ready", 30, agent)
    claimed_by = int((run_dir / "nodes" / "plant.claim").read_text().split()[2])
    assert claimed_by == agent.pid
    inviter._done.set()  # the keep-alive stops, as when the supervisor is SIGKILLed
    killed_at = time.monotonic()
    wait_until(lambda: agent.poll() is not None, attach.STALE_S + 10, "the agent to exit")
    assert time.monotonic() - killed_at >= attach.STALE_S - 1.0
    assert "(the supervisor is gone)" in procs.log(agent)
    assert (run_dir / "nodes" / "plant.exit").read_text().strip() == "0"


def test_a_stale_or_broken_invitation_is_no_invitation(tmp_path: Path) -> None:
    inviter = attach.Inviter(
        tmp_path, tmp_path / "r", [ChildSpec("plant", ["python", "-m", "x"], None)]
    )
    path = tmp_path / attach.INVITATION
    path.write_text(json.dumps(inviter.invitation.as_dict()))
    live = attach.read_invitation(tmp_path)
    assert live is not None and live.commands == {"plant": ["-m", "x"]}
    old = time.time() - attach.STALE_S - 1
    os.utime(path, (old, old))
    assert attach.read_invitation(tmp_path) is None
    for text in ("", "{", '{"run_id": 1}', "[]"):
        path.write_text(text)
        assert attach.read_invitation(tmp_path) is None, text


@pytest.mark.realtime
def test_bus_setup_holds_until_the_attached_run_ends(tmp_path: Path, procs: Processes) -> None:
    runs = tmp_path / "runs"
    holder = procs.spawn(
        ["-m", "bench", "bus", "setup", "--hold", "--until-run-ends", str(runs),
         "--status-file", str(tmp_path / "ready")],
        "bus",
    )  # fmt: skip
    wait_for_file(tmp_path / "ready", 30, holder)
    inviter = attach.Inviter(runs, runs / "r1", [ChildSpec("plant", _stand_in_node(), None)])
    inviter.publish()
    wait_until(lambda: "holding the bus for run" in procs.log(holder), 10, "the holder")
    assert holder.poll() is None  # the run has not ended
    inviter.release()
    wait_until(lambda: holder.poll() is not None, 15, "the bus holder to exit")
    assert holder.returncode == 0


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_a_run_that_fails_before_it_starts_sends_its_agents_home(
    tmp_path: Path, procs: Processes
) -> None:
    """A broken scenario ends ``bench run`` at once (exit 2): the agents and the bus holder
    waiting for it are told, so that no service of the rig waits for ever."""
    runs = tmp_path / "runs"
    agent = procs.spawn(["-m", "bench", "agent", "plant", "--runs", str(runs)], "agent")
    holder = procs.spawn(
        ["-m", "bench", "bus", "setup", "--hold", "--until-run-ends", str(runs)], "bus"
    )
    wait_until(lambda: "waiting for a bench run" in procs.log(agent), 30, "the agent")
    result = bench("run", "--scenario", "no-such-scenario", "--attach", "plant",
                   "--out", str(runs / "x"))  # fmt: skip
    assert result.returncode == 2 and "no-such-scenario" in result.stderr
    wait_until(lambda: agent.poll() is not None, 15, "the agent to exit")
    assert agent.returncode == 0 and "ended without it" in procs.log(agent)
    wait_until(lambda: holder.poll() is not None, 15, "the bus holder to exit")
    assert holder.returncode == 0
    assert not (runs / attach.INVITATION).exists()


@pytest.mark.timeout(60)
def test_an_agent_for_a_node_the_run_does_not_attach_says_so(
    tmp_path: Path, procs: Processes
) -> None:
    """An agent the run does not invite (a run that attaches only the plant) says so once
    and keeps waiting, never joining it."""
    runs, run_dir = tmp_path / "runs", tmp_path / "runs" / "r1"
    inviter = attach.Inviter(runs, run_dir, [ChildSpec("plant", _stand_in_node(), None)])
    inviter.publish()
    try:
        agent = procs.spawn(["-m", "bench", "agent", "estimator", "--runs", str(runs)], "agent")
        said = f"run {inviter.invitation.run_id} attaches plant, not estimator; waiting"
        wait_until(lambda: said in procs.log(agent), 30, "the agent to say it was passed over")
        assert agent.poll() is None
        assert not (run_dir / "nodes" / "estimator.claim").exists()
        assert procs.log(agent).count("attaches plant, not estimator") == 1
    finally:
        inviter._done.set()
