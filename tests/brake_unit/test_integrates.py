"""The brake unit integrates: stepped only where something happens (a frame, a publication,
a set of axle speeds completing), it runs every tick in between as it would have run it (its
brake control unit's timeouts included), so its frames are those of a unit stepped every
tick.

Both runs here are real hosts (the bench's DBC, encoded frames) on the scheduler both clocks
share; the scripted traffic takes the unit through the start-up timeout, service braking,
a speed frame lost now and then (its set completes 5 ms after the others), the brake command
lost for longer than the timeout (fail-safe braking, latched) and an emergency command."""

from __future__ import annotations

from dataclasses import replace

from bench.codec import Catalogue, Encoder
from bench.runtime.host import NodeHost
from bench.runtime.scheduler import Scheduler, Slot
from bench.vehicle import load_vehicle
from brake_unit_emulator.bcu import BcuState, BrakeControlUnit
from brake_unit_emulator.node import BrakeUnitNode

TICK = 0.001
END_S = 9.0


def traffic(catalogue: Catalogue) -> list[tuple[float, int, bytes]]:
    """(stamp, frame id, payload) of the vehicle segment's frames the unit takes, in order."""
    encoder = Encoder(catalogue)
    service = catalogue.code("BrakeCommand", "Mode", "SERVICE")
    emergency = catalogue.code("BrakeCommand", "Mode", "EMERGENCY")
    ok = catalogue.code("AxleSpeed", "SensorStatus", "OK")
    frames = []
    for k in range(int(END_S / 0.01)):
        t = 0.01 * k
        # speeds from 0.3 ms after each 10 ms, one axle's frame a little later; axle 3's
        # every seventh lost; standing until 6 s, then moving, axle 2 sliding a little
        for axle in range(4):
            if axle == 2 and k % 7 == 3:
                continue
            omega = 0.0 if t < 6.0 else 40.0 - 4.0 * (t - 6.0)  # standing, then moving
            omega -= 3.0 if axle == 1 and 6.5 < t < 7.0 else 0.0
            stamp = t + 0.0003 + (0.0031 if axle == 3 else 0.0001 * axle)
            frames.append((stamp, *encoder.encode(f"AxleSpeed{axle + 1}", {
                "Omega": omega, "SensorStatus": ok})))  # fmt: skip
        # no command for the first 5.5 s (the start-up timeout: fail-safe, released at
        # standstill by the first command), then service braking every 20 ms, none from 7.2
        # to 7.5 s (lost: fail-safe again, latched), emergency from 8 s
        if k % 2 == 0 and t >= 5.5 and not 7.2 <= t < 7.5:
            mode = emergency if t >= 8.0 else service
            frames.append((t + 0.0007, *encoder.encode("BrakeCommand", {
                "Mode": mode, "Demand": 60.0, "CarMass": 60000.0})))  # fmt: skip
    frames.sort(key=lambda f: f[0])
    return frames


class Bus(Scheduler):
    """The unit alone on a bus: each frame handed over at the first tick after its stamp;
    what it sends is kept. ``where_needed``: the clock skips the ticks where the host says
    no step is needed (as the real-time runner sleeps through them)."""

    def __init__(self, host: NodeHost, frames: list, where_needed: bool) -> None:
        slot = Slot("brake_unit", host, ("vehicle",), every=2, integrates=where_needed)
        super().__init__([slot], TICK)
        self.frames, self.where_needed = list(frames), where_needed
        self.sent: list[tuple[float, str, int, bytes]] = []
        self.steps = 0

    def emit(self, slot: Slot, frames: list, stamp: float) -> None:
        self.sent.extend((stamp, *frame) for frame in frames)

    def begin_tick(self, k: int, t: float) -> bool:
        while self.frames and self.frames[0][0] < t:
            stamp, fid, data = self.frames.pop(0)
            self.deliver(self.slots[0], "vehicle", fid, data, stamp)
        return True

    def end_tick(self, k: int, t: float) -> int | None:
        k += 1
        return k if k <= round(END_S / TICK) else None  # to a publication at END_S


def run(catalogue: Catalogue, where_needed: bool) -> tuple[Bus, BrakeUnitNode]:
    node = BrakeUnitNode.from_vehicle(load_vehicle(), sample_s=catalogue.period("AxleSpeed"))
    # timeouts that end between the ticks the unit steps at (its 10 ms publications, the
    # frames): the ticks it runs in between must take it there at their own tick
    node.bcu = BrakeControlUnit(
        replace(node.bcu.config, startup_timeout_s=5.0051, command_timeout_s=0.107)
    )
    host = NodeHost(node, catalogue)
    calls = [0]
    step = host.step

    def counted(now: float) -> list:
        calls[0] += 1
        return step(now)

    host.step = counted
    bus = Bus(host, traffic(catalogue), where_needed)
    bus.run()
    bus.steps = calls[0]
    return bus, node


def test_stepped_where_needed_it_sends_what_it_sends_stepped_every_tick(catalogue) -> None:
    every, every_node = run(catalogue, where_needed=False)
    needed, needed_node = run(catalogue, where_needed=True)
    # the script took it where it should have gone, each timeout at its own tick
    assert [(round(t, 3), new) for t, _, new in every_node.bcu.transitions] == [
        (5.006, BcuState.FAILSAFE),  # the first tick 5.0051 s after its start
        (5.502, BcuState.SERVICE),  # the first command (and standstill)
        (7.356, BcuState.FAILSAFE),  # the first 0.107 s after the last with a valid command
        (8.002, BcuState.EMERGENCY),
    ]
    # the same frames at the same times, the same transitions at the same times
    assert len(every.sent) > 4000
    assert needed.sent == every.sent
    assert needed_node.bcu.transitions == every_node.bcu.transitions
    assert needed_node.stats() == every_node.stats()
    # and far fewer steps: the 10 ms publications, the ticks frames act at and those a set
    # of speeds completes at (of 4500 ticks)
    assert every.steps == round(END_S / 0.002) + 1
    assert needed.steps < 0.7 * every.steps


def test_a_unit_on_a_grid_after_its_own_still_publishes_and_sees_a_lost_command(catalogue) -> None:
    """A unit resumed from a checkpoint keeps its own tick grid, and the new process's
    runner steps it on another: here 1.5 ms after each of the unit's ticks, more than half
    its 2 ms tick. Each step must still run the publication tick it comes just after (an
    earlier unit took the nearest tick, ran every publication as a skipped tick and then
    sent nothing, nor noticed the brake command lost)."""
    aligned, aligned_node = run(catalogue, where_needed=True)
    node = BrakeUnitNode.from_vehicle(load_vehicle(), sample_s=catalogue.period("AxleSpeed"))
    node.bcu = BrakeControlUnit(
        replace(node.bcu.config, startup_timeout_s=5.0051, command_timeout_s=0.107)
    )
    node._origin = -0.0015  # its tick 0, before the runner's first step at 0
    later = Bus(NodeHost(node, catalogue), traffic(catalogue), where_needed=True)
    later.run()
    pressure = catalogue["BrakeCylinderPressure1"].frame_id
    sent = [s for s in later.sent if s[2] == pressure]
    assert len(sent) == len([s for s in aligned.sent if s[2] == pressure]) > 800
    assert node.command_invalid_events == aligned_node.command_invalid_events == 1
    states = [new for _, _, new in node.bcu.transitions]
    assert states == [new for _, _, new in aligned_node.bcu.transitions]
    # the command lost at the unit's own first tick past its timeout: within a tick
    lost, aligned_lost = (
        [t for t, _, new in n.bcu.transitions if new == BcuState.FAILSAFE][-1]
        for n in (node, aligned_node)
    )
    assert abs(lost - aligned_lost) <= 0.002 + 1e-9, (lost, aligned_lost)
