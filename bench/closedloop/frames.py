"""What the vehicle segment carries during a closed-loop run, as real encoded frames."""

from __future__ import annotations

from collections.abc import Iterator

import can

from bench.codec import Catalogue, Encoder
from bench.codec.catalogue import encode_map
from brake_unit_emulator.bcu import Mode
from brake_unit_emulator.pneumatics import Valve

from .rig import ClosedLoop, Trace


def vehicle_frames(
    catalogue: Catalogue, loop: ClosedLoop, trace: Trace
) -> Iterator[tuple[float, int, bytes]]:
    """(time, frame id, payload) of BrakeCommand, BrakeCylinderPressure and AxleSpeed frames,
    each time stamped when the estimator would receive it."""
    encoder = Encoder(catalogue)
    mode_code = encode_map(catalogue.choices("BrakeCommand", "Mode"), Mode)
    valve_code = encode_map(catalogue.choices("BrakeCylinderPressure", "ValveState"), Valve)
    ok = catalogue.code("AxleSpeed", "SensorStatus", "OK")
    n = loop.vehicle.axles
    for k, t in enumerate(trace.t):
        if k % 2 == 0:
            mode = mode_code[loop.command.mode if t >= loop.brake_at else Mode.RELEASE]
            yield (
                t,
                *encoder.encode(
                    "BrakeCommand",
                    {"Mode": mode, "Demand": loop.command.demand_percent, "CarMass": loop.mass},
                ),
            )
        for i in range(n):
            yield (
                t,
                *encoder.encode(
                    f"BrakeCylinderPressure{i + 1}",
                    {
                        "Pressure": trace.pressure_rx[k][i],
                        "ValveState": valve_code[trace.valve[k][i]],
                        "WspActive": int(trace.wsp_active[k][i]),
                    },
                ),
            )
        for i in range(n):
            omega = trace.omega_rx[k][i]
            yield t, *encoder.encode(f"AxleSpeed{i + 1}", {"Omega": omega, "SensorStatus": ok})


def write_log(path, frames, channel: str = "vehicle") -> int:
    """Write frames with python-can's writer for the file's suffix; returns the count."""
    count = 0
    with can.Logger(str(path)) as writer:
        for t, frame_id, data in frames:
            writer.on_message_received(
                can.Message(
                    timestamp=t,
                    arbitration_id=frame_id,
                    data=data,
                    is_extended_id=False,
                    channel=channel,
                )
            )
            count += 1
    return count
