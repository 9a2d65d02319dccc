"""python-can's ``udp_multicast`` bus, kept on one host and deaf to its own frames.

Two things the stock interface does that a bench on a shared machine must not:

* it joins and sends on the default-route interface, so frames leave the machine (here they
  went out of ``eth0``); we pin sending and membership to the loopback address;
* multicast loopback hands every sender its own frames back; real CAN controllers and
  SocketCAN do not, so we tag each sent frame with a per-bus token and drop it on receipt.

Linux also delivers to a socket bound to ``INADDR_ANY`` every group joined by anyone on the
host on that port; ``IP_MULTICAST_ALL = 0`` turns that off so segments never mix.
"""

from __future__ import annotations

import contextlib
import os
import socket
import struct
import time
import uuid
from socket import MSG_DONTWAIT
from typing import Any

import can
import msgpack
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message

from bench.transport.receive_buffer import enlarge_receive_buffer

IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@ll")
#: What :meth:`LoopbackMulticastBus.read_nowait` returns for a datagram that is not a CAN
#: frame (anyone can send anything to a multicast group).
UNDECODABLE = object()


class LoopbackMulticastBus(UdpMulticastBus):
    """A ``udp_multicast`` bus on ``interface_address`` (loopback by default), IPv4 only."""

    def __init__(
        self,
        channel: str,
        port: int,
        interface_address: str = "127.0.0.1",
        segment: str | None = None,
        **kwargs: Any,
    ) -> None:
        kwargs.setdefault("fd", False)
        super().__init__(channel=channel, port=port, hop_limit=1, **kwargs)
        self._pin(channel, interface_address)
        self._token = f"{os.getpid()}:{uuid.uuid4().hex[:12]}"
        self._segment = segment or channel
        self.channel_info = f"udp_multicast {channel}:{port} via {interface_address}"

    def _pin(self, group: str, interface_address: str) -> None:
        sock: socket.socket = self._multicast._socket
        if sock.family != socket.AF_INET:
            raise can.CanInitializationError("LoopbackMulticastBus needs an IPv4 group")
        group_bin = socket.inet_aton(group)
        local = socket.inet_aton(interface_address)
        # membership on the default interface may not exist (no route): fine
        with contextlib.suppress(OSError):
            sock.setsockopt(
                socket.IPPROTO_IP,
                socket.IP_DROP_MEMBERSHIP,
                group_bin + struct.pack("@I", socket.INADDR_ANY),
            )
        try:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, local)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, group_bin + local)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
            enlarge_receive_buffer(sock)
        except OSError as exc:
            self.shutdown()
            raise can.CanInitializationError(
                f"cannot pin multicast group {group} to {interface_address}: {exc}"
            ) from exc

    def send_repeatedly(self, msg: can.Message, count: int) -> int:
        """Send ``msg`` ``count`` times as fast as the socket takes it (packed once: a flood
        for robustness tests); returns how many the kernel accepted."""
        msg.channel = self._token
        data = pack_message(msg)
        sock, destination = self._multicast._socket, self._multicast._send_destination
        sent = 0
        for _ in range(count):
            try:
                sock.sendto(data, destination)
            except OSError:
                continue
            sent += 1
        return sent

    def read_nowait(self) -> tuple[float, int, bytes] | object | None:
        """The next foreign frame as ``(kernel time stamp, identifier, payload)`` without
        waiting: None when the socket is empty, :data:`UNDECODABLE` for a datagram that is
        not a classic CAN data frame. The fast path of the nodes' receive loop: a third of
        the cost of ``recv`` (no Message object), and garbage never raises (python-can's
        ``recv`` raises on a datagram it cannot unpack)."""
        multicast = self._multicast
        sock = multicast._socket
        while True:
            try:
                data, ancillary, _flags, _addr = sock.recvmsg(
                    multicast.max_buffer, multicast.received_ancillary_buffer_size, MSG_DONTWAIT
                )
            except (BlockingIOError, InterruptedError):
                return None
            try:
                fields = msgpack.unpackb(data, raw=False)
                if fields.get("channel") == self._token:
                    continue
                frame_id, payload = fields["arbitration_id"], fields["data"]
                if (
                    fields.get("is_error_frame")
                    or fields.get("is_remote_frame")
                    or fields.get("is_fd")
                    or not isinstance(frame_id, int)
                    or not 0 <= frame_id < 1 << 29
                    or not isinstance(payload, bytes | bytearray)
                    or len(payload) > 8
                ):
                    return UNDECODABLE
            except Exception:  # not msgpack, not a dict, missing fields: not ours to parse
                return UNDECODABLE
            stamp = None
            for level, kind, cmsg in ancillary:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    seconds, nanoseconds = _TIMESPEC.unpack_from(cmsg)
                    stamp = seconds + nanoseconds * 1e-9
            return (time.time() if stamp is None else stamp), frame_id, bytes(payload)

    def kernel_drops(self) -> int | None:
        """Datagrams the kernel dropped because this socket's buffer was full (from
        /proc/net/udp; None where that is not available)."""
        try:
            inode = os.fstat(self._multicast._socket.fileno()).st_ino
            with open("/proc/net/udp") as table:
                for line in table:
                    fields = line.split()
                    if len(fields) > 12 and fields[9] == str(inode):
                        return int(fields[-1])
        except (OSError, ValueError):
            return None
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        channel = msg.channel
        msg.channel = self._token
        try:
            super().send(msg, timeout)
        finally:
            msg.channel = channel

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg, filtered = super()._recv_internal(remaining)
            if msg is None:
                return None, False
            if msg.channel != self._token:
                msg.channel = self._segment
                return msg, filtered
            # an own frame: skip it and read on (without waiting once the deadline has
            # passed). "Nothing" must mean the socket is empty: a node that sends a burst
            # finds its own frames queued in front of others, and taking them for the end
            # of the queue left a growing backlog behind (frames read ever later)
