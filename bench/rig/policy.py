"""What the supervisor does when a node dies or falls silent mid-run.

``restart`` (default) kills what is left of the node and starts it again: the nodes the plan
marks resumable (plant, brake unit, driver) from their last checkpoint, the estimator and the
gateway afresh, the recorder appending to its logs. ``abort`` ends the run there. Either
way each failure is an event of the manifest (what, when, the last heartbeat's age, when the
node was back) and the run is marked degraded.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from bench.errors import UsageError
from bench.rig.monitor import RunMonitor
from bench.rig.processes import Child, ChildSpec, ProcessGroup

POLICIES = ("restart", "abort")
#: in the run directory: one JSON line per failure, written as it is seen
EVENTS_FILE = "events.jsonl"


class FailurePolicy:
    def __init__(
        self,
        policy: str,
        group: ProcessGroup,
        monitor: RunMonitor,
        clock: Callable[[], float],
        *,
        heartbeat_timeout_s: float,
        comeback_timeout_s: float,
        attached: frozenset[str] = frozenset(),
        max_restarts: int = 3,
        show: Callable[[str], None] = print,
        events_file: Path | None = None,
    ) -> None:
        """``clock``: the nodes' clock (heartbeat times are on it); ``attached``: nodes
        someone else started, never restarted here; ``events_file``: each failure is
        appended there as a JSON line the moment it is seen."""
        if policy not in POLICIES:
            raise UsageError("--on-node-failure", f"{policy!r} is not one of {', '.join(POLICIES)}")
        self.policy = policy
        self.group = group
        self.monitor = monitor
        self.clock = clock
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.comeback_timeout_s = comeback_timeout_s
        self.attached = attached
        self.max_restarts = max_restarts
        self.show = show
        self.events_file = events_file
        self.events: list[dict] = []
        self.restarts: dict[str, int] = {}
        self._awaiting: dict[str, tuple[float, dict]] = {}  # heartbeat node -> (deadline, event)

    def _publish(self, event: dict) -> None:
        """The failure as a line of ``events_file`` now, for whoever watches the run (the
        live page); the manifest gets every event at the end."""
        if self.events_file is None:
            return
        line = {k: event[k] for k in ("node", "what", "action", "detected_epoch")}
        try:
            with open(self.events_file, "a") as out:
                out.write(json.dumps(line) + "\n")
        except OSError as exc:  # the run goes on: the manifest still gets the event
            self.show(f"could not write {self.events_file}: {exc}")

    def prepare_spares(self, specs: Iterable[ChildSpec]) -> None:
        """A warm spare of every node this policy would restart (see ProcessGroup)."""
        if self.policy != "restart":
            return
        for spec in specs:
            if spec.name not in self.attached:
                self.group.prepare_spare(spec)

    def check(self, finished_ok: frozenset[str]) -> str:
        """Handle dead and silent nodes; a reason to end the run, or "" to carry on."""
        for child, code, what in self.group.dead(finished_ok):
            if not self._recover(child, what, code):
                return what
        now = self.clock()
        for node, seen in list(self.monitor.last_seen.items()):
            if now - seen <= self.heartbeat_timeout_s:
                continue
            what = f"no heartbeat from {node} for {now - seen:.1f} s"
            child = next(
                (c for c in self.group.children.values() if c.spec.heartbeat == node), None
            )
            if child is None or not self._recover(child, what, None):
                return what
        monotonic = time.monotonic()
        for node, (deadline, event) in list(self._awaiting.items()):
            if node in self.monitor.last_seen:
                event["back_after_s"] = round(monotonic - event["detected_monotonic"], 3)
                del self._awaiting[node]
                self.show(f"{event['node']} is back after {event['back_after_s']:.1f} s")
            elif monotonic > deadline:
                return f"{event['node']} did not come back within {self.comeback_timeout_s:.0f} s"
        return ""

    def _recover(self, child: Child, what: str, code: int | None) -> bool:
        """Record the failure; restart the node if the policy allows (True) or not."""
        name = child.spec.name
        monotonic = time.monotonic()
        heartbeat = child.spec.heartbeat
        seen = self.monitor.last_seen.get(heartbeat) if heartbeat else None
        event = {
            "node": name,
            "what": what,
            "exit_code": code,
            "scenario_time_s": round(self.monitor.progress.scenario_time, 3),
            "detected_monotonic": monotonic,
            "detected_epoch": time.time(),  # the recorder's clock, for the analysis
            "last_heartbeat_age_s": None if seen is None else round(self.clock() - seen, 3),
            "action": "abort",
        }
        self.events.append(event)
        count = self.restarts.get(name, 0)
        restart = self.policy == "restart" and name not in self.attached
        if count >= self.max_restarts:
            event["why_not_restarted"] = f"restarted {count} times already"
            restart = False
        event["action"] = "restart" if restart else "abort"
        self._publish(event)
        if not restart:
            return False
        self.group.kill(child)  # silent but alive: hung, so it goes
        self.restarts[name] = count + 1
        self.show(f"{what.split(':')[0]}; restarting it (policy restart)")
        self.group.start(child.spec, restart=True)
        if self.restarts[name] < self.max_restarts:
            self.group.prepare_spare(child.spec)  # for the next time
        if heartbeat:
            self.monitor.last_seen.pop(heartbeat, None)
            self._awaiting[heartbeat] = (monotonic + self.comeback_timeout_s, event)
        return True
