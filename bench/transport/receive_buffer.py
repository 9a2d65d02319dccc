"""The receive buffer of a bus's socket, enlarged so that a node that stalls loses no frame.

A socket's default buffer (net.core.rmem_default, about 210 kB) holds some 250 UDP
datagrams or 250-300 SocketCAN frames: 0.1-0.2 s of a busy segment. A node descheduled for
longer (a loaded machine, an emulated CPU) lost most of its frames to the kernel. Above
net.core.rmem_max the kernel allows the size only to a process with CAP_NET_ADMIN; without
it the socket keeps the largest it was allowed.
"""

from __future__ import annotations

import contextlib
import socket

SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)

#: asked for: at 2 kB of kernel memory per frame, about a second of a busy segment
RECEIVE_BUFFER = 4 * 1024 * 1024


def enlarge_receive_buffer(sock: socket.socket, size: int = RECEIVE_BUFFER) -> int:
    """Ask for a ``size`` byte receive buffer (forced past rmem_max where permitted);
    returns what the kernel granted (which it reports doubled, for its bookkeeping)."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    if sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) < size:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, size)
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
