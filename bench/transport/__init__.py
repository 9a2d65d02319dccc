"""Bus segments: which python-can bus carries each segment of the DBC (the bench's: plant
and vehicle).

A transport is a python-can interface plus one channel per segment; the defaults go by the
segment's place in the DBC (the first, the plant, gets the first of each):

* ``socketcan``: ``vcan0``, ``vcan1``, ... by default, or real ``canX``;
* ``udp_multicast``: one IPv4 multicast group and port per segment, pinned to loopback;
* ``virtual``: python-can's in-process bus (tests within one process);
* ``config``: whatever python-can's own configuration says (``CAN_INTERFACE``,
  ``CAN_CHANNEL``, ``CAN_BITRATE``, or sections of its config file named after the segment);
* any other python-can interface name (``pcan``, ``kvaser``, ``slcan``, ...), with channels
  given per segment;
* ``auto``: socketcan when the vcan links exist or can be created, else udp_multicast.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from bench.errors import BenchError
from bench.transport.receive_buffer import enlarge_receive_buffer
from bench.transport.udp_loopback import LoopbackMulticastBus
from bench.transport.vcan import create_vcan, kernel_has_can, link_exists

DEFAULT_UDP_PORT = 43113  # the first segment's; the next segment uses the next port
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
        for segment, spec in self.segments.items():
            if spec.channel is not None:
                args += ["--segment-channel", f"{segment}={spec.channel}"]
        first = next(iter(self.segments.values()))
        if self.name == "udp_multicast":
            args += ["--udp-port", str(first.options["port"])]
            args += ["--udp-interface", str(first.options["interface_address"])]
        if "bitrate" in first.options:
            args += ["--bitrate", str(first.options["bitrate"])]
        return args


def vcan_links(channels: Mapping[str, str | None]) -> dict[str, str]:
    """Each segment's SocketCAN link (``channels``: every segment, in DBC order, with the
    channel given for it or None): the given one, else ``vcan0``, ``vcan1``, ... by its
    place."""
    return {s: c or f"vcan{i}" for i, (s, c) in enumerate(channels.items())}


def select_transport(
    name: str | None,
    segments: Sequence[str],
    *,
    channels: Mapping[str, str] | None = None,
    udp_port: int | None = None,
    udp_interface: str | None = None,
    bitrate: int | None = None,
    create_links: bool = True,
) -> Transport:
    """Resolve a transport name (default ``$BENCH_TRANSPORT`` or ``auto``) into a bus spec
    per segment (``segments``: the catalogue's); ``channels``: a channel for some of them."""
    name = name or os.environ.get("BENCH_TRANSPORT") or "auto"
    unknown = sorted(set(channels or {}) - set(segments))
    if unknown:
        raise TransportError(
            f"no segment {unknown[0]!r} in the DBC (its segments: {', '.join(segments)})"
        )
    given: dict[str, str | None] = {s: (channels or {}).get(s) for s in segments}
    if name == "auto":
        return _auto(given, udp_port, udp_interface, bitrate, create_links)
    if name == "udp_multicast":
        return _udp(given, udp_port, udp_interface, reason="requested")
    if name == "virtual":
        segs = {s: BusSpec("virtual", c or f"bench-{s}") for s, c in given.items()}
        return Transport("virtual", segs, "requested")
    if name == "config":
        segs = {s: BusSpec("config", c, _bitrate(bitrate)) for s, c in given.items()}
        return Transport("config", segs, "python-can configuration")
    if name not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(set(can.interfaces.VALID_INTERFACES) | set(SPECIAL)))
        raise TransportError(f"unknown transport or python-can interface {name!r} (known: {known})")
    if name == "socketcan":
        given.update(vcan_links(given))
    missing = [s for s, c in given.items() if c is None]
    if missing:
        raise TransportError(
            f"interface {name} needs a channel per segment: give "
            + " and ".join(f"--segment-channel {s}=CHANNEL" for s in missing)
        )
    segs = {s: BusSpec(name, str(c), _bitrate(bitrate)) for s, c in given.items()}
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
    last = port + len(channels) - 1  # a port per segment
    if not 1024 <= port <= last <= 65535:
        raise TransportError(f"udp ports {port}..{last} out of range 1024..65535")
    interface = interface or os.environ.get("BENCH_UDP_INTERFACE") or DEFAULT_UDP_INTERFACE
    segs = {
        s: BusSpec(
            "udp_multicast",
            c or f"239.74.163.{10 + i}",
            {"port": port + i, "interface_address": interface},
        )
        for i, (s, c) in enumerate(channels.items())
    }
    return Transport("udp_multicast", segs, reason)


def _auto(
    channels: Mapping[str, str | None],
    udp_port: int | None,
    udp_interface: str | None,
    bitrate: int | None,
    create_links: bool,
) -> Transport:
    names = vcan_links(channels)
    has_can, why = kernel_has_can()
    if has_can:
        segs = {s: BusSpec("socketcan", n, _bitrate(bitrate)) for s, n in names.items()}
        if all(link_exists(n) for n in names.values()):
            return Transport("socketcan", segs, f"{' and '.join(names.values())} exist")
        if create_links:
            ok, why = create_vcan(list(names.values()))
            if ok:
                return Transport("socketcan", segs, "created vcan links with pyroute2")
        else:
            why = "vcan links missing"
    nothing = dict.fromkeys(channels)
    return _udp(nothing, udp_port, udp_interface, reason=f"no vcan: {why}")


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
