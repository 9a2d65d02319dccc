"""A real-time run: the rig plan as separate OS processes on the bus, watched to the end.

Order: every node of the plan but the one that starts the scenario (recorder, gateway,
plant, brake unit, estimator); once each of them has shown its heartbeat on the bus (the
recorder: its ready file), the driver, whose first step is the scenario's time zero. While
the scenario plays it shows progress, polls every process and every heartbeat (the failure
policy decides what a dead or silent node means) and ends the run when the run monitor says
it is over, or on Ctrl-C. Every child is then stopped (SIGTERM, then SIGKILL), their reports
are collected, and the run directory holds the logs, the manifest and the node reports. A
node that fails during start-up always ends the run (that is a set-up problem, not a crash).
"""

from __future__ import annotations

import contextlib
import signal
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import can

from bench.codec import Catalogue
from bench.codec.secoc import write_key
from bench.errors import UsageError
from bench.manifest import base_manifest
from bench.rig import attach as attaching
from bench.rig.monitor import RunMonitor
from bench.rig.plan import RigPlan
from bench.rig.planfile import write_plan
from bench.rig.policy import EVENTS_FILE, FailurePolicy
from bench.rig.processes import ProcessGroup, child_specs, node_file, read_report
from bench.runtime.report import write_json
from bench.transport import Transport
from bench.transport.reader import Reader, frame_reader
from bench.transport.udp_loopback import UNDECODABLE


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


def deadline_verdict(
    nodes: dict[str, dict],
    max_fraction: float,
    reason: str,
    remedy: Callable[[], str] | None = None,
) -> tuple[bool, str]:
    """Every node left a report and none missed more than ``max_fraction`` of its
    deadlines; a failure names every node over the limit with its figures, and when they
    ran on the normal scheduler because SCHED_FIFO was refused, says so and what gives
    them SCHED_FIFO on this host (``remedy()``, default: this machine's, see
    :func:`bench.machine.realtime_remedy`)."""
    missing = [name for name, info in nodes.items() if not info.get("report")]
    if missing:
        return False, f"{', '.join(missing)} left no report"
    over, refused = [], []
    for name, info in nodes.items():
        if name == "recorder":
            continue  # it ticks only to flush; its lateness is not a deadline
        report = info["report"]
        ticks = max(1, int(report.get("ticks", 1)))
        overruns = int(report.get("overruns", 0))
        if overruns / ticks > max_fraction:
            lateness = (report.get("lateness") or {}).get("p99_ms")
            late = "" if lateness is None else f", lateness p99 {lateness:.2f} ms"
            over.append(
                f"{name} missed {overruns} of {ticks} ({100 * overruns / ticks:.1f} %{late})"
            )
            if "not permitted" in str(report.get("rt_policy", "")):
                refused.append(name)
    if not over:
        return True, reason
    line = (
        f"deadlines missed (more than {100 * max_fraction:g} %) by {len(over)} "
        f"node{'s' if len(over) > 1 else ''}: " + "; ".join(over)
    )
    if refused:
        what = remedy() if remedy is not None else _this_machines_remedy()
        line += (
            f"; {', '.join(refused)} ran on the normal scheduler because SCHED_FIFO was "
            f"refused: {what or 'give the nodes SCHED_FIFO (root or CAP_SYS_NICE)'}"
        )
    return False, line


def _this_machines_remedy() -> str:
    from bench.machine import realtime_remedy, scheduling

    return realtime_remedy(scheduling())


#: frames read from one bus before the pump looks at the other and at the clock
PUMP_BATCH = 256
#: how long the bus is listened to for a rig that is already running (heartbeats are 100 ms)
QUIET_CHECK_S = 0.35


class Supervisor:
    def __init__(
        self,
        plan: RigPlan,
        transport: Transport,
        run_dir: Path,
        catalogue: Catalogue,
        *,
        heartbeat_timeout: float = 1.0,
        startup_timeout: float = 60.0,
        max_overrun_fraction: float = 0.02,
        show: Callable[[str], None] | None = None,
        attach: frozenset[str] = frozenset(),
        time_scale: float = 1.0,
        time_scale_reason: str = "",
        on_failure: str = "restart",
        max_restarts: int = 3,
        rt_priority: str = "auto",
        attach_dir: Path | None = None,
    ) -> None:
        """``attach``: nodes started by someone else (docker compose), each through its
        agent (``bench agent NODE``), which takes this run's command for it from the
        invitation published in ``attach_dir`` (default: the run directory's parent); they are
        never restarted here. With the plan's ``secoc`` BrakeCommand is authenticated with a
        key made for this run (``secoc.key`` in the run directory)."""
        attachable = [n.name for n in plan.nodes if n.attachable]
        unknown = attach - set(attachable)
        if unknown:
            raise UsageError(
                "--attach",
                f"{', '.join(sorted(unknown))}: no node to attach ({', '.join(attachable)})",
            )
        self.plan = plan
        self.transport = transport
        self.run_dir = run_dir
        self.catalogue = catalogue
        self.attach = attach
        self.time_scale = time_scale
        self.time_scale_reason = time_scale_reason
        self.startup_timeout = startup_timeout
        self.max_overrun_fraction = max_overrun_fraction
        self.show = show or (lambda line: print(line, flush=True))
        self.secoc_key = run_dir / "secoc.key" if plan.secoc else None
        self.specs = child_specs(
            plan,
            run_dir,
            transport.cli_args(),
            time_scale=time_scale,
            secoc_key=self.secoc_key,
            rt_priority=rt_priority,
        )
        self.group = ProcessGroup(run_dir)
        self.run_id = uuid.uuid4().hex
        self.invitation = (
            attaching.Inviter(
                attach_dir or run_dir.parent,
                run_dir,
                [s for s in self.specs if s.name in attach],
                run_id=self.run_id,
            )
            if attach
            else None
        )
        self.monitor = RunMonitor(catalogue, plan.scenario, plan.vehicle.axles)
        self.policy = FailurePolicy(
            on_failure,
            self.group,
            self.monitor,
            self._now,
            heartbeat_timeout_s=heartbeat_timeout,
            comeback_timeout_s=startup_timeout,
            attached=attach,
            max_restarts=max_restarts,
            show=self.show,
            events_file=run_dir / EVENTS_FILE,
        )
        self._scenario_node = next(n.name for n in plan.nodes if n.starts_scenario)
        self._stop_reason = ""
        self._interrupted = False

    def run(self) -> RunResult:
        previous = signal.signal(signal.SIGINT, self._on_signal)
        previous_term = signal.signal(signal.SIGTERM, self._on_signal)
        buses: dict[str, can.BusABC] = {}
        ok, reason = False, ""
        try:
            # the buses first: if one cannot be opened, nothing is written and nothing started
            for segment in self.catalogue.segments:
                buses[segment] = self.transport.open(segment)
            self.group.nodes_dir.mkdir(parents=True, exist_ok=True)
            if self.secoc_key is not None:
                write_key(self.secoc_key)
            write_plan(self.plan, self.run_dir)  # what every node process builds from
            manifest = self._manifest(datetime.now(UTC))
            write_json(self.run_dir / "manifest.json", manifest)
            ok, reason = self._run(buses)
        finally:
            for bus in buses.values():
                with contextlib.suppress(Exception):
                    bus.shutdown()
            if self.invitation is not None:
                self.invitation.stop()
            self.group.stop_all()
            signal.signal(signal.SIGINT, previous)
            signal.signal(signal.SIGTERM, previous_term)
        nodes = self.group.reports()
        if self.invitation is not None:
            for name in self.invitation.names:
                nodes[name] = {"exit_code": self.invitation.exit_code(name)}
                report = read_report(node_file(self.run_dir, name, "json"))
                if report is not None:
                    nodes[name]["report"] = report
        if ok:
            ok, reason = deadline_verdict(nodes, self.max_overrun_fraction, reason)
        exit_code = 0 if ok else (130 if self._interrupted else 1)
        manifest.update(
            {
                "finished": datetime.now(UTC).isoformat(),
                "outcome": {"ok": ok, "reason": reason, "interrupted": self._interrupted},
                "on_node_failure": self.policy.policy,
                "degraded": bool(self.policy.events),
                "events": self.policy.events,
                "restarts": self.policy.restarts,
                "nodes": {
                    name: {"exit_code": info.get("exit_code")} for name, info in nodes.items()
                },
                # what each node's scheduling request was granted (bench run --rt-priority)
                "realtime": {
                    name: (info.get("report") or {}).get("rt_policy")
                    for name, info in nodes.items()
                },
                "progress": asdict(self.monitor.progress),
            }
        )
        write_json(self.run_dir / "manifest.json", manifest)
        return RunResult(ok, reason, self.run_dir, exit_code, nodes, self.policy.events)

    def release(self) -> None:
        """Everything of the run is written: attached nodes' agents may exit now."""
        if self.invitation is not None:
            self.invitation.release()

    def _now(self) -> float:
        """The nodes' clock (monotonic x time scale): what scenario times are measured on."""
        return time.monotonic() * self.time_scale

    def _on_signal(self, signum: int, _frame: object) -> None:
        self._interrupted = True
        self._stop_reason = f"interrupted ({signal.Signals(signum).name})"

    def _run(self, buses: dict[str, can.BusABC]) -> tuple[bool, str]:
        readers = [frame_reader(bus) for bus in buses.values()]
        # a rig already on the bus (an earlier run's nodes still up) must not pass for this one
        end = time.monotonic() + QUIET_CHECK_S
        while time.monotonic() < end:
            self._pump(readers)
        if self.monitor.last_seen:
            seen = ", ".join(sorted(self.monitor.last_seen))
            return False, (
                f"the bus already carries a rig: heartbeats of {seen} "
                "before this run started any node (an earlier run's nodes still up? stop them, "
                "e.g. docker compose down)"
            )
        first = [s for s in self.specs if s.name != self._scenario_node]
        for spec in first:
            if spec.name not in self.attach:
                self.group.start(spec)
        if self.invitation is not None:
            self.invitation.publish()
            self.show(
                f"run {self.run_id}: waiting for the agents of {', '.join(sorted(self.attach))} "
                f"({self.invitation.path})"
            )
        # wait for every heartbeat and the ready file of nodes without one; an attached node
        # also for its ready file in this run's directory (no node of another run has one)
        deadline = time.monotonic() + self.startup_timeout
        waiting = {s.heartbeat for s in first if s.heartbeat}
        files = [s.name for s in first if not s.heartbeat and s.name not in self.attach]
        attached = sorted(self.attach)
        while (
            waiting
            or not all(self.group.ready(name) for name in files)
            or not all(self.invitation.ready(name) for name in attached)
        ):
            if self._stop_reason:
                return False, self._stop_reason
            dead = self.group.dead()
            if dead:
                return False, dead[0][2]
            if time.monotonic() > deadline:
                return False, self._startup_failure(waiting, files)
            self._pump(readers)
            waiting -= set(self.monitor.last_seen)
        scenario_spec = next(s for s in self.specs if s.name == self._scenario_node)
        # the spares start while the scenario has not: their start-up costs no deadline
        self.policy.prepare_spares(self.specs)
        while not all(self.group.spare_ready(name) for name in self.group.spares):
            if self._stop_reason:
                return False, self._stop_reason
            if time.monotonic() > deadline:
                slow = sorted(n for n in self.group.spares if not self.group.spare_ready(n))
                self.show(f"no warm spare of {', '.join(slow)} yet: a restart starts afresh")
                break
            self._pump(readers)
        self.show(
            f"all nodes up on {self.transport.name}; starting scenario {self.plan.scenario.name}"
        )
        self.group.start(scenario_spec)
        self.monitor.start(self._now())
        finished_ok = frozenset({self._scenario_node})  # it exits 0 when its scenario ends
        last_line = 0.0
        while True:
            if self._stop_reason:
                return False, self._stop_reason
            failed = self.policy.check(finished_ok)
            if failed:
                return False, failed
            self._pump(readers)
            now = self._now()
            verdict = self.monitor.verdict(now)
            if verdict is not None:
                return verdict.ok, verdict.reason
            if self.group.exited_ok(self._scenario_node):
                return True, "scenario time limit"
            if now - last_line > self.time_scale:
                self.show(self.monitor.progress_line())
                last_line = now

    def _startup_failure(self, waiting: set[str], files: list[str]) -> str:
        within = f"within {self.startup_timeout:.0f} s"
        if self.invitation is not None:
            unclaimed = [n for n in sorted(self.attach) if not self.invitation.claimed(n)]
            if unclaimed:
                return (
                    f"no agent took {', '.join(unclaimed)} {within} (is `bench agent NAME` "
                    f"running with --runs {self.invitation.path.parent}?)"
                )
            exited = {n: self.invitation.exit_code(n) for n in sorted(self.attach)}
            for name, code in exited.items():
                if code is not None:
                    log = node_file(self.run_dir, name, "out")
                    return f"{name} exited with code {code} during start-up (log: {log})"
        missing = ", ".join(sorted(waiting) or files)
        return f"no heartbeat from {missing} {within}"

    def _pump(self, readers: list[Reader]) -> None:
        """Read what is on both segments for ~50 ms into the run monitor. Only the frames
        it watches are decoded (a tenth of the traffic), and an empty bus is not polled
        faster than every 2 ms: the supervisor shares the cores with the nodes."""
        end = time.monotonic() + 0.05
        monitor = self.monitor
        watched = monitor.frame_ids
        while time.monotonic() < end:
            got = False
            for read in readers:
                for _ in range(PUMP_BATCH):  # a flood on one bus must not starve the loop
                    item = read()
                    if item is None:
                        break
                    got = True
                    if item is not UNDECODABLE and item[1] in watched:
                        monitor.receive(item[1], item[2], self._now())
            if not got:
                time.sleep(0.002)

    def _manifest(self, started: datetime) -> dict:
        manifest = base_manifest(
            self.plan,
            {
                "name": self.transport.name,
                "reason": self.transport.reason,
                "segments": {
                    s: self.transport.segments[s].describe() for s in self.catalogue.segments
                },
                "time_scale": self.time_scale,
                # why it is not 1 when nobody asked for another (SCHED_FIFO refused)
                "time_scale_reason": self.time_scale_reason,
            },
            started,
        )
        manifest["children"] = [c.argv for c in self.specs]
        manifest["attached"] = sorted(self.attach)
        manifest["run_id"] = self.run_id
        return manifest
