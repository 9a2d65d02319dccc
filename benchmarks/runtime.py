"""Runtime benchmark: prints JSON.

* lateness p50 / p99 / max of 1 kHz runner loops, with four node processes running at once
  (Plant and BrakeUnit at 1 kHz, Estimator and Driver at 200 Hz);
* period error of the 10 ms AxleSpeed1 transmission, measured by a separate receiver on the
  kernel receive timestamps;
* codec encode + decode time per frame.

    python benchmarks/runtime.py [--duration 10] [--transport udp_multicast] [--quick]

``--quick``: 2 s of measurement (after the same 1 s of warm-up), 2000 codec frames.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


from bench.codec import Catalogue, Encoder, Receiver  # noqa: E402
from bench.runtime.realtime import percentiles  # noqa: E402
from bench.transport import select_transport  # noqa: E402

NODES = {"Plant": 0.001, "BrakeUnit": 0.001, "Estimator": 0.005, "Driver": 0.005}


def codec_cost(catalogue: Catalogue, n: int = 20000) -> dict[str, float]:
    encoder, receiver = Encoder(catalogue), Receiver(catalogue)
    values = {"SensorStatus": catalogue.code("AxleSpeed", "SensorStatus", "OK"), "Omega": 123.45}
    start = time.perf_counter()
    for i in range(n):
        frame_id, payload = encoder.encode("AxleSpeed1", values)
        receiver.decode(frame_id, payload, i * 0.01)
    per_frame = (time.perf_counter() - start) / n
    assert receiver.accepted == n
    return {"encode_decode_us_per_frame": per_frame * 1e6}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, help="s of measurement (10)")
    parser.add_argument("--transport", default="udp_multicast")
    parser.add_argument("--quick", action="store_true", help="2 s, fewer codec frames")
    args = parser.parse_args()
    if args.duration is None:
        args.duration = 2.0 if args.quick else 10.0
    catalogue = Catalogue.load()
    port = random.randrange(20000, 60000, 2)
    bus_args = ["--transport", args.transport, "--udp-port", str(port)]
    transport = select_transport(args.transport, Catalogue.load().segments, udp_port=port)
    listener = transport.open("plant")
    tmp = Path(tempfile.mkdtemp(prefix="bench-runtime-"))
    procs = {}
    for name, tick in NODES.items():
        procs[name] = subprocess.Popen(
            [
                sys.executable,
                str(ROOT / "benchmarks" / "synthetic_node.py"),
                name,
                "--tick",
                str(tick),
                *bus_args,
                "--report",
                str(tmp / f"{name}.json"),
                "--log-level",
                "WARNING",
            ],
            start_new_session=True,
        )
    axle_id = catalogue["AxleSpeed1"].frame_id
    stamps: list[float] = []
    # the warm-up counts from the first AxleSpeed1: the node processes are up by then
    started = time.monotonic()
    while (msg := listener.recv(0.1)) is None or msg.arbitration_id != axle_id:
        if time.monotonic() - started > 60.0:
            raise SystemExit("no AxleSpeed1 from the synthetic Plant within 60 s")
    warmup_end = time.monotonic() + 1.0
    end = warmup_end + args.duration
    while (now := time.monotonic()) < end:
        msg = listener.recv(0.1)
        if msg is not None and msg.arbitration_id == axle_id and now > warmup_end:
            stamps.append(msg.timestamp)
    listener.shutdown()
    for proc in procs.values():
        os.kill(proc.pid, signal.SIGTERM)
    for proc in procs.values():
        proc.wait(timeout=30)
    reports = {name: json.loads((tmp / f"{name}.json").read_text()) for name in NODES}
    intervals = [b - a for a, b in itertools.pairwise(stamps)]
    errors = [abs(x - 0.010) for x in intervals]
    result = {
        "machine_cpus": os.cpu_count(),
        "transport": args.transport,
        "duration_s": args.duration,
        "lateness_1khz": {n: reports[n]["lateness"] for n in ("Plant", "BrakeUnit")},
        "lateness_200hz": {n: reports[n]["lateness"] for n in ("Estimator", "Driver")},
        "overruns": {n: r["overruns"] for n, r in reports.items()},
        "period_10ms": {
            "frames": len(stamps),
            "mean_interval_ms": statistics.fmean(intervals) * 1e3 if intervals else None,
            "error": percentiles(errors),
        },
        "codec": codec_cost(catalogue, 2000 if args.quick else 20000),
        "targets": {
            "lateness_1khz_p99_ms": 0.5,
            "period_error_p99_ms": 1.0,
            "encode_decode_us_per_frame": 20,
        },
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
