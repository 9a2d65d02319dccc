"""What the live page shows, kept from the frames of every segment: no I/O, no threads.

Every frame is counted and decoded (through the DBC, supervised as a receiver would: E2E
CRC, counters, ranges) the moment it arrives; the plotted series are sampled from the latest
values every ``SAMPLE_S`` of bus time, so that a page costs the same whatever the frame rate.
A snapshot is built only when a page asks for one: a slow browser gets fewer snapshots,
never fewer frames counted.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass, field
from itertools import islice

from bench.codec import Catalogue, Receiver
from bench.codec.busload import DEFAULT_BITRATE, frame_bits_worst_case

#: plotted resolution of every series (s of bus time)
SAMPLE_S = 0.1
#: the longest window a page may ask for (s)
HISTORY_S = 600.0
#: a node whose heartbeat has not been seen for three of its cycles is FAULT (the
#: receivers' timeout rule; heartbeats are 100 ms)
HEARTBEAT_TIMEOUT_S = 0.3
#: after an outage (a node killed and restarted by the supervisor in half a second) FAULT
#: stays on the page this long, so that a person sees it
FAULT_HOLD_S = 3.0
#: running error and gateway latency over this much of the latest bus time (s)
RECENT_S = 5.0
#: the running error leaves out samples whose true adhesion is below this (|mu|)
ERROR_FLOOR = 0.02
NODES = {  # heartbeat message -> node
    "PlantStatus": "plant",
    "BrakeUnitStatus": "brake_unit",
    "EstimatorStatus": "estimator",
    "GatewayStatus": "gateway",
    "DriverStatus": "driver",
}


def forwarded(catalogue: Catalogue, axles: int) -> dict[str, frozenset[str]]:
    """The axle speeds and cylinder pressures the gateway forwards, by direction (sender's
    segment -> the other), for a vehicle of ``axles``: the page's one-way latency comes
    from their counters."""
    out: dict[str, set[str]] = {}
    for family in ("AxleSpeed", "BrakeCylinderPressure"):
        for i in range(1, axles + 1):
            spec = catalogue[f"{family}{i}"]
            if spec.forwarded_to is not None:
                out.setdefault(f"{spec.origin}->{spec.forwarded_to}", set()).add(spec.name)
    return {direction: frozenset(names) for direction, names in out.items()}


@dataclass
class Series:
    """One plotted line: (t, value) samples, oldest dropped beyond ``HISTORY_S``."""

    t: deque = field(default_factory=deque)
    v: deque = field(default_factory=deque)
    first_index: int = 0  # index of t[0] since the start: clients ask from an index

    def append(self, t: float, value: float | None) -> None:
        self.t.append(round(t, 3))
        self.v.append(None if value is None or not math.isfinite(value) else round(value, 5))
        while self.t and t - self.t[0] > HISTORY_S:
            self.t.popleft()
            self.v.popleft()
            self.first_index += 1

    @property
    def end_index(self) -> int:
        return self.first_index + len(self.t)

    def since(self, index: int) -> tuple[list, list]:
        start = max(0, index - self.first_index)
        return list(islice(self.t, start, None)), list(islice(self.v, start, None))


class LiveState:
    """Frames in, page data out. ``receive`` for every frame of either segment, in time
    order per segment; ``snapshot(now, cursor)`` for a page. ``axles``: the vehicle's, the
    number of axle panels and lines of the page."""

    def __init__(
        self,
        catalogue: Catalogue,
        wheel_radius_m: float,
        axles: int,
        bitrate: int = DEFAULT_BITRATE,
    ) -> None:
        if axles < 1:
            raise ValueError(f"a vehicle has at least one axle, not {axles}")
        self.catalogue = catalogue
        self.radius = wheel_radius_m
        self.axles = axles
        self.forwarded = forwarded(catalogue, axles)
        self.bitrate = bitrate
        self.receivers = {s: Receiver(catalogue) for s in catalogue.segments}
        self.frames = dict.fromkeys(catalogue.segments, 0)
        self.latest: dict[tuple[str, str], float] = {}  # (message, signal) -> value
        self.methods = {
            code: name.lower().replace("_", "-")  # as the report names them: fixed-lag
            for code, name in _names(catalogue, "AdhesionEstimate1", "Method").items()
        }
        self.valves = {
            code: name.capitalize()
            for code, name in _names(catalogue, "BrakeCylinderPressure1", "ValveState").items()
        }
        self.node_states = _names(catalogue, "PlantStatus", "State")
        self.estimates: dict[tuple[int, str], float] = {}  # (axle, method) -> mu
        self.series: dict[str, Series] = {}
        self.start: float | None = None
        self.now = -math.inf
        self._next_sample = -math.inf
        self._bits: dict[str, deque] = {s: deque() for s in catalogue.segments}
        self.health: dict[str, dict] = {}
        self._sent: dict[str, deque] = {}  # forwarded message -> (counter, t) on its origin
        self._latency: dict[str, deque] = {d: deque() for d in self.forwarded}
        self._errors: dict[str, deque] = {}  # method -> (t, relative error)
        self.newest_frame_epoch: float | None = None

    # -- frames -------------------------------------------------------------------------

    def receive(self, segment: str, frame_id: int, data: bytes, t: float) -> None:
        """One frame seen on ``segment`` at bus time ``t`` (s, one clock for both)."""
        if self.start is None:
            self.start = t
        self.now = max(self.now, t)
        self.frames[segment] += 1
        bits = self._bits[segment]
        bits.append((t, frame_bits_worst_case(min(len(data), 8))))
        while bits and t - bits[0][0] > 1.0:
            bits.popleft()
        frame = self.receivers[segment].decode(frame_id, data, t)
        if frame is not None:
            self._take(segment, frame.name, frame.signals, frame.counter, t)
        if t >= self._next_sample:
            self._sample(t)

    def node_failed(self, node: str, epoch: float) -> None:
        """The supervisor saw ``node`` fail at ``epoch``: an outage, FAULT on the page for
        ``FAULT_HOLD_S``, whether or not its heartbeat was missed (a warm spare can be back
        within three heartbeat cycles). A node the page has not seen, or without a
        heartbeat (the recorder), has no health to mark."""
        h = self.health.get(node)
        if h is None:
            return
        h["hold"] = max(h["hold"], epoch + FAULT_HOLD_S)
        if not h["gap_from"] <= epoch <= h["seen"]:  # that gap's outage is this one
            h["outages"] += 1
        h["reported"] = epoch

    def _take(self, segment: str, name: str, values: dict, counter: int, t: float) -> None:
        for signal, value in values.items():
            self.latest[(name, signal)] = float(value)
        node = NODES.get(name)
        if node is not None:
            before = self.health.get(node)
            h = before or {"outages": 0, "hold": -math.inf, "gap_from": math.inf}
            h.setdefault("reported", -math.inf)
            if before is not None and t - before["seen"] > HEARTBEAT_TIMEOUT_S:
                # a gap: an outage, unless the supervisor already said so during it
                if not before["seen"] <= h["reported"] <= t:
                    h["outages"] += 1
                h["hold"] = max(h["hold"], t + FAULT_HOLD_S)
                h["gap_from"] = before["seen"]
            h.update(
                state=int(values["State"]),
                rejected=int(values["RxRejected"]),
                overruns=int(values["Overruns"]),
                seen=t,
            )
            self.health[node] = h
        elif name.startswith("AdhesionEstimate") and name[-1].isdigit():
            method = self.methods.get(int(values["Method"]), str(int(values["Method"])))
            axle = int(name[-1])
            self.estimates[(axle, method)] = float(values["Mu"]) if values["Valid"] else math.nan
            truth = self.latest.get((f"GroundTruthAxle{axle}", "Mu"))
            if values["Valid"] and truth is not None and abs(truth) >= ERROR_FLOOR:
                errors = self._errors.setdefault(method, deque())
                errors.append((t, 100.0 * abs(float(values["Mu"]) - truth) / abs(truth)))
                while errors and t - errors[0][0] > RECENT_S:
                    errors.popleft()
        for direction, names in self.forwarded.items():
            if name not in names:
                continue
            origin, target = direction.split("->")
            if segment == origin:
                sent = self._sent.setdefault(name, deque())
                sent.append((counter, t))
                while sent and t - sent[0][1] > 1.0:
                    sent.popleft()
            elif segment == target:
                # the latest frame sent with this counter (unambiguous below 16 cycles)
                match = next(
                    (ts for c, ts in reversed(self._sent.get(name, ())) if c == counter), None
                )
                if match is not None and match <= t:
                    lat = self._latency[direction]
                    lat.append((t, t - match))
                    while lat and t - lat[0][0] > RECENT_S:
                        lat.popleft()

    def _sample(self, t: float) -> None:
        """Append the latest value of every plotted line at bus time ``t``."""
        self._next_sample = (math.floor(t / SAMPLE_S) + 1) * SAMPLE_S
        rel = t - (t if self.start is None else self.start)
        get = self.latest.get
        speed = get(("GroundTruthTrain", "Speed"))
        self._add("train_kmh", rel, None if speed is None else 3.6 * speed)
        for i in range(1, self.axles + 1):
            omega = get((f"AxleSpeed{i}", "Omega"))
            self._add(f"axle{i}_kmh", rel, None if omega is None else 3.6 * omega * self.radius)
            self._add(f"pressure{i}", rel, get((f"BrakeCylinderPressure{i}", "Pressure")))
            self._add(f"mu_true{i}", rel, get((f"GroundTruthAxle{i}", "Mu")))
            self._add(f"mu_avail_true{i}", rel, get(("GroundTruthAvailable", f"MuAvailable{i}")))
            valid = get(("AdhesionAvailableEstimate", f"Valid{i}"))
            avail = get(("AdhesionAvailableEstimate", f"MuAvailable{i}"))
            self._add(f"mu_avail_est{i}", rel, avail if valid else None)
            for (axle, method), mu in self.estimates.items():
                if axle == i:
                    self._add(f"mu_{method}{i}", rel, mu)

    def _add(self, key: str, t: float, value: float | None) -> None:
        series = self.series.get(key)
        if series is None:
            series = self.series[key] = Series()
        series.append(t, value)

    # -- page ---------------------------------------------------------------------------

    def snapshot(self, now: float, cursor: dict[str, int] | None = None) -> dict:
        """Everything the page shows at bus time ``now``; series only from ``cursor`` on
        (what the page already has), with the new cursor."""
        cursor = cursor or {}
        series = {}
        for key, s in self.series.items():
            t, v = s.since(cursor.get(key, 0))
            if t:
                series[key] = {"t": t, "v": v}
        get = self.latest.get
        axles = []
        for i in range(1, self.axles + 1):
            valve = get((f"BrakeCylinderPressure{i}", "ValveState"))
            axles.append(
                {
                    "valve": None if valve is None else self.valves.get(int(valve), "?"),
                    "wsp": bool(get((f"BrakeCylinderPressure{i}", "WspActive"), 0)),
                    "pressure_kpa": get((f"BrakeCylinderPressure{i}", "Pressure")),
                    "mu_true": get((f"GroundTruthAxle{i}", "Mu")),
                    "estimates": {
                        m: _finite(mu) for (a, m), mu in self.estimates.items() if a == i
                    },
                }
            )
        speed = get(("GroundTruthTrain", "Speed"))
        return {
            "t": None if self.start is None else round(self.now - self.start, 3),
            "frames": dict(self.frames),
            "rejected": {s: r.rejected_total for s, r in self.receivers.items()},
            "speed_kmh": None if speed is None else round(3.6 * speed, 2),
            "axles": axles,
            "errors": {
                m: round(statistics.median(e for _, e in errs), 3)
                for m, errs in self._errors.items()
                if errs
            },
            "nodes": self._health(now),
            "bus_load": {
                s: round(sum(b for _, b in bits) / self.bitrate, 4)
                for s, bits in self._bits.items()
            },
            "latency_ms": {
                d: round(1e3 * statistics.median(x for _, x in lat), 2) if lat else None
                for d, lat in self._latency.items()
            },
            "newest_frame_epoch": self.newest_frame_epoch,
            "series": series,
            "cursor": {key: s.end_index for key, s in self.series.items()},
        }

    def _health(self, now: float) -> dict:
        out = {}
        for node in NODES.values():
            h = self.health.get(node)
            if h is None:
                out[node] = {"status": "NOT SEEN", "age_s": None}
                continue
            age = now - h["seen"]
            said = self.node_states.get(h["state"], "?")  # what the node says of itself
            if age > HEARTBEAT_TIMEOUT_S or said == "FAULT" or now < h["hold"]:
                status = "FAULT"
            else:
                status = "OK" if said == "RUNNING" else said
            out[node] = {
                "status": status,
                "age_s": round(age, 3),
                "rejected": h["rejected"],
                "overruns": h["overruns"],
                "outages": h["outages"],
            }
        return out


def _names(catalogue: Catalogue, message: str, signal: str) -> dict[int, str]:
    """Code -> name of an enumerated signal, from the DBC's value table."""
    return {int(member): member.name for member in catalogue.choices(message, signal)}


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None
