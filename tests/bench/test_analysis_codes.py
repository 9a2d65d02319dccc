"""The analysis reads enumerated signals through the catalogue that decoded the logs."""

from __future__ import annotations

from bench.analysis.evaluate import brake_application, wsp_cycles
from bench.analysis.faults import degraded_time
from bench.analysis.logs import RunData, read_segment
from bench.codec import Catalogue, Encoder

STEP = 0.010


def _frames(catalogue: Catalogue) -> dict[str, list[tuple[float, int, bytes]]]:
    """Two seconds of a made-up run: released for 0.5 s, then emergency braking; axle 1
    vents twice; the brake unit reports DEGRADED from 1.0 to 1.5 s, then STOPPING."""
    mode = catalogue.choices("BrakeCommand", "Mode")
    valve = catalogue.choices("BrakeCylinderPressure", "ValveState")
    state = catalogue.choices("BrakeUnitStatus", "State")
    encoder = Encoder(catalogue)
    vehicle = []
    for k in range(200):
        t = k * STEP
        command = mode.RELEASE if t < 0.5 else mode.EMERGENCY
        vehicle.append(
            (t, *encoder.encode("BrakeCommand", {"Mode": command, "Demand": 0, "CarMass": 6e4}))
        )
        for axle in range(1, 5):
            venting = axle == 1 and (0.6 <= t < 0.7 or 0.9 <= t < 1.0)
            values = {
                "ValveState": valve.VENT if venting else valve.FILL,
                "WspActive": int(venting),
                "Pressure": 300.0,
            }
            vehicle.append((t, *encoder.encode(f"BrakeCylinderPressure{axle}", values)))
        if k % 10 == 0:
            now = state.RUNNING if t < 1.0 else state.DEGRADED if t < 1.5 else state.STOPPING
            status = {"State": now, "RxRejected": 0, "Overruns": 0, "Flags": 0}
            vehicle.append((t, *encoder.encode("BrakeUnitStatus", status)))
    return {"vehicle": vehicle, "plant": []}


def test_brake_application_vents_and_degraded_time_from_the_codes(catalogue: Catalogue) -> None:
    frames = _frames(catalogue)
    segments = {name: read_segment(name, f, catalogue) for name, f in frames.items()}
    run = RunData(None, {"axles": 4}, segments, {})  # a run's manifest states its axles
    assert run.catalogue is catalogue
    assert brake_application(run) == 0.5
    assert wsp_cycles(run) == [2, 0, 0, 0]
    assert degraded_time(run) == {"BrakeUnit": 0.5}  # DEGRADED counts, STOPPING does not
