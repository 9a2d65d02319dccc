"""The run monitor: what a run is doing, read off the bus, and when it is over.

Pure (``opendbc``'s parser style: time is an argument): it is handed raw frames with their
time stamps, supervises them through the catalogue like any receiver, and answers three
questions for both renderings of a rig, the supervisor and the lock-step:

* progress: scenario time, train speed, brake mode, axles under WSP action;
* is the run over: the train has stood still (below ``STILL_BELOW_M_S`` while braking is
  commanded) for ``STILL_FOR_S``, or the scenario's time is up;
* can it still work: braking commanded for ``NO_BRAKE_AFTER_S`` and the plant has never
  reported its brakes applied (``PlantStatus`` bit 4) ends the run with the reason, e.g. when
  every brake cylinder pressure frame is lost on the way to the plant.

It also remembers when each node's heartbeat was last seen (the failure policy reads that).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bench.codec import Catalogue, Receiver
from bench.codec.receiver import payload_verdict
from bench.scenario import Scenario

STILL_BELOW_M_S = 0.01
STILL_FOR_S = 1.0
NO_BRAKE_AFTER_S = 5.0
#: PlantStatus.Flags: bits 0-3 pressure of axle 1-4 held (invalid or never received),
#: bit 4 brakes applied
BRAKES_APPLIED_BIT = 1 << 4


@dataclass
class Progress:
    """What is known of the scenario, for the progress line and the manifest."""

    scenario_time: float = 0.0
    speed: float = math.nan
    initial_speed: float = math.nan
    wsp_axles: int = 0
    mode: int = -1  # BrakeCommand.Mode as received (the monitor starts it at RELEASE)
    stopped_since: float | None = None
    brakes_applied: bool = False
    braking_since: float | None = None


@dataclass(frozen=True)
class Verdict:
    """Why a run is over; ``ok`` False for a run that cannot do what it was set up for."""

    ok: bool
    reason: str


class RunMonitor:
    def __init__(self, catalogue: Catalogue, scenario: Scenario, axles: int) -> None:
        self.scenario = scenario
        self.axles = axles
        statuses = [m.name for m in catalogue if m.name.endswith("Status") and m.sender]
        watched = [*statuses, "GroundTruthTrain", "BrakeCommand"]
        self.receiver = Receiver(catalogue, watched)
        # the pressures only say which axles the WSP acts on, for the progress line: the
        # latest payload of each is kept (from either segment) and read when asked
        self._pressures = {
            catalogue[f"BrakeCylinderPressure{i}"].frame_id: catalogue[f"BrakeCylinderPressure{i}"]
            for i in range(1, axles + 1)
        }
        self._latest_pressure: dict[int, bytes] = {}
        #: identifiers worth handing over: a caller may skip every other frame unread
        self.frame_ids = frozenset(
            [*(catalogue[name].frame_id for name in watched), *self._pressures]
        )
        self._heartbeat_of = {catalogue[name].frame_id: catalogue[name].sender for name in statuses}
        self._plant_status = catalogue["PlantStatus"].frame_id
        self.modes = catalogue.choices("BrakeCommand", "Mode")
        self.progress = Progress(
            initial_speed=scenario.train.initial_speed_kmh / 3.6, mode=self.modes.RELEASE
        )
        self.last_seen: dict[str, float] = {}
        self.plant_flags = 0
        self._start: float | None = None

    def start(self, now: float) -> None:
        """The scenario's time zero (the driver's first step)."""
        self._start = now

    @property
    def started(self) -> bool:
        return self._start is not None

    def receive(self, frame_id: int, data: bytes, now: float) -> None:
        """One frame from either segment (anything: unknown frames are ignored)."""
        if frame_id not in self.frame_ids:
            return
        if frame_id in self._pressures:
            self._latest_pressure[frame_id] = data
            return
        frame = self.receiver.decode(frame_id, data, now)
        if frame is None:
            return
        node = self._heartbeat_of.get(frame_id)
        p = self.progress
        if node is not None:
            self.last_seen[node] = now
            if frame_id == self._plant_status:
                self.plant_flags = int(frame.signals["Flags"])
                p.brakes_applied = p.brakes_applied or bool(self.plant_flags & BRAKES_APPLIED_BIT)
        elif frame.name == "GroundTruthTrain":
            p.speed = frame.signals["Speed"]
            if p.mode != self.modes.RELEASE and p.speed < STILL_BELOW_M_S:
                p.stopped_since = p.stopped_since if p.stopped_since is not None else now
            else:
                p.stopped_since = None
        elif frame.name == "BrakeCommand":
            p.mode = int(frame.signals["Mode"])
            if p.mode != self.modes.RELEASE and p.braking_since is None:
                p.braking_since = now

    def verdict(self, now: float) -> Verdict | None:
        """None while the run goes on; else why it is over."""
        if self._start is None:
            return None
        p = self.progress
        p.scenario_time = now - self._start - self.scenario.lead_in_s
        if p.stopped_since is not None and now - p.stopped_since >= STILL_FOR_S:
            return Verdict(True, "train stopped")
        if (
            p.braking_since is not None
            and not p.brakes_applied
            and now - p.braking_since >= NO_BRAKE_AFTER_S
        ):
            return Verdict(False, self._no_brake_reason())
        if p.scenario_time > self.scenario.max_duration_s:
            return Verdict(True, "scenario time limit")
        return None

    def _no_brake_reason(self) -> str:
        held = [str(i + 1) for i in range(self.axles) if self.plant_flags & (1 << i)]
        why = (
            f"no valid brake cylinder pressure reached it (axles {', '.join(held)})"
            if held
            else "its brake cylinder pressures stayed below the application threshold"
        )
        return f"the plant has not braked {NO_BRAKE_AFTER_S:g} s after the brake command: {why}"

    def wsp_axles(self) -> int:
        """Axles whose latest pressure frame says the WSP is acting (a frame of the wrong
        length, a bad CRC or a value out of range says nothing)."""
        count = 0
        for frame_id, data in self._latest_pressure.items():
            spec = self._pressures[frame_id]
            if len(data) != spec.length:
                continue
            values, problem = payload_verdict(spec, data)
            if values is not None and problem is None and values["WspActive"]:
                count += 1
        return count

    def progress_line(self) -> str:
        p = self.progress
        p.wsp_axles = self.wsp_axles()
        v = p.speed * 3.6 if math.isfinite(p.speed) else float("nan")
        done = 1.0 - p.speed / p.initial_speed if math.isfinite(p.speed) and p.initial_speed else 0
        bar = "#" * int(20 * max(0.0, min(1.0, done)))
        mode = self.modes(p.mode).name.lower()  # the receiver accepts only codes it names
        return (
            f"[{bar:<20}] t={p.scenario_time:6.1f} s  v={v:6.1f} km/h  {mode:<9} "
            f"WSP active on {p.wsp_axles}/{self.axles} axles"
        )
