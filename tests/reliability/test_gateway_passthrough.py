"""What the gateway makes of a malformed flood, frame by frame (pure: the impairment model).

The gateway forwards every frame of a routed message (AxleSpeed plant -> vehicle). With
signal noise on (C1), a frame it can read is re-encoded with noise and a fresh CRC; one it
cannot "is passed on untouched: the receiver will reject it". Checked on the gateway's
plant flood from tests/support/flood.py: every routed frame comes out once; malformed frames
byte for byte; good frames still good, with their own counter.
"""

from __future__ import annotations

import pytest

from bench.codec import Catalogue, Receiver
from bench.gateway.impairment import ImpairmentModel
from bench.scenario import load_scenario
from tests.support.flood import make_flood

CATALOGUE = Catalogue.load()


def _verdict(frame_id: int, data: bytes) -> str:
    """The stateless bucket of a frame for a fresh receiver of its message."""
    receiver = Receiver(CATALOGUE, [CATALOGUE.by_id[frame_id].name])
    receiver.decode(frame_id, data, 0.0)
    return next(k for k, n in receiver.counts().items() if n and k != "received")


@pytest.fixture(scope="module")
def forwarded() -> list[tuple[str, int, bytes, bytes, str]]:
    """(label, id, frame in, frame out, verdict on the frame in) of every routed frame."""
    flood = make_flood(CATALOGUE, "Gateway", "plant", 30_000, seed=2)
    model = ImpairmentModel(CATALOGUE, load_scenario("C1").gateway, seed=0)
    out = []
    for i, ((frame_id, data), label) in enumerate(zip(flood.frames, flood.labels, strict=True)):
        copies = model.process("plant", frame_id, data, i * 5e-5)
        if ("plant", frame_id) not in model.streams:
            assert copies == []
            continue
        assert len(copies) == 1  # C1: no loss, no duplication
        (_, target, fid, payload) = copies[0]
        assert (target, fid) == ("vehicle", frame_id)
        out.append((label, frame_id, data, payload, _verdict(frame_id, data)))
    return out


def test_every_routed_frame_is_forwarded_unreadable_ones_untouched(forwarded) -> None:
    verdicts = {v for *_, v in forwarded}
    assert {"accepted", "rejected_wrong_dlc", "rejected_crc_failure"} <= verdicts
    for label, frame_id, data, payload, verdict in forwarded:
        if verdict in ("rejected_wrong_dlc", "rejected_crc_failure"):
            assert payload == data, (label, data.hex(), payload.hex())
        elif verdict == "accepted":
            # re-encoded with noise: still good, same alive counter
            assert _verdict(frame_id, payload) == "accepted", (label, payload.hex())
            assert payload[1] & 0x0F == data[1] & 0x0F


def test_out_of_range_frames_are_not_repaired_into_range(forwarded) -> None:
    beyond = [f for f in forwarded if f[4] == "rejected_out_of_range"]
    assert len(beyond) > 1000
    laundered = [f for f in beyond if _verdict(f[1], f[3]) != "rejected_out_of_range"]
    assert laundered == [], f"{len(laundered)} of {len(beyond)} out-of-range frames accepted"
