"""Receive-path benchmark: prints JSON.

* the cost per frame of python-can's ``recv`` and of the bench's ``read_nowait`` on
  udp_multicast (loopback), on a socket buffer filled beforehand;
* the rate ``bench bus flood`` reaches (the rogue of the flood tests);
* SecOC: the cost of one truncated CMAC, of signing a frame, and of rejecting a forgery
  (the receiver tries the forward and the replay windows).

    python benchmarks/receive.py [--frames 8000] [--quick]

``--quick``: 1000 frames per read measurement, a 0.25 s flood, 1000 SecOC frames.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import can  # noqa: E402

from bench.codec import Catalogue, Encoder, Receiver  # noqa: E402
from bench.codec.e2e import profile2_crc  # noqa: E402
from bench.codec.secoc import Authenticator, Signer, Verifier  # noqa: E402
from bench.transport import select_transport  # noqa: E402


def read_costs(frames: int, port: int, flood_s: float = 1.0) -> dict[str, float]:
    transport = select_transport("udp_multicast", Catalogue.load().segments, udp_port=port)
    rx, tx = transport.open("plant"), transport.open("plant")
    msg = can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False)
    out: dict[str, float] = {}
    try:
        for label, read in (("recv_us", lambda: rx.recv(0.0)), ("read_nowait_us", rx.read_nowait)):
            tx.send_repeatedly(msg, frames)
            time.sleep(0.1)
            start = time.perf_counter()
            n = 0
            while read() is not None:
                n += 1
            out[label] = round((time.perf_counter() - start) / max(1, n) * 1e6, 2)
            out[f"{label[:-3]}_frames"] = n
        start = time.perf_counter()
        sent = 0
        while time.perf_counter() - start < flood_s:
            sent += tx.send_repeatedly(msg, 256)
        out["flood_frames_per_s"] = round(sent / (time.perf_counter() - start))
    finally:
        rx.shutdown()
        tx.shutdown()
    return out


def secoc_costs(catalogue: Catalogue, n: int = 5000) -> dict[str, float]:
    key = bytes(range(16))
    auth = Authenticator(key)
    start = time.perf_counter()
    for i in range(n):
        auth.mac(0x100, b"\x01\x02\x03\x04", i)
    mac_us = (time.perf_counter() - start) / n * 1e6
    encoder = Encoder(catalogue, Signer(key))
    emergency = catalogue.code("BrakeCommand", "Mode", "EMERGENCY")
    values = {"Mode": emergency, "Demand": 100.0, "CarMass": 64000.0}
    start = time.perf_counter()
    frames = [encoder.encode("BrakeCommand", values) for _ in range(n)]
    sign_us = (time.perf_counter() - start) / n * 1e6
    receiver = Receiver(catalogue, ["BrakeCommand"], verifier=Verifier(key))
    for k, frame in enumerate(frames[:100]):
        receiver.decode(*frame, k * 0.02)
    rng = random.Random(1)
    forged = []
    for frame_id, payload in frames[100:1100]:
        fake = bytearray(payload)
        fake[5:8] = rng.randbytes(3)
        fake[0] = profile2_crc(fake, catalogue["BrakeCommand"].data_id)
        forged.append((frame_id, bytes(fake)))
    start = time.perf_counter()
    for frame_id, payload in forged:
        receiver.decode(frame_id, payload, 2.0)
    reject_us = (time.perf_counter() - start) / len(forged) * 1e6
    return {
        "cmac_us": round(mac_us, 2),
        "sign_frame_us": round(sign_us, 2),
        "reject_forgery_us": round(reject_us, 2),
        "forgeries_rejected": receiver.counts()["rejected_auth_failure"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, help="frames per read measurement (8000)")
    parser.add_argument("--udp-port", type=int, default=random.randrange(20000, 60000, 2))
    parser.add_argument("--quick", action="store_true", help="fewer frames, a shorter flood")
    args = parser.parse_args()
    frames = args.frames or (1000 if args.quick else 8000)
    catalogue = Catalogue.load()
    read = read_costs(frames, args.udp_port, 0.25 if args.quick else 1.0)
    secoc = secoc_costs(catalogue, 1000 if args.quick else 5000)
    print(json.dumps({"read": read, "secoc": secoc}, indent=2))


if __name__ == "__main__":
    main()
