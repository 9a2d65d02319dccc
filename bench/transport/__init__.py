"""Bus segments: which python-can bus carries the plant segment and which the vehicle segment.

A transport is a python-can interface plus one channel per segment:

* ``socketcan``: ``vcan0`` (plant) and ``vcan1`` (vehicle) by default, or real ``canX``;
* ``udp_multicast``: one IPv4 multicast group and port per segment, pinned to loopback;
* ``virtual``: python-can's in-process bus (tests within one process);
* ``config``: whatever python-can's own configuration says (``CAN_INTERFACE``,
  ``CAN_CHANNEL``, ``CAN_BITRATE``, or sections of its config file named after the segment);
* any other python-can interface name (``pcan``, ``kvaser``, ``slcan``, ...), with channels
  given per segment;
* ``auto``: socketcan when vcan0 / vcan1 exist or can be created, else udp_multicast.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import can

from bench.codec.catalogue import SEGMENTS
from bench.errors import BenchError
from bench.transport.receive_buffer import enlarge_receive_buffer
from bench.transport.udp_loopback import LoopbackMulticastBus
from bench.transport.vcan import create_vcan, kernel_has_can, link_exists

DEFAULT_VCAN = {"plant": "vcan0", "vehicle": "vcan1"}
DEFAULT_GROUPS = {"plant": "239.74.163.10", "vehicle": "239.74.163.11"}
DEFAULT_UDP_PORT = 43113  # plant segment; the vehicle segment uses the next port
DEFAULT_UDP_INTERFACE = "127.0.0.1"
SPECIAL = ("auto", "config", "udp_multicast", "virtual")

log = logging.getLogger(__name__)


class TransportError(BenchError, RuntimeError):
    """A bus cannot be opened or a transport cannot be chosen; the message is for the user."""


@dataclass(frozen=True)
class BusSpec:
    """How to open one segment's bus."""

    interface: str
    channel: str | None
    options: Mapping[str, Any] = field(default_factory=dict)

    def describe(self) -> str:
        extra = ", ".join(f"{k}={v}" for k, v in self.options.items() if k != "segment")
        return f"{self.interface} {self.channel or '(from config)'}" + (
            f" ({extra})" if extra else ""
        )


@dataclass(frozen=True)
class Transport:
    """The chosen transport: one :class:`BusSpec` per segment, and why it was chosen."""

    name: str
    segments: Mapping[str, BusSpec]
    reason: str = ""

    def open(self, segment: str) -> can.BusABC:
        """Open ``segment``'s bus; any failure becomes one clear :class:`TransportError`."""
        spec = self.segments.get(segment)
        if spec is None:
            raise TransportError(f"transport {self.name} has no {segment} segment")
        try:
            return _open(spec, segment)
        except TransportError:
            raise
        except Exception as exc:  # python-can raises many kinds (CanError, OSError, ValueError)
            detail = str(exc) or type(exc).__name__
            if exc.__cause__ is not None and str(exc.__cause__):
                detail += f": {exc.__cause__}"
            raise TransportError(
                f"cannot open the {segment} segment on {spec.describe()}: {detail}"
            ) from exc

    def cli_args(self) -> list[str]:
        """Arguments that make a child process open exactly these buses."""
        args = ["--transport", self.name]
        for segment in SEGMENTS:
            spec = self.segments.get(segment)
            if spec is not None and spec.channel is not None:
                args += [f"--{segment}-channel", spec.channel]
        first = self.segments.get("plant") or next(iter(self.segments.values()))
        if self.name == "udp_multicast":
            args += ["--udp-port", str(first.options["port"])]
            args += ["--udp-interface", str(first.options["interface_address"])]
        if "bitrate" in first.options:
            args += ["--bitrate", str(first.options["bitrate"])]
        return args


def select_transport(
    name: str | None = None,
    *,
    plant_channel: str | None = None,
    vehicle_channel: str | None = None,
    udp_port: int | None = None,
    udp_interface: str | None = None,
    bitrate: int | None = None,
    create_links: bool = True,
) -> Transport:
    """Resolve a transport name (default ``$BENCH_TRANSPORT`` or ``auto``) into bus specs."""
    name = name or os.environ.get("BENCH_TRANSPORT") or "auto"
    channels = {"plant": plant_channel, "vehicle": vehicle_channel}
    if name == "auto":
        return _auto(channels, udp_port, udp_interface, bitrate, create_links)
    if name == "udp_multicast":
        return _udp(channels, udp_port, udp_interface, reason="requested")
    if name == "virtual":
        segs = {s: BusSpec("virtual", channels[s] or f"bench-{s}") for s in SEGMENTS}
        return Transport("virtual", segs, "requested")
    if name == "config":
        segs = {s: BusSpec("config", channels[s], _bitrate(bitrate)) for s in SEGMENTS}
        return Transport("config", segs, "python-can configuration")
    if name not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(set(can.interfaces.VALID_INTERFACES) | set(SPECIAL)))
        raise TransportError(f"unknown transport or python-can interface {name!r} (known: {known})")
    if name == "socketcan":
        channels = {s: channels[s] or DEFAULT_VCAN[s] for s in SEGMENTS}
    missing = [s for s in SEGMENTS if channels[s] is None]
    if missing:
        raise TransportError(
            f"interface {name} needs a channel per segment: give "
            + " and ".join(f"--{s}-channel" for s in missing)
        )
    segs = {s: BusSpec(name, channels[s], _bitrate(bitrate)) for s in SEGMENTS}
    return Transport(name, segs, "requested")


def _bitrate(bitrate: int | None) -> dict[str, Any]:
    return {} if bitrate is None else {"bitrate": int(bitrate)}


def _udp(
    channels: Mapping[str, str | None],
    port: int | None,
    interface: str | None,
    reason: str,
) -> Transport:
    port = int(port or os.environ.get("BENCH_UDP_PORT") or DEFAULT_UDP_PORT)
    if not 1024 <= port <= 65534:
        raise TransportError(f"udp port {port} out of range 1024..65534")
    interface = interface or os.environ.get("BENCH_UDP_INTERFACE") or DEFAULT_UDP_INTERFACE
    segs = {
        s: BusSpec(
            "udp_multicast",
            channels[s] or DEFAULT_GROUPS[s],
            {"port": port + i, "interface_address": interface},
        )
        for i, s in enumerate(SEGMENTS)
    }
    return Transport("udp_multicast", segs, reason)


def _auto(
    channels: Mapping[str, str | None],
    udp_port: int | None,
    udp_interface: str | None,
    bitrate: int | None,
    create_links: bool,
) -> Transport:
    names = {s: channels[s] or DEFAULT_VCAN[s] for s in SEGMENTS}
    has_can, why = kernel_has_can()
    if has_can:
        if all(link_exists(n) for n in names.values()):
            segs = {s: BusSpec("socketcan", names[s], _bitrate(bitrate)) for s in SEGMENTS}
            return Transport("socketcan", segs, f"{names['plant']} and {names['vehicle']} exist")
        if create_links:
            ok, why = create_vcan(list(names.values()))
            if ok:
                segs = {s: BusSpec("socketcan", names[s], _bitrate(bitrate)) for s in SEGMENTS}
                return Transport("socketcan", segs, "created vcan links with pyroute2")
        else:
            why = "vcan links missing"
    return _udp({s: None for s in SEGMENTS}, udp_port, udp_interface, reason=f"no vcan: {why}")


def _open(spec: BusSpec, segment: str) -> can.BusABC:
    options = dict(spec.options)
    if spec.interface == "udp_multicast":
        return LoopbackMulticastBus(channel=spec.channel, segment=segment, **options)
    if spec.interface == "config":
        config_kwargs: dict[str, Any] = dict(options)
        if spec.channel is not None:
            config_kwargs["channel"] = spec.channel
        context = str(options.pop("context", segment))
        config_kwargs.pop("context", None)
        try:
            config = can.util.load_config(context=context)
        except can.CanInterfaceNotImplementedError:
            config = {}
        if not config.get("interface"):
            raise TransportError(
                f"python-can configuration names no interface for the {segment} segment "
                f"(set CAN_INTERFACE, or an interface in a [{context}] section of ~/.canrc)"
            )
        return _sized(can.Bus(config_context=context, **config_kwargs), segment)
    if spec.interface == "socketcan" and not link_exists(str(spec.channel)):
        has_can, why = kernel_has_can()
        raise TransportError(
            f"cannot open the {segment} segment: no SocketCAN interface {spec.channel}"
            + ("" if has_can else f" ({why})")
        )
    return _sized(can.Bus(interface=spec.interface, channel=spec.channel, **options), segment)


def _sized(bus: can.BusABC, segment: str) -> can.BusABC:
    """A bus on a socket of ours (socketcan's) gets our nodes' receive buffer."""
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket):
        try:
            enlarge_receive_buffer(sock)
        except OSError as exc:  # the bus works with the default buffer
            log.warning("the %s segment keeps its default receive buffer: %s", segment, exc)
    return bus
