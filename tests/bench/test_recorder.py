"""The recorder's time order: frames of different senders reach its socket slightly out of
their kernel stamps' order, and its files must still never go back in time."""

from __future__ import annotations

import itertools
import math
import random
from pathlib import Path

import can

from bench.recorder import RecorderHost, SegmentWriters, TimeOrder, in_time_order, last_stamp

from ..conftest import SEGMENTS

TICK = 0.010


def _stamps(path: Path) -> list[float]:
    return [m.timestamp for m in can.LogReader(str(path))]


def _shuffled_traffic(seed: int, n: int, disorder: float) -> list[tuple[float, int]]:
    """(stamp, frame_id) on a 1 ms grid in the order a socket might hand them over: each
    frame up to ``disorder`` seconds behind its stamp."""
    rng = random.Random(seed)
    stamps = [1000.0 + 0.001 * k + 1e-6 * rng.random() for k in range(n)]
    arrival = sorted(range(n), key=lambda k: stamps[k] + disorder * rng.random())
    return [(stamps[k], 0x100 + k % 7) for k in arrival]


def test_time_order_sorts_within_its_window_and_counts_what_comes_later() -> None:
    order = TimeOrder(window=0.010)
    for stamp in (1.000, 1.004, 1.002, 1.001):
        order.push(stamp, 1, b"")
    assert order.pop_ready() == []  # nothing yet 10 ms behind the newest
    order.push(1.013, 1, b"")
    assert [s for s, _, _ in order.pop_ready()] == [1.000, 1.001, 1.002]
    order.push(1.0005, 2, b"\x01")  # behind what is written: too late for its place
    assert order.late == 1
    order.push(1.003, 3, b"")  # still in time
    rest = order.drain()
    assert [s for s, _, _ in rest] == [1.002, 1.003, 1.004, 1.013]  # the late one at 1.002
    assert [i for _, i, _ in rest] == [2, 3, 1, 1]
    assert len(order) == 0


def test_time_order_holds_at_most_its_limit() -> None:
    order = TimeOrder(window=100.0, limit=5)
    for k in range(8):
        order.push(float(k), k, b"")
    out = order.pop_ready()
    assert [i for _, i, _ in out] == [0, 1, 2]
    assert len(order) == 5


def test_time_order_goes_by_the_clock_when_the_socket_is_empty() -> None:
    order = TimeOrder(window=0.020)
    order.push(5.000, 1, b"")
    assert order.pop_ready() == []
    assert order.pop_ready(now=5.010) == []
    assert [i for _, i, _ in order.pop_ready(now=5.021)] == [1]


def _play(host: RecorderHost, traffic: list[tuple[float, int]], per_tick: int) -> None:
    """Hand ``traffic`` to the host ``per_tick`` frames a tick, stepping it as the runner
    does (tick times on the same clock as the stamps)."""
    now = traffic[0][0]
    for start in range(0, len(traffic), per_tick):
        for stamp, frame_id in traffic[start : start + per_tick]:
            host.receive("plant", frame_id, bytes([frame_id & 0xFF]), stamp)
            host.receive("vehicle", frame_id, b"", stamp + 0.0001)
        now += TICK
        host.step(now)


def test_recorder_files_are_in_time_order_with_every_stamp_kept(tmp_path: Path) -> None:
    traffic = _shuffled_traffic(seed=3, n=3000, disorder=0.005)
    assert sum(b < a for (a, _), (b, _) in itertools.pairwise(traffic)) > 500
    host = RecorderHost(SegmentWriters(tmp_path, SEGMENTS), SEGMENTS, offset=0.0)
    _play(host, traffic, per_tick=10)
    host.close()
    want = sorted(stamp for stamp, _ in traffic)
    for segment, shift in (("plant", 0.0), ("vehicle", 0.0001)):
        got = _stamps(tmp_path / f"{segment}.log")
        assert all(b >= a for a, b in itertools.pairwise(got)), segment
        assert got == [round(s + shift, 6) for s in want]  # candump keeps microseconds
        blf = [m.timestamp for m in can.BLFReader(str(tmp_path / f"{segment}.blf"))]
        assert all(b >= a for a, b in itertools.pairwise(blf)), segment
        assert len(blf) == len(want)
    assert host.stats()["late"] == {"plant": 0, "vehicle": 0}
    assert host.stats()["frames"] == {"plant": 3000, "vehicle": 3000}


def test_a_frame_later_than_the_window_is_counted_and_written_in_order(
    tmp_path: Path,
) -> None:
    host = RecorderHost(
        SegmentWriters(tmp_path, SEGMENTS, blf=False), SEGMENTS, window=0.020, offset=0.0
    )
    for k in range(100):
        host.receive("plant", 0x110, b"", 10.0 + 0.001 * k)
        host.step(10.0 + 0.001 * k)
    host.receive("plant", 0x111, b"", 10.0)  # 99 ms late: its place is long written
    host.close()
    frames = list(can.LogReader(str(tmp_path / "plant.log")))
    stamps = [m.timestamp for m in frames]
    assert all(b >= a for a, b in itertools.pairwise(stamps))
    assert len(frames) == 101 and sum(m.arbitration_id == 0x111 for m in frames) == 1
    assert host.stats()["late"]["plant"] == 1


def test_the_log_is_on_disk_by_the_clock_once_traffic_stops(tmp_path: Path) -> None:
    """The candump log must be readable up to shortly before a kill: a quiet segment's last
    frames may not wait in the buffer for frames that never come."""
    host = RecorderHost(SegmentWriters(tmp_path, SEGMENTS, blf=False), SEGMENTS, offset=0.0)
    for k in range(50):
        host.receive("plant", 0x110, b"", 20.0 + 0.002 * k)
    now = 20.1
    for _ in range(8):  # 80 ms of quiet ticks: past the window and a flush
        now += TICK
        host.step(now)
    assert len(_stamps(tmp_path / "plant.log")) == 50  # without close()


def test_an_appended_log_carries_on_from_its_last_line(tmp_path: Path) -> None:
    first = RecorderHost(SegmentWriters(tmp_path, SEGMENTS, blf=False), SEGMENTS, offset=0.0)
    first.receive("plant", 0x110, b"", 30.0)
    first.close()
    assert last_stamp(tmp_path / "plant.log") == 30.0
    assert last_stamp(tmp_path / "nothing.log") == -math.inf
    again = RecorderHost(
        SegmentWriters(tmp_path, SEGMENTS, blf=False, append=True), SEGMENTS, offset=0.0
    )
    again.receive("plant", 0x110, b"", 29.5)  # a clock that went back across the restart
    again.receive("plant", 0x110, b"", 30.5)
    again.close()
    assert _stamps(tmp_path / "plant.log") == [30.0, 30.0, 30.5]
    assert again.stats()["late"]["plant"] == 1


class _Memory:
    """The writers' interface, in memory (the lock-step's own keeps the frames the same
    way): each segment's frames in the order written."""

    def __init__(self) -> None:
        self.resumed_at = dict.fromkeys(SEGMENTS, -math.inf)
        self.frames = {s: [] for s in SEGMENTS}

    def write(self, segment, frames) -> None:
        self.frames[segment].extend(frames)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def _recorded(items, at_once: bool, limit: int | None = None, offset=0.0, resumed=-math.inf):
    """The frames a recorder writes of ``items`` and its late count: received one by one,
    or (``at_once``) handed over as a whole segment."""
    memory = _Memory()
    memory.resumed_at["plant"] = resumed
    host = RecorderHost(lambda: memory, SEGMENTS, offset=offset)
    if limit is not None:
        host._order["plant"].limit = limit
    if at_once:
        host.record("plant", items)
    else:
        for stamp, fid, data in items:
            host.receive("plant", fid, data, stamp)
    host.close()
    assert host.stats()["frames"]["plant"] == len(items)
    return memory.frames["plant"], host.stats()["late"]["plant"]


def _one_by_one(items, *args):
    return _recorded(items, False, *args)


def _at_once(items, *args):
    return _recorded(items, True, *args)


def test_a_whole_segment_at_once_is_written_as_frame_by_frame() -> None:
    """RecorderHost.record (a simulated run's frames after it) sorts where that gives the
    order of receiving them one by one, and otherwise receives them one by one: the same
    files and the same late count either way."""
    rng = random.Random(5)
    in_order = [(1.0 + 0.001 * (k // 3), k % 7, bytes([k & 0xFF])) for k in range(3000)]
    shuffled = [(s, fid, bytes([fid & 0xFF])) for s, fid in _shuffled_traffic(4, 3000, 0.005)]
    # a few frames far behind their neighbours: late for the recorder, written at the floor
    stragglers = list(in_order)
    for k in rng.sample(range(100, 3000), 5):
        stamp, fid, data = stragglers[k]
        stragglers[k] = (stamp - 0.5, fid, data)
    # (frames, the most the order holds): with a small limit it writes as it goes, so that
    # stragglers come after later frames were written (late), or frames within the window
    # are pushed out early (late too)
    cases = {
        "in order": (in_order, None),
        "shuffled": (shuffled, None),
        "stragglers": (stragglers, 100),
        "crowded": (shuffled, 3),
    }
    lates = {}
    for name, (items, limit) in cases.items():
        expected, lates[name] = _one_by_one(items, limit)
        assert len(expected) == len(items)
        assert _at_once(items, limit) == (expected, lates[name]), name
        assert [s for s, _, _ in expected] == sorted(s for s, _, _ in expected), name
    assert lates["in order"] == lates["shuffled"] == 0
    assert lates["stragglers"] == 5 and lates["crowded"] > 0
    # on the epoch clock (an offset), and appended to a log that ends within the frames
    for offset, resumed in ((1e9, -math.inf), (0.0, 1001.0)):
        expected = _one_by_one(shuffled, None, offset, resumed)
        assert _at_once(shuffled, None, offset, resumed) == expected
    assert expected[1] > 0  # those before the appended log's end were late


def test_in_time_order_says_when_sorting_is_not_the_recorders_order() -> None:
    assert in_time_order([]) == []
    assert in_time_order([(1.0, 1, b""), (1.0, 2, b""), (0.995, 3, b"")], window=0.02) == [
        (0.995, 3, b""),
        (1.0, 1, b""),
        (1.0, 2, b""),
    ]  # equal stamps keep their order, as the recorder's sequence numbers do
    assert in_time_order([(1.0, 1, b""), (0.9, 2, b"")], window=0.02) is None  # late
    assert in_time_order([(1.0, k, b"") for k in range(4)], window=0.02, limit=4) is None
