"""``bench bus ...``: bus diagnostics."""

from __future__ import annotations

import argparse
import signal
import statistics
import threading
import time
from pathlib import Path

import can

from bench.codec import Catalogue, Encoder, Receiver
from bench.rig.attach import wait_for_run_end
from bench.runtime.process import (
    add_bus_arguments,
    fail,
    segment_channels,
    transport_from_args,
)
from bench.transport import TransportError, select_transport, vcan_links
from bench.transport.vcan import create_vcan, kernel_has_can

#: A real DBC message with no consumer on the bench: safe to inject for a check.
CHECK_MESSAGE = "DriverStatus"


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bus", help="bus diagnostics", description="Bus diagnostics.")
    sub = parser.add_subparsers(title="bus commands", dest="bus_command", metavar="COMMAND")
    check = sub.add_parser(
        "check",
        help="open both segments, send and receive a test frame on each",
        description="Open the plant and vehicle segments with the chosen transport, send "
        f"E2E-protected {CHECK_MESSAGE} frames from one bus handle and receive them on "
        "another; print the transport, the latency and the result. Exit 0 when both pass.",
    )
    add_bus_arguments(check)
    check.add_argument("--count", type=int, default=20, help="frames per segment (20)")
    check.add_argument("--timeout", type=float, default=1.0, help="seconds to wait per frame")
    check.set_defaults(func=run_check)
    flood = sub.add_parser(
        "flood",
        help="send frames as fast as the transport takes them: a rogue node",
        description="A rogue node for robustness tests: send one frame over and over, as "
        "fast as the transport accepts it, on one segment, then print the rate reached. "
        "The bench's nodes must keep their cycle times through it (frames they cannot "
        "take are shed and counted). Only ever on the bench's own segments.",
    )
    add_bus_arguments(flood)
    flood.add_argument("--segment", default="vehicle", help="a segment of the DBC (vehicle)")
    flood.add_argument("--duration", type=float, default=5.0, help="seconds (5)")
    flood.add_argument(
        "--id", type=lambda text: int(text, 0), default=0x7FF, help="frame ID (0x7FF)"
    )
    flood.add_argument("--dlc", type=int, default=8, choices=range(9), help="length (8)")
    flood.set_defaults(func=run_flood)
    setup = sub.add_parser(
        "setup",
        help="create the vcan links (vcan0, vcan1) if this process may, and say which "
        "transport auto picks",
        description="Create the bench's vcan links (pyroute2 netlink; needs root or "
        "CAN_NET_ADMIN and the vcan module) and report the transport 'auto' will choose. With "
        "--hold it then keeps running, so that a container holding the network namespace "
        "other containers share stays up; --status-file is written once the links are set.",
    )
    setup.add_argument(
        "--segment-channel",
        action="append",
        default=[],
        metavar="SEGMENT=CHANNEL",
        help="the vcan link of one segment (default vcan0, vcan1, ... in the DBC's order)",
    )
    setup.add_argument("--dbc", type=Path, help="message catalogue (default dbc/bench.dbc)")
    setup.add_argument("--hold", action="store_true", help="keep running until SIGTERM")
    setup.add_argument(
        "--until-run-ends",
        type=Path,
        metavar="RUNS",
        help="with --hold: also end once a bench run attached through RUNS has ended (the "
        "compose rig's bus service, so that every service ends with the run)",
    )
    setup.add_argument("--status-file", type=Path, help="write the chosen transport here")
    setup.set_defaults(func=run_setup)
    parser.set_defaults(func=lambda _args: parser.print_help() or 2)


def run_setup(args: argparse.Namespace) -> int:
    segments = Catalogue.load(args.dbc).segments
    channels = segment_channels(args)
    links = vcan_links({s: channels.get(s) for s in segments})
    has_can, why = kernel_has_can()
    if has_can:
        ok, why = create_vcan([links[s] for s in segments])
    if has_can and ok:
        print(f"vcan ready: {', '.join(links[s] for s in segments)}")
    else:
        print(f"no vcan ({why}): the nodes fall back to udp_multicast on loopback")

    transport = select_transport("auto", segments, channels=channels, create_links=False)
    line = f"transport auto -> {transport.name} ({transport.reason})"
    print(line, flush=True)
    if args.status_file:
        args.status_file.parent.mkdir(parents=True, exist_ok=True)
        args.status_file.write_text(line + "\n")
    if args.hold:
        stop = threading.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
        if args.until_run_ends is not None:
            runs = args.until_run_ends
            threading.Thread(
                target=lambda: (wait_for_run_end(runs, show=_say), stop.set()), daemon=True
            ).start()
        stop.wait()
    return 0


def _say(line: str) -> None:
    print(line, flush=True)


def run_flood(args: argparse.Namespace) -> int:
    if not 0.0 < args.duration <= 3600.0:
        return fail(f"--duration must be in (0, 3600] s, got {args.duration}", 2)
    if not 0 <= args.id <= 0x7FF:
        return fail(f"--id must be an 11-bit identifier (0..0x7FF), got {args.id:#x}", 2)
    segments = Catalogue.load(args.dbc).segments
    if args.segment not in segments:
        return fail(f"--segment must be one of the DBC's: {', '.join(segments)}", 2)
    bus = transport_from_args(args, segments).open(args.segment)
    msg = can.Message(arbitration_id=args.id, data=bytes(args.dlc), is_extended_id=False)
    repeat = getattr(bus, "send_repeatedly", None)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sent = failed = 0
    start = time.monotonic()
    try:
        while not stop.is_set() and time.monotonic() - start < args.duration:
            if repeat is not None:
                sent += repeat(msg, 256)
                continue
            try:
                bus.send(msg)
                sent += 1
            except can.CanError:
                failed += 1  # a full transmit queue: the transport's own limit
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    wall = time.monotonic() - start
    print(
        f"flood on {args.segment}: {sent} frames in {wall:.1f} s ({sent / wall:.0f} frames/s)"
        + (f", {failed} refused by the transport" if failed else "")
    )
    return 0


def run_check(args: argparse.Namespace) -> int:
    catalogue = Catalogue.load(args.dbc)
    transport = transport_from_args(args, catalogue.segments)
    print(f"transport: {transport.name} ({transport.reason})")
    ok = True
    for segment in catalogue.segments:
        result = _check_segment(transport, segment, catalogue, args.count, args.timeout)
        ok &= result["ok"]
        latency = result["latency_ms"]
        lat = (
            f"latency median {statistics.median(latency):.3f} ms, max {max(latency):.3f} ms"
            if latency
            else "no frame received"
        )
        print(
            f"{segment:<8} {transport.segments[segment].describe()}: "
            f"{result['received']}/{args.count} frames, {lat}, "
            f"E2E ok {result['accepted']}  {'OK' if result['ok'] else 'FAILED'}"
        )
    return 0 if ok else 1


def _check_segment(transport, segment: str, catalogue: Catalogue, count: int, timeout: float):
    sender = transport.open(segment)
    try:
        listener = transport.open(segment)
    except TransportError:
        sender.shutdown()
        raise
    encoder = Encoder(catalogue)
    receiver = Receiver(catalogue, [CHECK_MESSAGE])
    init = catalogue.code(CHECK_MESSAGE, "State", "INIT")
    latency: list[float] = []
    received = 0
    try:
        for i in range(count):
            frame_id, payload = encoder.encode(
                CHECK_MESSAGE, {"State": init, "RxRejected": i, "Overruns": 0, "Flags": 0}
            )
            sent = time.monotonic()
            sender.send(can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False))
            deadline = sent + timeout
            while (left := deadline - time.monotonic()) > 0:
                msg = listener.recv(left)
                if msg is None:
                    break
                if msg.arbitration_id != frame_id:
                    continue  # other traffic on a live bus
                received += 1
                latency.append((time.monotonic() - sent) * 1e3)
                receiver.decode(msg.arbitration_id, bytes(msg.data), time.monotonic())
                break
    finally:
        sender.shutdown()
        listener.shutdown()
    return {
        "received": received,
        "accepted": receiver.accepted,
        "latency_ms": latency,
        "ok": received == count and receiver.accepted == count,
    }
