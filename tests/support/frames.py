"""What the vehicle segment carries during a closed-loop run, as real encoded frames."""

from __future__ import annotations

from collections.abc import Iterator

import can

from bench.codec import Catalogue, Encoder

from .closed_loop import ClosedLoop, Trace


def vehicle_frames(
    catalogue: Catalogue, loop: ClosedLoop, trace: Trace
) -> Iterator[tuple[float, int, bytes]]:
    """(time, frame id, payload) of BrakeCommand, BrakeCylinderPressure and AxleSpeed frames,
    each time stamped when the estimator would receive it."""
    encoder = Encoder(catalogue)
    n = loop.vehicle.axles
    for k, t in enumerate(trace.t):
        if k % 2 == 0:
            mode = int(loop.command.mode) if t >= loop.brake_at else 0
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
                        "ValveState": trace.valve[k][i],
                        "WspActive": int(trace.wsp_active[k][i]),
                    },
                ),
            )
        for i in range(n):
            omega = trace.omega_rx[k][i]
            yield t, *encoder.encode(f"AxleSpeed{i + 1}", {"Omega": omega, "SensorStatus": 0})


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
