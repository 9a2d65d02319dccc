"""``bench monitor``: watch a run live in the browser, or a recorded run played back."""

from __future__ import annotations

import argparse
import json
import threading
from pathlib import Path

from bench.codec import Catalogue
from bench.errors import UsageError
from bench.live.server import DEFAULT_PORT, LiveServer
from bench.live.source import LiveHost, Playback
from bench.live.state import LiveState
from bench.runtime.process import (
    add_bus_arguments,
    add_interface_arguments,
    add_runner_arguments,
    run_host_process,
    single_interface,
)
from bench.vehicle import load_vehicle


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "monitor",
        help="a live page of a run: speeds, pressures, adhesion, WSP, node health, bus",
        description="Serve a page on http://HOST:PORT/ that shows the rig as it runs, from "
        "the frames on both segments (decoded through the DBC): train and axle speeds, "
        "cylinder pressures and valve states, true against estimated and available "
        "adhesion per axle, the running error, node health from the heartbeats, bus load "
        "and the gateway's one-way latency. With RUN_DIR, a recorded run is played back "
        "through the same page instead (pause and speed on the page, --speed to start).",
    )
    parser.add_argument("run_dir", nargs="?", type=Path, metavar="RUN_DIR")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"(default {DEFAULT_PORT})")
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to serve on (default 127.0.0.1: this machine only; 0.0.0.0 exposes the "
        "page to the network, on purpose)",
    )
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1)")
    parser.add_argument(
        "--vehicle",
        help="vehicle of the run, for the wheel radius and the axle count (default: a "
        "played-back run's own, else the default vehicle)",
    )
    parser.add_argument(
        "--events",
        type=Path,
        metavar="FILE",
        help="a supervisor's failure events (a run directory's events.jsonl, which bench run "
        "--live passes): a node it restarts is FAULT on the page even when it was back "
        "before its heartbeat was missed",
    )
    add_interface_arguments(parser, "monitor")
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not 0 <= args.port <= 65535:
        raise UsageError("--port", f"must be 0-65535, got {args.port}")
    catalogue = Catalogue.load(args.dbc)
    vehicle = load_vehicle(args.vehicle or _run_vehicle(args.run_dir))
    state = LiveState(catalogue, vehicle.wheel_radius_m, axles=vehicle.axles)
    if args.run_dir is not None:
        return _playback(args, state)
    single = single_interface(args, "vehicle")
    # the port first (in use: an error before any bus is opened), the URL once they are
    host = LiveHost(
        state,
        on_start=lambda: print(f"monitor: {server.url} (live)", flush=True),
        events=args.events,
    )
    server = LiveServer(host.snapshot, args.host, args.port)
    server.start()
    try:
        segments = tuple(single.segments) if single is not None else catalogue.segments
        return run_host_process(args, lambda _c: (host, segments), "Monitor", single)
    finally:
        server.close()


def _run_vehicle(run_dir: Path | None) -> str | None:
    """The vehicle a recorded run's scenario named (its manifest), if it says."""
    if run_dir is None:
        return None
    try:
        manifest = json.loads((run_dir / "manifest.json").read_text())
        return manifest["scenario"]["vehicle"] or None
    except (OSError, ValueError, KeyError, TypeError):
        return None  # a run without a readable manifest plays on the default vehicle


def _playback(args: argparse.Namespace, state: LiveState) -> int:
    playback = Playback(args.run_dir, state, args.speed)
    server = LiveServer(playback.snapshot, args.host, args.port, control=playback.control)
    server.start()
    print(f"monitor: {server.url} (playback of {args.run_dir} at {args.speed:g}x)", flush=True)
    stop = threading.Event()
    try:
        player = threading.Thread(target=playback.run, args=(stop,), daemon=True)
        player.start()
        # the page stays up after the end of the logs, until Ctrl-C (or --duration)
        stop.wait(args.duration) if args.duration else stop.wait()
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        server.close()
    return 0
