"""SocketCAN detection and vcan creation (pyroute2 netlink, no shelling out)."""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path


def kernel_has_can() -> tuple[bool, str]:
    """Can this kernel open a raw CAN socket? Returns (yes, why not)."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return False, "this Python has no AF_CAN (not Linux?)"
    try:
        sock = socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        if exc.errno == errno.EAFNOSUPPORT:
            return False, "the kernel has no CAN support (AF_CAN: address family not supported)"
        return False, f"cannot open a CAN socket: {exc}"
    sock.close()
    return True, ""


def link_exists(name: str) -> bool:
    return Path("/sys/class/net", name).exists()


def create_vcan(names: list[str]) -> tuple[bool, str]:
    """Create and bring up the missing vcan links; (ok, reason when not)."""
    missing = [n for n in names if not link_exists(n)]
    if not missing:
        return True, ""
    if os.geteuid() != 0:
        return False, f"{', '.join(missing)} missing and not running as root to create them"
    try:
        from pyroute2 import IPRoute
    except ImportError:
        return False, "pyroute2 is not installed"
    try:
        with IPRoute() as ipr:
            for name in missing:
                ipr.link("add", ifname=name, kind="vcan")
                index = ipr.link_lookup(ifname=name)[0]
                ipr.link("set", index=index, state="up")
    except Exception as exc:  # pyroute2 raises NetlinkError and friends
        return False, f"cannot create {', '.join(missing)}: {exc} (is the vcan module available?)"
    return True, ""
