"""The supervisor: brings the whole rig up as separate OS processes and watches it.

Order: recorder, gateway, plant, brake unit, estimator; once every one of them has shown
its heartbeat on the bus, the driver (its first step is the scenario's time zero). While the
scenario plays it shows progress (scenario time, train speed, axles under WSP action),
polls every process and every heartbeat, and ends the run when the train has stood still for
a second, when the driver's time is up, or on Ctrl-C. Every child is then stopped (SIGTERM,
then SIGKILL), their reports are collected, and the run directory holds the logs, the
manifest and the node reports.

A node that dies or falls silent mid-run (``on_failure``): ``restart`` (default) kills what
is left of it and starts it again, the plant, the brake unit and the driver from their last
checkpoint (``--resume``), the estimator and the gateway afresh, the recorder appending to
its logs; each is an event in the manifest and the run is marked degraded. ``abort`` ends
the run there. A node that fails during start-up always ends the run (that is a set-up
problem, not a crash).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import can

from bench.codec import Catalogue, Receiver
from bench.codec.catalogue import SEGMENTS
from bench.codec.secoc import write_key
from bench.errors import UsageError
from bench.gateway.flags import impairment_cli_args
from bench.gateway.impairment import ImpairmentModel
from bench.manifest import base_manifest
from bench.runtime.process import write_json
from bench.scenario import GatewaySetup, Scenario
from bench.transport import Transport

SENSOR_WINDOW_S = 0.010
PR_SET_PDEATHSIG = 1  # linux/prctl.h
#: Nodes whose heartbeat must be seen before the scenario starts, and their processes.
MONITORED = ("Plant", "BrakeUnit", "Estimator", "Gateway", "Driver")
STATUS_OF = {node: f"{node}Status" for node in MONITORED}
#: Processes that send or receive BrakeCommand, the secured message.
SECURED_NODES = ("driver", "brake_unit", "estimator")


@dataclass
class ChildSpec:
    name: str
    argv: list[str]
    heartbeat: str | None  # DBC node whose Status shows it is up (None: a ready file)
    restart_args: list[str] = field(default_factory=list)  # added when restarted


@dataclass
class Child:
    spec: ChildSpec
    proc: subprocess.Popen
    log: Path
    ready: Path
    report: Path
    started: float


@dataclass
class RunResult:
    ok: bool
    reason: str
    run_dir: Path
    exit_code: int
    nodes: dict[str, dict] = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)

    @property
    def degraded(self) -> bool:
        return bool(self.events)


FAILURE_POLICIES = ("restart", "abort")
#: Nodes whose state is checkpointed and resumed after a crash.
RESUMABLE = ("plant", "brake_unit", "driver")


@dataclass
class Progress:
    """What the supervisor knows of the scenario, for the progress line and the manifest."""

    scenario_time: float = 0.0
    speed: float = math.nan
    initial_speed: float = math.nan
    wsp_axles: int = 0
    mode: int = 0
    stopped_since: float | None = None


def loop_delay(catalogue: Catalogue, setup: GatewaySetup) -> float:
    """Speed path + pressure path latency of the rig (what the WSP and the estimator face)."""
    model = ImpairmentModel(catalogue, setup)
    speed = model.impairment("AxleSpeed1").latency_s
    pressure = model.impairment("BrakeCylinderPressure1").latency_s
    return speed + pressure


class Supervisor:
    def __init__(
        self,
        scenario: Scenario,
        scenario_ref: str,
        transport: Transport,
        gateway: GatewaySetup,
        run_dir: Path,
        catalogue: Catalogue,
        *,
        heartbeat_timeout: float = 1.0,
        startup_timeout: float = 60.0,
        max_overrun_fraction: float = 0.02,
        show: Callable[[str], None] | None = None,
        attach: frozenset[str] = frozenset(),
        time_scale: float = 1.0,
        secoc: bool = False,
        on_failure: str = "restart",
        max_restarts: int = 3,
    ) -> None:
        """``attach``: nodes started by someone else (docker compose): waited for by their
        heartbeat, never started or stopped here. ``secoc``: authenticate BrakeCommand with
        a key made for this run (``secoc.key`` in the run directory)."""
        unknown = attach - {"gateway", "plant", "brake_unit", "estimator"}
        if unknown:
            raise UsageError(
                "--attach",
                f"{', '.join(sorted(unknown))}: no node to attach "
                "(gateway, plant, brake_unit, estimator)",
            )
        if on_failure not in FAILURE_POLICIES:
            raise UsageError(
                "--on-node-failure", f"{on_failure!r} is not one of {', '.join(FAILURE_POLICIES)}"
            )
        self.on_failure = on_failure
        self.max_restarts = max_restarts
        self.events: list[dict] = []
        self.restarts: dict[str, int] = {}
        self._awaiting: dict[str, tuple[float, dict]] = {}  # heartbeat node -> (deadline, event)
        self.attach = attach
        self.time_scale = time_scale
        self.secoc_key = run_dir / "secoc.key" if secoc else None
        self.scenario = scenario
        self.scenario_ref = scenario_ref
        self.transport = transport
        self.gateway = gateway
        self.run_dir = run_dir
        self.catalogue = catalogue
        self.heartbeat_timeout = heartbeat_timeout
        self.startup_timeout = startup_timeout
        self.max_overrun_fraction = max_overrun_fraction
        self.show = show or (lambda line: print(line, flush=True))
        self.children: dict[str, Child] = {}
        self.last_seen: dict[str, float] = {}
        self.progress = Progress(initial_speed=scenario.train.initial_speed_kmh / 3.6)
        self._stop_reason = ""
        self._interrupted = False

    # -- commands -------------------------------------------------------------------------

    def child_specs(self) -> list[ChildSpec]:
        py = [sys.executable, "-m"]
        bus = self.transport.cli_args()
        ref = self.scenario_ref
        delay = loop_delay(self.catalogue, self.gateway) + SENSOR_WINDOW_S
        est = self.scenario.estimator
        pressure_delay = f"{delay:.3f}" if est.pressure_delay == "bench" else est.pressure_delay
        estimator = [
            *py,
            "estimator_node",
            "--method",
            est.method,
            "--vehicle",
            self.scenario.vehicle,
            "--pressure-delay",
            pressure_delay,
        ]
        if est.wheel_radius_m is not None:
            estimator += ["--wheel-radius", f"{est.wheel_radius_m}"]
        unit = [
            *py,
            "brake_unit_emulator",
            "--vehicle",
            self.scenario.vehicle,
            "--wsp-loop-delay",
            f"{delay:.3f}",
        ]
        if not self.scenario.wsp:
            unit.append("--no-wsp")
        specs = [
            ChildSpec(
                "recorder",
                [*py, "bench.recorder", "--out", str(self.run_dir)],
                None,
                ["--append"],
            ),
            ChildSpec(
                "gateway",
                [
                    *py,
                    "bench.gateway",
                    "--scenario",
                    ref,
                    "--seed",
                    str(self.scenario.seed),
                    *impairment_cli_args(self.gateway),
                ],
                "Gateway",
            ),
            ChildSpec("plant", [*py, "plant", "--scenario", ref], "Plant"),
            ChildSpec("brake_unit", unit, "BrakeUnit"),
            ChildSpec("estimator", estimator, "Estimator"),
            ChildSpec("driver", [*py, "bench.driver", "--scenario", ref], "Driver"),
        ]
        for spec in specs:
            spec.argv += [*bus, "--time-scale", f"{self.time_scale:g}"]
            if self.secoc_key is not None and spec.name in SECURED_NODES:
                spec.argv += ["--secoc-key", str(self.secoc_key)]
            if spec.name in RESUMABLE:
                checkpoint = self.run_dir / "nodes" / f"{spec.name}.ckpt"
                spec.argv += ["--checkpoint", str(checkpoint)]
                spec.restart_args = ["--resume"]
        return specs

    # -- lifecycle ------------------------------------------------------------------------

    def run(self) -> RunResult:
        previous = signal.signal(signal.SIGINT, self._on_signal)
        previous_term = signal.signal(signal.SIGTERM, self._on_signal)
        buses: dict[str, can.BusABC] = {}
        ok, reason = False, ""
        try:
            # the buses first: if one cannot be opened, nothing is written and nothing started
            for segment in SEGMENTS:
                buses[segment] = self.transport.open(segment)
            self.run_dir.mkdir(parents=True, exist_ok=True)
            (self.run_dir / "nodes").mkdir(exist_ok=True)
            if self.secoc_key is not None:
                write_key(self.secoc_key)
            started = datetime.now(UTC)
            manifest = self._manifest(started)
            write_json(self.run_dir / "manifest.json", manifest)
            ok, reason = self._run(buses)
        finally:
            for bus in buses.values():
                with contextlib.suppress(Exception):
                    bus.shutdown()
            self._stop_all()
            signal.signal(signal.SIGINT, previous)
            signal.signal(signal.SIGTERM, previous_term)
        nodes = self._collect_reports()
        if ok:
            ok, reason = self._check_deadlines(nodes)
        exit_code = 0 if ok else (130 if self._interrupted else 1)
        manifest.update(
            {
                "finished": datetime.now(UTC).isoformat(),
                "outcome": {"ok": ok, "reason": reason, "interrupted": self._interrupted},
                "on_node_failure": self.on_failure,
                "degraded": bool(self.events),
                "events": self.events,
                "restarts": self.restarts,
                "nodes": {
                    name: {"exit_code": info.get("exit_code")} for name, info in nodes.items()
                },
                "progress": asdict(self.progress),
            }
        )
        write_json(self.run_dir / "manifest.json", manifest)
        return RunResult(ok, reason, self.run_dir, exit_code, nodes, self.events)

    def _now(self) -> float:
        """The nodes' clock (monotonic x time scale): what scenario times are measured on."""
        return time.monotonic() * self.time_scale

    def _on_signal(self, signum: int, _frame: object) -> None:
        self._interrupted = True
        self._stop_reason = f"interrupted ({signal.Signals(signum).name})"

    def _start(self, spec: ChildSpec, restart: bool = False) -> Child:
        nodes = self.run_dir / "nodes"
        log = nodes / f"{spec.name}.out"
        ready = nodes / f"{spec.name}.ready"
        report = nodes / f"{spec.name}.json"
        handle = open(log, "a" if restart else "w")  # noqa: SIM115 - the child's from here on
        if restart:
            handle.write(f"--- restarted by the supervisor ({datetime.now(UTC).isoformat()})\n")
            handle.flush()
        extra = spec.restart_args if restart else []
        proc = subprocess.Popen(
            [*spec.argv, *extra, "--report", str(report), "--ready-file", str(ready)],
            preexec_fn=_die_with_parent,
            stdout=handle,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        handle.close()
        child = Child(spec, proc, log, ready, report, time.monotonic())
        self.children[spec.name] = child
        return child

    def _run(self, buses: dict[str, can.BusABC]) -> tuple[bool, str]:
        receiver = Receiver(
            self.catalogue,
            [
                *STATUS_OF.values(),
                "GroundTruthTrain",
                *[f"BrakeCylinderPressure{i}" for i in range(1, 5)],
                "BrakeCommand",
            ],
        )
        specs = self.child_specs()
        driver = specs.pop()
        for spec in specs:
            if spec.name not in self.attach:
                self._start(spec)
        # wait for the recorder's ready file and every heartbeat
        deadline = time.monotonic() + self.startup_timeout
        waiting = {s.heartbeat for s in specs if s.heartbeat}
        while waiting or not self.children["recorder"].ready.exists():
            if self._stop_reason:
                return False, self._stop_reason
            failed = self._dead_child()
            if failed:
                return False, failed
            if time.monotonic() > deadline:
                missing = ", ".join(sorted(waiting)) or "the recorder"
                return False, f"no heartbeat from {missing} within {self.startup_timeout:.0f} s"
            self._pump(buses, receiver)
            waiting -= set(self.last_seen)
        self.show(f"all nodes up on {self.transport.name}; starting scenario {self.scenario.name}")
        self._start(driver)
        start = self._now()
        limit = start + self.scenario.lead_in_s + self.scenario.max_duration_s + 30.0
        last_line = 0.0
        while True:
            if self._stop_reason:
                return False, self._stop_reason
            failed = self._supervise()
            if failed:
                return False, failed
            self._pump(buses, receiver)
            now = self._now()
            self.progress.scenario_time = now - start - self.scenario.lead_in_s
            stopped = self.progress.stopped_since
            if stopped is not None and now - stopped > 1.0:
                return True, "train stopped"
            if self.children["driver"].proc.poll() == 0 or now > limit:
                return True, "scenario time limit"
            if now - last_line > self.time_scale:
                self.show(self._progress_line())
                last_line = now

    def _pump(self, buses: dict[str, can.BusABC], receiver: Receiver) -> None:
        """Read what is on both segments for ~50 ms; heartbeats and progress."""
        end = time.monotonic() + 0.05
        statuses = {v: k for k, v in STATUS_OF.items()}
        progress = self.progress
        while time.monotonic() < end:
            got = False
            for bus in buses.values():
                try:
                    msg = bus.recv(0.005)
                except can.CanError:  # a datagram that is no CAN frame: not ours to read
                    continue
                if msg is None:
                    continue
                got = True
                now = self._now()
                frame = receiver.decode(msg.arbitration_id, bytes(msg.data), now)
                if frame is None:
                    continue
                node = statuses.get(frame.name)
                if node is not None:
                    self.last_seen[node] = now
                elif frame.name == "GroundTruthTrain":
                    progress.speed = frame.signals["Speed"]
                    braking = progress.mode != 0
                    if braking and progress.speed < 0.01:
                        progress.stopped_since = progress.stopped_since or now
                    else:
                        progress.stopped_since = None
                elif frame.name == "BrakeCommand":
                    progress.mode = int(frame.signals["Mode"])
            if not got:
                time.sleep(0.002)
        progress.wsp_axles = sum(
            1
            for i in range(1, 5)
            if (f := receiver.latest(f"BrakeCylinderPressure{i}")) and f.signals["WspActive"]
        )

    def _progress_line(self) -> str:
        p = self.progress
        v = p.speed * 3.6 if math.isfinite(p.speed) else float("nan")
        done = 1.0 - p.speed / p.initial_speed if math.isfinite(p.speed) else 0.0
        bar = "#" * int(20 * max(0.0, min(1.0, done)))
        mode = {0: "release", 1: "service", 2: "emergency"}.get(p.mode, "?")
        return (
            f"[{bar:<20}] t={p.scenario_time:6.1f} s  v={v:6.1f} km/h  {mode:<9} "
            f"WSP active on {p.wsp_axles}/4 axles"
        )

    def _dead_children(self) -> list[tuple[Child, int, str]]:
        """Children that exited (a driver done with its scenario excepted): (child, exit
        code, what to say)."""
        dead = []
        for name, child in self.children.items():
            code = child.proc.poll()
            if code is not None and not (name == "driver" and code == 0):
                dead.append((child, code, f"{name} exited with code {code}: {_tail(child.log)}"))
        return dead

    def _dead_child(self) -> str:
        dead = self._dead_children()
        return dead[0][2] if dead else ""

    # -- failures mid-run -----------------------------------------------------------------

    def _supervise(self) -> str:
        """Handle dead and silent nodes by the failure policy; a reason to end the run, or
        "" to carry on."""
        for child, code, what in self._dead_children():
            if not self._recover(child, what, code):
                return what
        now = self._now()
        for node, seen in list(self.last_seen.items()):
            if now - seen <= self.heartbeat_timeout:
                continue
            what = f"no heartbeat from {node} for {now - seen:.1f} s"
            child = next((c for c in self.children.values() if c.spec.heartbeat == node), None)
            if child is None or not self._recover(child, what, None):
                return what
        monotonic = time.monotonic()
        for node, (deadline, event) in list(self._awaiting.items()):
            if node in self.last_seen:
                event["back_after_s"] = round(monotonic - event["detected_monotonic"], 3)
                del self._awaiting[node]
                self.show(f"{event['node']} is back after {event['back_after_s']:.1f} s")
            elif monotonic > deadline:
                return f"{event['node']} did not come back within {self.startup_timeout:.0f} s"
        return ""

    def _recover(self, child: Child, what: str, code: int | None) -> bool:
        """Record the failure; restart the node if the policy allows (True) or not."""
        name = child.spec.name
        monotonic = time.monotonic()
        heartbeat = child.spec.heartbeat
        seen = self.last_seen.get(heartbeat) if heartbeat else None
        event = {
            "node": name,
            "what": what,
            "exit_code": code,
            "scenario_time_s": round(self.progress.scenario_time, 3),
            "detected_monotonic": monotonic,
            "detected_epoch": time.time(),  # the recorder's clock, for the analysis
            "last_heartbeat_age_s": None if seen is None else round(self._now() - seen, 3),
            "action": "abort",
        }
        self.events.append(event)
        count = self.restarts.get(name, 0)
        if self.on_failure != "restart" or name in self.attach or count >= self.max_restarts:
            if count >= self.max_restarts:
                event["why_not_restarted"] = f"restarted {count} times already"
            return False
        if child.proc.poll() is None:  # silent but alive: hung, so it goes
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.proc.pid, signal.SIGKILL)
            child.proc.wait(timeout=5)
        self.restarts[name] = count + 1
        event["action"] = "restart"
        self.show(f"{what.split(':')[0]}; restarting it (policy restart)")
        self._start(child.spec, restart=True)
        if heartbeat:
            self.last_seen.pop(heartbeat, None)
            self._awaiting[heartbeat] = (monotonic + self.startup_timeout, event)
        return True

    def _stop_all(self) -> None:
        """SIGTERM every child (driver first, recorder last), then SIGKILL what is left."""
        order = ["driver", "estimator", "brake_unit", "plant", "gateway", "recorder"]
        for name in order:
            child = self.children.get(name)
            if child is not None and child.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + 10.0
        for name in order:
            child = self.children.get(name)
            if child is None:
                continue
            try:
                child.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.proc.pid, signal.SIGKILL)
                child.proc.wait(timeout=5)

    def _collect_reports(self) -> dict[str, dict]:
        nodes: dict[str, dict] = {}
        for name, child in self.children.items():
            info: dict = {"exit_code": child.proc.returncode}
            if child.report.exists():
                with contextlib.suppress(ValueError):
                    info["report"] = json.loads(child.report.read_text())
            nodes[name] = info
        return nodes

    def _check_deadlines(self, nodes: dict[str, dict]) -> tuple[bool, str]:
        for name, info in nodes.items():
            report = info.get("report")
            if not report:
                return False, f"{name} left no report"
            if name == "recorder":
                continue  # it ticks only to flush; its lateness is not a deadline

            ticks = max(1, int(report.get("ticks", 1)))
            overruns = int(report.get("overruns", 0))
            if overruns / ticks > self.max_overrun_fraction:
                return False, (
                    f"{name} missed {overruns} of {ticks} deadlines "
                    f"(more than {100 * self.max_overrun_fraction:g} %)"
                )
        return True, "train stopped" if self.progress.stopped_since else "completed"

    def _manifest(self, started: datetime) -> dict:
        manifest = base_manifest(
            self.scenario,
            self.scenario_ref,
            self.gateway,
            loop_delay(self.catalogue, self.gateway),
            {
                "name": self.transport.name,
                "reason": self.transport.reason,
                "segments": {s: self.transport.segments[s].describe() for s in SEGMENTS},
                "time_scale": self.time_scale,
            },
            started,
        )
        manifest["children"] = [c.argv for c in self.child_specs()]
        manifest["attached"] = sorted(self.attach)
        manifest["secoc"] = self.secoc_key is not None
        return manifest


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the supervisor dies, however it dies (a
    SIGKILLed supervisor must not leave a rig running forever). Linux only; elsewhere the
    children rely on the supervisor's clean shutdown."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text().strip().splitlines()
    except OSError:
        return "(no log)"
    return " | ".join(text[-lines:]) if text else "(empty log)"
