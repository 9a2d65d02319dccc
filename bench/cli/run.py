"""``bench run``: the whole HIL rig as separate processes on the bus, then the report."""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from datetime import datetime
from pathlib import Path

from bench.analysis.report import accuracy_summary, make_report
from bench.codec import Catalogue
from bench.errors import OutputError, UsageError
from bench.gateway.flags import add_impairment_arguments, apply_impairment_arguments
from bench.live.launch import LiveMonitor
from bench.live.server import DEFAULT_PORT
from bench.machine import scheduling, time_scale_for
from bench.paths import give_to_owner_of_parent
from bench.rig import attach as attaching
from bench.rig.hosts import WSP_KINDS, check_plan
from bench.rig.lockstep import run_to_directory
from bench.rig.plan import RigPlan, make_plan
from bench.rig.policy import EVENTS_FILE
from bench.rig.supervisor import Supervisor
from bench.runtime.clock import parse_rt_priority
from bench.runtime.process import add_bus_arguments, fail, transport_from_args
from bench.scenario import load_scenario


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "run",
        help="run a scenario end to end on the bus and write its report",
        description="Start recorder, gateway, plant, brake unit, estimator and driver as "
        "separate processes, play the scenario, stop everything, write the run directory "
        "(logs, manifest, node reports) and the report (metrics.json, figures, report.md). "
        "Exit status 0 when the run completed with every node healthy.",
    )
    parser.add_argument(
        "--scenario",
        default="C1",
        help="built-in scenario (bench scenarios) or a TOML path (default C1)",
    )
    parser.add_argument(
        "--out", type=Path, help="run directory (default runs/SCENARIO-YYYYmmdd-HHMMSS)"
    )
    parser.add_argument("--no-report", action="store_true", help="skip the analysis")
    parser.add_argument(
        "--lockstep",
        action="store_true",
        help="simulate instead: the same nodes, codec, gateway model, recorder files and "
        "report, in one process on a virtual clock, as fast as the CPU allows",
    )
    parser.add_argument(
        "--heartbeat-timeout",
        type=float,
        default=1.0,
        help="a node silent this long ends the run (s, default 1)",
    )
    parser.add_argument(
        "--startup-timeout",
        type=float,
        default=60.0,
        help="every node must be up (its heartbeat on the bus) this soon after the start, "
        "attached nodes included (s, default 60)",
    )
    parser.add_argument(
        "--max-overruns",
        type=float,
        default=0.02,
        help="fraction of missed deadlines a node may have (default 0.02)",
    )
    parser.add_argument(
        "--time-scale",
        type=float,
        default=None,
        help="run the whole rig this much slower than real time (0 < s <= 1), for machines "
        "too slow to keep up (e.g. 0.1 in a software-emulated VM); default 1, or "
        "0.5 where the nodes are refused SCHED_FIFO (bench doctor)",
    )
    parser.add_argument(
        "--attach",
        default="",
        help="comma-separated nodes already running elsewhere (gateway, plant, brake_unit, "
        "estimator; docker compose starts them): waited for by heartbeat, not started here",
    )
    parser.add_argument(
        "--attach-dir",
        type=Path,
        help="where the invitation for the attached nodes' agents goes (`bench agent NODE "
        "--runs DIR`; default: the run directory's parent)",
    )
    parser.add_argument(
        "--on-node-failure",
        choices=("restart", "abort"),
        default="restart",
        help="a node that dies or falls silent mid-run: restart it (the plant, brake unit and "
        "driver from their last checkpoint; the run is marked degraded) or end the run "
        "(default restart)",
    )
    parser.add_argument(
        "--rt-priority",
        help="the nodes' scheduling: auto (SCHED_FIFO where this machine permits it, root "
        "or CAP_SYS_NICE, else the normal scheduler), off, or a SCHED_FIFO priority 1-99 "
        "that must be granted; default $BENCH_RT_PRIORITY, else auto; the manifest's "
        "realtime section says what each node got",
    )
    parser.add_argument(
        "--secoc",
        action="store_true",
        help="authenticate BrakeCommand (SecOC style, a key made for this run in the run "
        "directory): the brake unit and the estimator reject forged and replayed commands",
    )
    parser.add_argument(
        "--wsp",
        choices=WSP_KINDS,
        help="the brake unit's wheel-slide protection: adaptive (default), classic (the "
        "one before it) or off; overrides the scenario's [brake_unit] wsp",
    )
    parser.add_argument(
        "--live",
        action="store_true",
        help="watch the run in the browser: start `bench monitor` with the rig and print "
        "its URL (on 127.0.0.1, --live-port)",
    )
    parser.add_argument(
        "--live-port", type=int, default=DEFAULT_PORT, help=f"the page's port ({DEFAULT_PORT})"
    )
    parser.add_argument(
        "--live-host",
        default="127.0.0.1",
        help="the page's address (default 127.0.0.1; 0.0.0.0 in a container whose port is "
        "published, see the README's Docker)",
    )
    add_impairment_arguments(parser)
    add_bus_arguments(parser)
    parser.set_defaults(func=run)


def check_run_flags(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.heartbeat_timeout) and args.heartbeat_timeout > 0):
        raise UsageError("--heartbeat-timeout", f"must be > 0 s, got {args.heartbeat_timeout}")
    if not (math.isfinite(args.startup_timeout) and args.startup_timeout > 0):
        raise UsageError("--startup-timeout", f"must be > 0 s, got {args.startup_timeout}")
    if not 0.0 <= args.max_overruns <= 1.0:
        raise UsageError("--max-overruns", f"must be a fraction in [0, 1], got {args.max_overruns}")
    if args.time_scale is not None and not 0.0 < args.time_scale <= 1.0:
        raise UsageError("--time-scale", f"must be in (0, 1], got {args.time_scale}")
    try:
        parse_rt_priority(args.rt_priority)
    except ValueError as exc:
        raise UsageError("--rt-priority", str(exc)) from None


def prepare(args: argparse.Namespace) -> tuple[RigPlan, Catalogue]:
    """Everything checked before any process starts: one clear error if not."""
    check_run_flags(args)
    scenario = load_scenario(args.scenario)
    catalogue = Catalogue.load(args.dbc)
    setup = apply_impairment_arguments(scenario.gateway, args)
    # in real time the driver starts last, once every node and its warm spare are up
    startup = 0.0 if args.lockstep else args.startup_timeout
    plan = make_plan(
        scenario, args.scenario, setup, catalogue, secoc=args.secoc, wsp=args.wsp, startup_s=startup
    )
    check_plan(plan, catalogue, noise_flag=bool(args.noise))
    return plan, catalogue


def _run_lockstep(args: argparse.Namespace, plan: RigPlan, catalogue: Catalogue, out: Path) -> int:
    print(f"lock-step {plan.scenario.name} -> {out}")
    v0 = plan.scenario.train.initial_speed_kmh / 3.6
    interactive = sys.stdout.isatty()

    def progress(t: float, v: float) -> None:
        done = 1.0 - v / v0 if v0 > 0 and math.isfinite(v) else 0.0
        line = (
            f"[{'#' * int(20 * max(0.0, min(1.0, done))):<20}] t={t:6.1f} s  v={v * 3.6:6.1f} km/h"
        )
        if interactive:
            print("\r" + line, end="", flush=True)
        elif round(t) % 10 == 0:
            print(line, flush=True)

    # the logs are written by a second process while this one makes the report
    result = run_to_directory(plan, catalogue, out, progress=progress, logs_aside=True)
    try:
        if interactive:
            print()
        print(
            f"{'completed' if result.verdict.ok else 'FAILED'}: {result.reason}; "
            f"{result.simulated_s:.1f} s simulated in {result.wall_s:.1f} s "
            f"({result.speed_factor:.1f} x real time)"
        )
        metrics = None if args.no_report else make_report(out, catalogue, result.logged)
    except BaseException:
        with contextlib.suppress(OutputError):  # what went wrong here is the news
            result.logs.wait()
        raise
    result.logs.wait()
    if metrics is not None:
        _summarise(metrics, out)
    return 0 if result.verdict.ok else 1


def _summarise(metrics: dict, out: Path) -> None:
    for line in accuracy_summary(metrics):
        print(line)
    stop = metrics.get("stopping") or {}
    if "stopping_distance_m" in stop:
        print(
            f"stopping distance {stop['stopping_distance_m']:.0f} m, WSP cycles "
            f"{metrics.get('wsp_cycles')}"
        )
    wsp = metrics.get("wsp")
    if wsp and wsp["stop_vs_ideal"] is not None:
        print(
            f"adhesion utilisation {100 * wsp['utilisation']['car']:.1f} % (car), stop "
            f"{wsp['stop_vs_ideal']:.2f} x the ideal {wsp['ideal_stopping_distance_m']:.0f} m, "
            f"longest lock {max(wsp['longest_lock_s']):.2f} s"
        )
    print(f"report: {out / 'report.md'}")


def run(args: argparse.Namespace) -> int:
    args.supervised = False
    try:
        return _run(args)
    finally:
        if not args.supervised:
            # attached nodes' agents wait for this run: tell them it will not start
            runs = args.attach_dir or (args.out.parent if args.out else Path("runs"))
            attaching.cancel(runs, [n for n in args.attach.split(",") if n])


def _run(args: argparse.Namespace) -> int:
    plan, catalogue = prepare(args)
    transport = transport_from_args(args, catalogue.segments)
    out = args.out or Path("runs") / f"{plan.scenario.name}-{datetime.now():%Y%m%d-%H%M%S}"
    if out.exists() and any(out.iterdir()):
        return fail(f"run directory {out} exists and is not empty: choose another --out", 2)
    if args.lockstep:
        ignored = [
            flag
            for flag, given in (
                ("--attach", bool(args.attach)),
                ("--attach-dir", args.attach_dir is not None),
                ("--startup-timeout", args.startup_timeout != 60.0),
                ("--live", args.live),
                ("--time-scale", args.time_scale is not None),
                ("--transport", args.transport not in (None, "auto")),
                ("--on-node-failure", args.on_node_failure != "restart"),
                ("--rt-priority", args.rt_priority is not None),
            )
            if given
        ]
        if ignored:
            return fail(
                f"--lockstep simulates the buses and the clock: {', '.join(ignored)} "
                "does not apply",
                2,
            )
        try:
            return _run_lockstep(args, plan, catalogue, out)
        finally:
            give_to_owner_of_parent(out)
    print(f"run {plan.scenario.name} on {transport.name} ({transport.reason}) -> {out}")
    rt_priority = parse_rt_priority(args.rt_priority)
    time_scale, why = time_scale_for(args.time_scale, rt_priority, scheduling())
    if why:
        print(why, flush=True)
    attach = frozenset(n for n in args.attach.split(",") if n)
    supervisor = Supervisor(
        plan,
        transport,
        out,
        catalogue,
        heartbeat_timeout=args.heartbeat_timeout,
        startup_timeout=args.startup_timeout,
        max_overrun_fraction=args.max_overruns,
        attach=attach,
        time_scale=time_scale,
        time_scale_reason=why,
        on_failure=args.on_node_failure,
        rt_priority=str(rt_priority),
        attach_dir=args.attach_dir,
    )
    args.supervised = True  # from here on the supervisor releases (or cancels) the agents
    live = None
    try:
        if args.live:
            live = LiveMonitor(
                out,
                transport.cli_args(),
                args.live_host,
                args.live_port,
                out / EVENTS_FILE,
                vehicle=plan.scenario.vehicle,
            )
            print(f"live: {live.url}", flush=True)
        return _supervise(supervisor, args, catalogue, out)
    finally:
        if live is not None:
            live.stop()
        give_to_owner_of_parent(out)
        supervisor.release()


def _supervise(supervisor: Supervisor, args: argparse.Namespace, catalogue, out: Path) -> int:
    result = supervisor.run()
    degraded = (
        f" (degraded: {len(result.events)} node failure(s), see manifest.json events)"
        if result.degraded
        else ""
    )
    print(f"{'completed' if result.ok else 'FAILED'}: {result.reason}{degraded}")
    if not args.no_report and (out / "plant.log").exists():
        try:
            metrics = make_report(out, catalogue)
        except Exception as exc:  # the run's data is on disk whatever the analysis does
            print(f"report failed: {exc} (the logs are in {out}; try bench report {out})")
            return result.exit_code or 1
        _summarise(metrics, out)
    return result.exit_code
