"""Command-line glue shared by every node process: bus options, open, run, report, exit code."""

from __future__ import annotations

import argparse
import gc
import logging
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from bench.codec import Catalogue
from bench.codec.secoc import load_key
from bench.errors import EXIT_USAGE as EXIT_USAGE  # re-exported with fail for the CLIs
from bench.errors import UsageError
from bench.errors import fail as fail
from bench.runtime.checkpoint import CheckpointError, CheckpointWriter, load_checkpoint
from bench.runtime.clock import (
    AUTO_PRIORITY,
    DeadlineClock,
    apply_rt_priority,
    auto_priority,
    hold_cpu_wakeup_latency,
    parse_rt_priority,
)
from bench.runtime.host import NodeHost
from bench.runtime.node import Node
from bench.runtime.realtime import Host, StopFlag, install_stop_handlers, run_realtime
from bench.runtime.report import write_json
from bench.transport import BusSpec, Transport, TransportError, select_transport

log = logging.getLogger(__name__)

#: Exit codes of node processes (EXIT_USAGE: a BenchError, see bench.errors).
EXIT_OK = 0


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Transport options understood by every bench process."""
    group = parser.add_argument_group("bus")
    group.add_argument(
        "--transport",
        default=None,
        help="auto (default, or $BENCH_TRANSPORT), socketcan, udp_multicast, virtual, config "
        "(python-can's own configuration), or any python-can interface name",
    )
    group.add_argument(
        "--segment-channel",
        action="append",
        default=[],
        metavar="SEGMENT=CHANNEL",
        help="the channel of one segment of the DBC, e.g. plant=can0 (repeat per segment; "
        "default vcan0, vcan1, ... in the DBC's order: plant, vehicle)",
    )
    group.add_argument("--bitrate", type=int, help="bitrate for hardware interfaces")
    group.add_argument(
        "--udp-port",
        type=int,
        help="udp_multicast: the first segment's port (plant), the next segment's the next "
        "port (default 43113 or $BENCH_UDP_PORT)",
    )
    group.add_argument(
        "--udp-interface",
        help="udp_multicast: local address to send and join on (default 127.0.0.1)",
    )
    group.add_argument("--dbc", type=Path, help="message catalogue (default dbc/bench.dbc)")


def add_interface_arguments(parser: argparse.ArgumentParser, context: str) -> None:
    """One real CAN interface instead of the bench's two segments (a node or tool run
    outside the bench): ``--interface`` / ``--channel``, or python-can's own configuration
    in ``context`` (resolved by :func:`single_interface`)."""
    parser.add_argument("--interface", help="python-can interface: socketcan, pcan, kvaser, ...")
    parser.add_argument("--channel", help="channel of that interface, e.g. can0")
    parser.add_argument(
        "--context", default=context, help=f"python-can config context (default {context})"
    )


def _has_python_can_config(context: str) -> bool:
    import can

    try:
        return bool(can.util.load_config(context=context).get("interface"))
    except can.CanInterfaceNotImplementedError:
        return False


def single_interface(args: argparse.Namespace, segment: str = "vehicle") -> Transport | None:
    """The one bus given by :func:`add_interface_arguments`, carrying ``segment``; None when
    the bench's usual transport selection applies (``--interface udp_multicast``, ``auto``
    or ``config`` name a bench transport and are moved to ``--transport``)."""
    if args.interface in ("udp_multicast", "auto", "config"):
        args.transport = args.interface
    if args.channel and not args.interface and segment not in segment_channels(args):
        args.segment_channel = [*args.segment_channel, f"{segment}={args.channel}"]
    options = {} if args.bitrate is None else {"bitrate": args.bitrate}
    if args.interface and args.interface not in ("udp_multicast", "auto", "config"):
        spec = BusSpec(args.interface, args.channel, options)
        return Transport(args.interface, {segment: spec}, "requested")
    if args.transport is None and _has_python_can_config(args.context):
        spec = BusSpec("config", args.channel, {**options, "context": args.context})
        return Transport("config", {segment: spec}, f"python-can config [{args.context}]")
    return None


def add_runner_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the real-time runner."""
    group = parser.add_argument_group("runner")
    group.add_argument("--duration", type=float, help="stop after this many seconds")
    group.add_argument("--report", type=Path, help="write a JSON report here on exit")
    group.add_argument(
        "--ready-file", type=Path, help="create this file once the buses are open and running"
    )
    group.add_argument(
        "--spin",
        type=float,
        default=0.0,
        help="spin this long before each deadline instead of sleeping (s, default 0: on a "
        "shared machine a spin takes the CPU the other nodes need)",
    )
    group.add_argument(
        "--rt-priority",
        help="SCHED_FIFO priority 1-99 (never spins; needs root or CAP_SYS_NICE), auto "
        f"({AUTO_PRIORITY}-{AUTO_PRIORITY + 3} by rate where permitted, else the normal "
        "scheduler; the report's rt_policy says which) or off; default $BENCH_RT_PRIORITY, "
        "else auto",
    )
    group.add_argument(
        "--time-scale",
        type=float,
        default=1.0,
        help="run this much slower than real time (0 < s <= 1; e.g. 0.1 on a slow machine); "
        "every process of a bench must use the same value",
    )
    group.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING, ERROR")
    group.add_argument(
        "--checkpoint",
        type=Path,
        metavar="FILE",
        help="save the node's state here every 0.5 s (nodes with state worth keeping: "
        "plant, brake unit, driver)",
    )
    group.add_argument(
        "--resume",
        action="store_true",
        help="carry on from --checkpoint if it exists (a restart after a crash); "
        "without one the node starts afresh",
    )
    group.add_argument(
        "--standby",
        type=Path,
        metavar="FILE",
        help="a warm spare: build the node (its compiled code loaded), create FILE, then wait "
        "for a line on standard input before resuming and opening the buses (end of input: "
        "exit at once). The supervisor keeps one per node, so a restart costs no start-up",
    )


def add_secoc_arguments(parser: argparse.ArgumentParser) -> None:
    """The key option of nodes that send or receive secured messages (BrakeCommand)."""
    parser.add_argument(
        "--secoc-key",
        type=Path,
        metavar="FILE",
        help="authenticate BrakeCommand with this 128-bit key (32 hex digits): sign what "
        "this node sends, reject what fails the MAC or is replayed (see README, Security)",
    )


def secoc_key_from_args(args: argparse.Namespace) -> bytes | None:
    """The key of ``--secoc-key`` (a SecOcError, a ValueError, if the file is bad)."""
    path = getattr(args, "secoc_key", None)
    return None if path is None else load_key(path)


def segment_channels(args: argparse.Namespace) -> dict[str, str]:
    """``--segment-channel SEGMENT=CHANNEL`` flags as a mapping (a UsageError if malformed)."""
    channels: dict[str, str] = {}
    for item in getattr(args, "segment_channel", None) or []:
        segment, sep, channel = item.partition("=")
        if not sep or not segment or not channel:
            raise UsageError("--segment-channel", f"must be SEGMENT=CHANNEL, got {item!r}")
        if segment in channels:
            raise UsageError("--segment-channel", f"{segment} given twice")
        channels[segment] = channel
    return channels


def transport_from_args(args: argparse.Namespace, segments: Sequence[str]) -> Transport:
    """The transport the bus flags describe, for ``segments`` (the catalogue's)."""
    return select_transport(
        args.transport,
        segments,
        channels=segment_channels(args),
        udp_port=args.udp_port,
        udp_interface=args.udp_interface,
        bitrate=args.bitrate,
    )


def setup_logging(level: str, name: str) -> None:
    logging.basicConfig(
        level=getattr(logging, str(level).upper(), logging.INFO),
        format=f"%(asctime)s {name}[{os.getpid()}] %(levelname)s %(message)s",
        stream=sys.stderr,
    )


def run_host_process(
    args: argparse.Namespace,
    make_host: Callable[[Catalogue], tuple[Host, tuple[str, ...]]],
    name: str,
    transport: Transport | None = None,
    *,
    checkpointable: bool = False,
) -> int:
    """Open the buses ``make_host`` asks for, run the host in real time, write the report.

    ``transport``: buses chosen by the caller (e.g. one real interface); default: from the
    command-line bus options. ``checkpointable``: the host is a :class:`NodeHost` whose
    state ``--checkpoint`` / ``--resume`` save and restore. Anything wrong before the host
    runs is a :class:`~bench.errors.BenchError` for the caller's entry point to report."""
    setup_logging(args.log_level, name)
    checkpoint_path = getattr(args, "checkpoint", None)
    if checkpoint_path is not None and not checkpointable:
        raise UsageError("--checkpoint", f"does not apply: {name} keeps no state worth one")
    if getattr(args, "resume", False) and checkpoint_path is None:
        raise UsageError("--resume", "needs --checkpoint FILE")
    catalogue = Catalogue.load(args.dbc)
    host, segments = make_host(catalogue)
    transport = transport or transport_from_args(args, catalogue.segments)
    if getattr(args, "standby", None) is not None and not _wait_for_go(args.standby):
        return EXIT_OK  # a spare the supervisor did not need
    resumed = _resume(host, args) if checkpoint_path is not None else None
    try:
        rt_request = parse_rt_priority(args.rt_priority)
    except ValueError as exc:
        raise UsageError("--rt-priority", str(exc)) from None
    if not 0.0 < args.time_scale <= 1.0:
        raise UsageError("--time-scale", f"must be in (0, 1], got {args.time_scale}")
    if args.duration is not None and not 0.0 < args.duration < math.inf:
        raise UsageError("--duration", f"must be a number of seconds > 0, got {args.duration}")
    if not 0.0 <= args.spin < math.inf:
        raise UsageError("--spin", f"must be a number of seconds >= 0, got {args.spin}")
    keeps_deadlines = getattr(host, "keeps_deadlines", True)
    try:
        fifo, rt_policy = apply_rt_priority(
            rt_request,
            auto_priority(
                host.tick_period,
                timed_events=callable(getattr(host, "next_wakeup", None)),
                keeps_deadlines=keeps_deadlines,
            ),
        )
    except OSError as exc:
        raise UsageError("--rt-priority", f"{rt_request}: {exc}") from None
    buses = {}
    try:
        for segment in segments:
            buses[segment] = transport.open(segment)
    except TransportError:
        for bus in buses.values():
            bus.shutdown()
        raise
    log.info(
        "%s on %s (%s): %s; %s",
        name,
        transport.name,
        transport.reason,
        ", ".join(f"{s}={transport.segments[s].describe()}" for s in segments),
        rt_policy,
    )
    stop = StopFlag()
    install_stop_handlers(stop)
    # everything built so far lives as long as the process: out of the collector's sight,
    # a full collection no longer walks it (it took milliseconds, a tick's budget)
    gc.collect()
    gc.freeze()
    # a node on deadlines also wants the CPUs awake enough to wake it on time
    latency_fd, cpu_latency = (
        hold_cpu_wakeup_latency()
        if rt_request != "off" and keeps_deadlines
        else (None, "not asked for")
    )
    writer = CheckpointWriter(checkpoint_path) if checkpoint_path is not None else None
    try:
        result = run_realtime(
            host,
            buses,
            clock=DeadlineClock(spin=args.spin, fifo=fifo, scale=args.time_scale),
            duration=args.duration,
            stop=stop,
            on_started=(lambda: _touch(args.ready_file)) if args.ready_file else None,
            checkpoint=(
                (lambda now: writer.submit(host.checkpoint(now))) if writer is not None else None
            ),
        )
    finally:
        if writer is not None:
            writer.close()
        if latency_fd is not None:
            os.close(latency_fd)
    report = result.as_dict()
    if writer is not None:  # what reached the disk, not what was handed over
        report["checkpoints"] = writer.written
        report["checkpoint_failures"] = writer.failed
        if writer.failed:
            log.warning("%d checkpoint(s) failed, the first: %s", writer.failed, writer.first_error)
    report["transport"] = transport.name
    report["rt_policy"] = rt_policy
    report["cpu_latency"] = cpu_latency
    if resumed is not None:
        report["resumed"] = resumed
    if args.report:
        write_json(args.report, report)
    log.info("%s stopped (%s)", name, result.stopped_by or "end")
    return EXIT_OK


def _wait_for_go(ready: Path) -> bool:
    """A warm spare's wait: say so in ``ready``, then block on standard input. True for a
    line (take over now), False at the end of input (not needed)."""
    _touch(ready)
    go = bool(sys.stdin.readline())
    if go:
        log.info("warm spare taking over")
    return go


def _resume(host: NodeHost, args: argparse.Namespace) -> dict[str, object] | None:
    """Load the checkpoint into ``host`` if asked to; what happened, for the report."""
    if not args.resume:
        return None
    try:
        host.resume(load_checkpoint(args.checkpoint))
    except (CheckpointError, ValueError) as exc:
        log.warning("starting afresh: %s", exc)
        return {"from_checkpoint": False, "why": str(exc)}
    log.info("resuming from %s", args.checkpoint)
    return {"from_checkpoint": True}


def run_node_process(args: argparse.Namespace, node: Node, **host_options: object) -> int:
    """Run a signal node (plant, brake unit, estimator, driver) as a real-time process."""

    def make(catalogue: Catalogue) -> tuple[Host, tuple[str, ...]]:
        host = NodeHost(node, catalogue, secoc_key=secoc_key_from_args(args), **host_options)
        return host, host.segments

    return run_host_process(args, make, node.name, checkpointable=True)


def _touch(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(str(os.getpid()))
