"""Transports: choice, isolation of segments, own-echo filtering, loopback only, clear errors."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from bench.transport import TransportError, select_transport
from bench.transport.receive_buffer import RECEIVE_BUFFER
from bench.transport.vcan import kernel_has_can, link_exists

from .conftest import REPO, SEGMENTS, vcan_available, wait_until


def _msg(i: int) -> can.Message:
    return can.Message(arbitration_id=0x705, data=bytes([i] * 8), is_extended_id=False)


def _drain(bus: can.BusABC, timeout: float = 0.3) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout)) is not None:
        out.append(msg)
        timeout = 0.05
    return out


def _wait_heard(witness: can.BusABC, first_byte: int, timeout: float = 5.0) -> None:
    """Read ``witness`` until a frame whose first byte is ``first_byte`` arrives. Loopback
    delivers a multicast datagram to every member socket at once: then the other buses of
    the segment have it queued too."""
    heard = []

    def arrived() -> bool:
        while (item := witness.read_nowait()) is not None:
            heard.append(isinstance(item, tuple) and item[2][:1] == bytes([first_byte]))
        return any(heard)

    wait_until(arrived, timeout, f"frame {first_byte} on the segment")


def test_auto_explains_its_choice(udp_port: int) -> None:
    transport = select_transport("auto", SEGMENTS, udp_port=udp_port, create_links=False)
    if vcan_available():
        assert transport.name == "socketcan"
    else:
        assert transport.name == "udp_multicast"
        assert transport.reason.startswith("no vcan")
        assert transport.segments["plant"].options["port"] == udp_port
        assert transport.segments["vehicle"].options["port"] == udp_port + 1


def test_udp_drops_own_frames_and_keeps_segments_apart(udp_port: int) -> None:
    transport = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port)
    plant_a, plant_b = transport.open("plant"), transport.open("plant")
    vehicle = transport.open("vehicle")
    try:
        for i in range(5):
            plant_a.send(_msg(i))
        got_b = _drain(plant_b)
        assert [m.data[0] for m in got_b] == [0, 1, 2, 3, 4]
        assert all(m.channel == "plant" for m in got_b)
        assert _drain(plant_a, 0.1) == []  # its own frames never come back
        assert _drain(vehicle, 0.1) == []  # the other segment hears nothing
    finally:
        for bus in (plant_a, plant_b, vehicle):
            bus.shutdown()


def test_own_frames_in_front_never_hide_the_others(udp_port: int) -> None:
    """A non-blocking read skips any number of own frames queued ahead of a foreign one
    (a node's burst of transmissions must not look like an empty socket)."""
    transport = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port)
    node, other = transport.open("plant"), transport.open("plant")
    witness = transport.open("plant")
    try:
        for i in range(20):
            node.send(_msg(i))
        other.send(_msg(99))
        _wait_heard(witness, 99)
        got = node.recv(0.0)
        assert got is not None and got.data[0] == 99
        assert node.recv(0.0) is None
    finally:
        for bus in (node, other, witness):
            bus.shutdown()


def test_fast_read_is_recv_without_the_message_and_survives_garbage(udp_port: int) -> None:
    from bench.transport.udp_loopback import UNDECODABLE

    transport = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port)
    node, other = transport.open("plant"), transport.open("plant")
    witness = transport.open("plant")
    try:
        other.send(_msg(1))
        raw = other._multicast._socket  # what a rogue can put on the group: any datagram
        raw.sendto(b"\x93not a frame", other._multicast._send_destination)
        other.send(_msg(2))
        _wait_heard(witness, 2)
        first = node.read_nowait()
        assert first is not None and first[1:] == (0x705, bytes([1] * 8))
        assert abs(first[0] - time.time()) < 1.0  # the kernel's receive time (wall clock)
        assert node.read_nowait() is UNDECODABLE
        assert node.read_nowait()[1:] == (0x705, bytes([2] * 8))
        assert node.read_nowait() is None
        raw.sendto(b"\x93not a frame", other._multicast._send_destination)
        with pytest.raises(can.CanOperationError):  # python-can's own recv raises on it
            node.recv(1.0)
    finally:
        for bus in (node, other, witness):
            bus.shutdown()


def _tx_packets(interface: str) -> int:
    path = Path("/sys/class/net", interface, "statistics", "tx_packets")
    return int(path.read_text()) if path.exists() else 0


def test_udp_traffic_stays_on_loopback(udp_port: int) -> None:
    interfaces = [p.name for p in Path("/sys/class/net").iterdir() if p.name != "lo"]
    before = {i: _tx_packets(i) for i in interfaces}
    transport = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port)
    a, b = transport.open("plant"), transport.open("plant")
    try:
        for i in range(300):
            a.send(_msg(i % 256))
        assert len(_drain(b)) == 300
    finally:
        a.shutdown()
        b.shutdown()
    for interface in interfaces:  # background traffic allowed, our 300 frames not
        assert _tx_packets(interface) - before[interface] < 100, interface


def test_virtual_and_python_can_config(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bench-config-test")
    transport = select_transport("config", SEGMENTS)
    a, b = transport.open("vehicle"), transport.open("vehicle")
    try:
        a.send(_msg(7))
        assert _drain(b, 0.2)[0].data[0] == 7
    finally:
        a.shutdown()
        b.shutdown()


def test_config_without_interface_is_a_clear_error(monkeypatch, tmp_path) -> None:
    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/can.conf
    monkeypatch.chdir(tmp_path)
    with pytest.raises(TransportError, match="names no interface"):
        select_transport("config", SEGMENTS).open("plant")


def test_unknown_interface_is_a_clear_error() -> None:
    with pytest.raises(TransportError, match="unknown transport"):
        select_transport("nonsense", SEGMENTS)


def test_hardware_interface_needs_channels() -> None:
    with pytest.raises(TransportError, match="--segment-channel plant=CHANNEL"):
        select_transport("pcan", SEGMENTS, channels={"vehicle": "PCAN_USBBUS1"})


def test_a_channel_for_a_segment_the_dbc_has_not_is_a_clear_error() -> None:
    with pytest.raises(TransportError, match="no segment 'train' in the DBC"):
        select_transport("udp_multicast", SEGMENTS, channels={"train": "239.1.1.1"})


def test_every_segment_of_the_dbc_gets_a_bus_of_its_own() -> None:
    """Three segments: the defaults go on by the segment's place, for every transport."""
    three = ("plant", "vehicle", "train")
    udp = select_transport("udp_multicast", three, udp_port=45000)
    assert {s: (b.channel, b.options["port"]) for s, b in udp.segments.items()} == {
        "plant": ("239.74.163.10", 45000),
        "vehicle": ("239.74.163.11", 45001),
        "train": ("239.74.163.12", 45002),
    }
    can_ = select_transport("socketcan", three, channels={"train": "can7"})
    assert [b.channel for b in can_.segments.values()] == ["vcan0", "vcan1", "can7"]
    assert can_.cli_args().count("--segment-channel") == 3


@pytest.mark.skipif(kernel_has_can()[0] and link_exists("vcan0"), reason="vcan0 exists here")
def test_missing_socketcan_interface_is_a_clear_error() -> None:
    with pytest.raises(TransportError, match="vcan0"):
        select_transport("socketcan", SEGMENTS).open("plant")


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "bench", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_cli_bus_check_over_udp(udp_port: int) -> None:
    result = _bench("bus", "check", "--transport", "udp_multicast", "--udp-port", str(udp_port))
    assert result.returncode == 0, result.stderr
    assert "transport: udp_multicast" in result.stdout
    assert result.stdout.count("OK") == 2 and "latency median" in result.stdout


@pytest.mark.parametrize(
    "args",
    [
        ["--transport", "nonsense"],
        ["--transport", "pcan"],
        pytest.param(
            [
                "--transport",
                "socketcan",
                "--segment-channel",
                "plant=nosuchcan0",
                "--segment-channel",
                "vehicle=nosuchcan1",
            ],
            id="socketcan-missing",
        ),
    ],
)
def test_cli_bad_interface_one_line_no_traceback(args: list[str]) -> None:
    result = _bench("bus", "check", *args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert "Traceback" not in result.stderr


def test_cli_dbc_prints_catalogue_and_load() -> None:
    result = _bench("dbc")
    assert result.returncode == 0
    assert "AxleSpeed1" in result.stdout and "0x110" in result.stdout
    assert "% of 500 kbit/s" in result.stdout


@pytest.mark.vcan
def test_cli_bus_check_over_vcan() -> None:
    result = _bench("bus", "check", "--transport", "socketcan")
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.count("OK") == 2


@pytest.mark.vcan
def test_auto_prefers_vcan_when_present() -> None:
    transport = select_transport("auto", SEGMENTS)
    assert transport.name == "socketcan", transport.reason


def test_auto_in_a_hurry() -> None:
    start = time.monotonic()
    select_transport("auto", SEGMENTS, create_links=False)
    assert time.monotonic() - start < 2.0


@pytest.mark.vcan
def test_vcan_links_created_over_netlink_when_root() -> None:
    import os

    from pyroute2 import IPRoute

    from bench.transport.vcan import create_vcan

    if os.geteuid() != 0:
        pytest.skip("creating links needs root")
    names = ["vcanbench8", "vcanbench9"]
    try:
        ok, why = create_vcan(names)
        assert ok, why
        assert all(link_exists(n) for n in names)
        transport = select_transport(
            "auto",
            SEGMENTS,
            channels={"plant": names[0], "vehicle": names[1]},
            create_links=False,
        )
        assert transport.name == "socketcan"
        bus_a, bus_b = transport.open("plant"), transport.open("plant")
        try:
            bus_a.send(_msg(3))
            assert _drain(bus_b, 1.0)[0].data[0] == 3
        finally:
            bus_a.shutdown()
            bus_b.shutdown()
    finally:
        with IPRoute() as ipr:
            for name in names:
                for index in ipr.link_lookup(ifname=name):
                    ipr.link("del", index=index)


def _granted_at_least() -> int:
    """What the kernel must grant a bus's socket (it reports twice the size asked for):
    the size asked for where forcing it is permitted (root here and in the VM), else as
    much as net.core.rmem_max allows."""
    asked = RECEIVE_BUFFER
    if os.geteuid() != 0:
        asked = min(asked, int(Path("/proc/sys/net/core/rmem_max").read_text()))
    return 2 * asked


def _socket_of(bus: can.BusABC) -> socket.socket:
    sock = getattr(bus, "socket", None) or bus._multicast._socket  # socketcan's, or ours
    assert isinstance(sock, socket.socket)
    return sock


@pytest.mark.parametrize(
    "name", ["udp_multicast", pytest.param("socketcan", marks=pytest.mark.vcan)]
)
def test_every_bus_gets_a_receive_buffer_for_a_second_of_frames(name: str, udp_port: int) -> None:
    # the default (about 210 kB) held 0.1-0.2 s of a segment: a node descheduled for longer
    # lost most of its frames (the SocketCAN lane's emulated VM, under load)
    transport = select_transport(name, SEGMENTS, udp_port=udp_port)
    bus = transport.open("plant")
    try:
        granted = _socket_of(bus).getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    finally:
        bus.shutdown()
    assert granted >= _granted_at_least()
