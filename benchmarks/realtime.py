"""Real-time headroom: a scenario run by ``bench run`` (processes on the bus, real time),
alone and beside CPU-bound competitors at normal priority. Prints JSON.

For each case: the run's exit status, CPU seconds of every process (sampled from /proc,
so it works whatever the nodes report; a warm spare apart from its node) and per simulated
second, the cores the five deadline nodes used, each node's overruns and lateness p99 from
its report, and the gateway's one-way latency p99 measured on the recorded logs; the
targets beside them. Also what one wake-up of a sleeping process costs this machine
(``wake_cost_us``) and so what the deadline nodes' wake-ups alone cost (``wake_floor_cpu``).

    python benchmarks/realtime.py [--scenario C1] [--cases alone,hog] [--hogs 1] [--quick]
                                  [-- extra bench run options, e.g. --spin 0.0002]

``--quick``: the alone case of the quick scenario (benchmarks/quick.toml: smoke's stop cut
off after 4 s, about 6 s of real time).

To reproduce the Quick start on a busy machine by hand: start ``python -c "while True:
pass"`` in another terminal, then ``bench run``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: process module -> node name (the argv of the supervisor's children)
MODULES = {
    "plant": "plant",
    "brake_unit_emulator": "brake_unit",
    "estimator_node": "estimator",
    "bench.gateway": "gateway",
    "bench.recorder": "recorder",
    "bench.driver": "driver",
    "bench.rig.companion": "companion",
}
#: every node of a bench run is this command with the plan and the node's name
NODE_PROCESS = "bench.rig.node_process"
#: the nodes that keep deadlines: their CPU per simulated second is the goal's
DEADLINE_NODES = ("plant", "brake_unit", "estimator", "gateway", "driver")
TARGETS = {
    "alone": {
        "overruns_pct_max": 0.1,
        "lateness_p99_ms_max": 0.3,
        "latency_excess_ms_max": 0.5,
        "deadline_nodes_cpu_max": 0.15,
    },
    "hog": {"overruns_pct_max": 0.2, "exit_status": 0},
}
CLOCK_TICK = os.sysconf("SC_CLK_TCK")
UNJUDGED = ("recorder", "supervisor")
BENCH = (sys.executable, "-m", "bench")
#: the quick forms' scenario (relative to the repository, where ``bench run`` runs)
QUICK_SCENARIO = "benchmarks/quick.toml"


def case_dir(scratch: Path, scenario: str, hogs: int) -> Path:
    """The run directory of one case (a scenario given as a path is named by its stem)."""
    return scratch / f"{Path(scenario).stem}-{hogs}hog"


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, CPU seconds) of ``pid`` from /proc, None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / CLOCK_TICK


def _name(pid: int) -> str | None:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    words = [w.decode(errors="replace") for w in argv]
    if "-m" in words[:-1]:
        at = words.index("-m") + 1
        module = words[at]
        if module == NODE_PROCESS and len(words) > at + 2:  # -m bench.rig.node_process PLAN NODE
            node = words[at + 2]
            return f"{node} (spare)" if "--standby" in words else node
        return MODULES.get(module, module)
    return None


def steal_s() -> float | None:
    """CPU time the hypervisor took from this virtual machine so far (all CPUs, /proc/stat;
    None where there is none): stalls no process here can prevent."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) / CLOCK_TICK
    except (OSError, IndexError, ValueError):
        return None


def _descendants(root: int) -> list[int]:
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            stat = _stat(int(entry.name))
            if stat is not None:
                parents[int(entry.name)] = stat[0]
    out, frontier = [], [root]
    while frontier:
        pid = frontier.pop()
        children = [p for p, parent in parents.items() if parent == pid]
        out += children
        frontier += children
    return out


def run_case(scenario: str, hogs: int, extra: list[str], scratch: Path) -> dict:
    """One ``bench run`` with ``hogs`` busy loops beside it; CPU sampled every 0.5 s."""
    out = case_dir(scratch, scenario, hogs)
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(hogs)]
    cpu: dict[int, tuple[str, float]] = {}
    stolen = steal_s()
    start = time.monotonic()
    bench = subprocess.Popen(
        # the report is made afterwards: the supervisor's CPU is then its supervision alone
        [*BENCH, "run", "--scenario", scenario, "--out", str(out), "--no-report", *extra],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        while bench.poll() is None:
            for pid in [bench.pid, *_descendants(bench.pid)]:
                stat = _stat(pid)
                # the name read again each time: a child sampled between its fork and its
                # exec still shows its parent's command line
                name = "supervisor" if pid == bench.pid else (_name(pid) or cpu.get(pid, ("",))[0])
                if stat is not None and name:
                    cpu[pid] = (name, stat[1])
            time.sleep(0.5)
        output = bench.communicate()[0]
        report = subprocess.run(
            [*BENCH, "report", str(out)],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        output += report.stdout + report.stderr
    finally:
        for hog in busy:
            hog.kill()
            hog.wait()
    wall = time.monotonic() - start
    stolen = None if stolen is None else (steal_s() or 0.0) - stolen
    per_node: dict[str, float] = {}
    for name, seconds in cpu.values():
        per_node[name] = per_node.get(name, 0.0) + seconds
    result = summarise(out, bench.returncode, output, per_node, wall, hogs)
    result["vm_steal_s"] = None if stolen is None else round(stolen, 2)
    return result


#: stalls of two nodes this close (s) are taken as one stall of the machine
COINCIDENT_S = 0.002


def shared_stalls(stalls: dict[str, list[list[float]]]) -> dict[str, dict]:
    """Per node: its stalls, and how many of them overlap (within ``COINCIDENT_S``) stalls
    of at least two other nodes: the machine stopped them all (the hypervisor, an
    interrupt storm), which no scheduling of ours can prevent."""
    out = {}
    for name, own in stalls.items():
        others = [v for k, v in stalls.items() if k != name]
        shared = 0
        for t, lost in own:
            lo, hi = t - COINCIDENT_S, t + lost + COINCIDENT_S
            hits = sum(any(u <= hi and u + m >= lo for u, m in other) for other in others)
            shared += hits >= 2
        out[name] = {"stalls": len(own), "shared_with_2_or_more_nodes": shared}
    return out


def summarise(
    out: Path, status: int, output: str, cpu: dict[str, float], wall: float, hogs: int
) -> dict:
    nodes = {}
    stalls = {}
    simulated = 0.0
    for path in sorted((out / "nodes").glob("*.json")):
        report = json.loads(path.read_text())
        if "stalls" in report and path.stem not in UNJUDGED:
            stalls[path.stem] = report["stalls"]
        ticks = max(1, int(report.get("ticks", 0)))
        # (node time: a node that sleeps through ticks has fewer ticks than its run had)
        simulated = max(simulated, float(report.get("wall_s", 0.0)))
        lateness = report.get("lateness") or {}
        nodes[path.stem] = {
            "overruns_pct": round(100.0 * report.get("overruns", 0) / ticks, 3),
            "lateness_p99_ms": round(float(lateness.get("p99_ms", 0.0)), 3),
            "ticks": ticks,
            # (the ticks it woke at, and the gateway's releases between them)
            "wakes": report.get("wakes"),
            # the CPU of its runner alone: the process's less its start-up (imports, the
            # DBC, the host built, the kernels loaded)
            "running_cpu_s": None if report.get("cpu_s") is None else round(report["cpu_s"], 2),
            "rt_policy": report.get("rt_policy"),
        }
    for name, seconds in cpu.items():
        nodes.setdefault(name, {})["cpu_s"] = round(seconds, 2)
        if simulated:
            nodes[name]["cpu_per_simulated_s"] = round(seconds / simulated, 4)
    latency = {}
    metrics_path = out / "metrics.json"
    if metrics_path.exists():
        for direction, figures in json.loads(metrics_path.read_text())["gateway_latency"].items():
            latency[direction] = {
                "configured_ms": figures["configured_ms"],
                "p99_ms": round(figures["p99_ms"], 3),
                "excess_p99_ms": round(figures["p99_ms"] - figures["configured_ms"], 3),
            }
    last = [line for line in output.splitlines() if line.strip()][-3:]
    return {
        "hogs": hogs,
        "exit_status": status,
        "wall_s": round(wall, 1),
        "simulated_s": round(simulated, 1),
        "cpu_s_total": round(sum(cpu.values()), 1),
        # cores the five deadline nodes used (CPU seconds per simulated second; spares
        # and the recorder apart)
        "deadline_nodes_cpu": round(sum(cpu.get(n, 0.0) for n in DEADLINE_NODES) / simulated, 3)
        if simulated
        else None,
        # the same once started: their runners' CPU alone
        "deadline_nodes_running_cpu": round(
            sum(nodes.get(n, {}).get("running_cpu_s") or 0.0 for n in DEADLINE_NODES) / simulated,
            3,
        )
        if simulated
        else None,
        "nodes": nodes,
        "gateway_latency": latency,
        "stalls": shared_stalls(stalls),
        # the recorder keeps no deadlines (it ticks to flush; bench run does not judge it)
        "worst_overruns_pct": max(
            (n.get("overruns_pct", 0.0) for k, n in nodes.items() if k not in UNJUDGED),
            default=0,
        ),
        "worst_lateness_p99_ms": max(
            (n.get("lateness_p99_ms", 0.0) for k, n in nodes.items() if k not in UNJUDGED),
            default=0,
        ),
        "last_lines": last,
    }


def verdict(case: str, result: dict) -> dict[str, bool]:
    target = TARGETS[case]
    met = {"overruns": result["worst_overruns_pct"] <= target["overruns_pct_max"]}
    if "lateness_p99_ms_max" in target:
        met["lateness"] = result["worst_lateness_p99_ms"] <= target["lateness_p99_ms_max"]
        met["latency"] = bool(result["gateway_latency"]) and all(
            d["excess_p99_ms"] <= target["latency_excess_ms_max"]
            for d in result["gateway_latency"].values()
        )
    if "deadline_nodes_cpu_max" in target:
        cpu = result.get("deadline_nodes_cpu")
        met["deadline_nodes_cpu"] = cpu is not None and cpu <= target["deadline_nodes_cpu_max"]
    if "exit_status" in target:
        met["exit_status"] = result["exit_status"] == target["exit_status"]
    return met


def wake_cost_us(wakes: int = 2000, period_s: float = 0.001) -> float:
    """CPU this machine spends per wake-up of a process that sleeps to a deadline every
    ``period_s`` and does nothing else (µs): the floor under every node's tick. A node
    that wakes N times per simulated second costs at least N times this."""
    start = time.process_time()
    deadline = time.monotonic()
    for _ in range(wakes):
        deadline += period_s
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
    return 1e6 * (time.process_time() - start) / wakes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", help="(default C1)")
    parser.add_argument("--cases", help="alone, hog, or both (default alone,hog)")
    parser.add_argument("--hogs", type=int, default=1, help="busy loops in the hog case")
    parser.add_argument("--keep", type=Path, help="keep the run directories here")
    parser.add_argument("--quick", action="store_true", help="the quick scenario, alone")
    parser.add_argument("extra", nargs="*", help="more bench run options (after --)")
    args = parser.parse_args()
    args.scenario = args.scenario or (QUICK_SCENARIO if args.quick else "C1")
    args.cases = args.cases or ("alone" if args.quick else "alone,hog")
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = set(cases) - set(TARGETS)
    if unknown:
        parser.error(f"unknown case(s): {', '.join(sorted(unknown))} (alone, hog)")
    results = {}
    wake_us = wake_cost_us()
    with tempfile.TemporaryDirectory(prefix="bench-realtime-") as tmp:
        scratch = args.keep or Path(tmp)
        for case in cases:
            hogs = 0 if case == "alone" else args.hogs
            result = run_case(args.scenario, hogs, args.extra, scratch)
            result["targets"] = TARGETS[case]
            result["meets_targets"] = verdict(case, result)
            nodes = result["nodes"]
            wakes = sum(nodes[k].get("wakes") or 0 for k in DEADLINE_NODES if k in nodes)
            if result["simulated_s"]:
                # what the deadline nodes' wake-ups alone cost on this machine (cores)
                result["wake_floor_cpu"] = round(wakes * wake_us * 1e-6 / result["simulated_s"], 3)
            results[case] = result
    print(
        json.dumps(
            {
                "scenario": args.scenario,
                "cpus": os.cpu_count(),
                "wake_cost_us": round(wake_us, 1),
                "extra_options": args.extra,
                "cases": results,
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
