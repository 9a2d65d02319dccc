"""The rig plan rendered as OS processes, and the group that starts, watches and stops them.

The plan is written into the run directory, and each node becomes the command line of its
own process (``python -m bench.rig.node_process RUN/plan.pickle plant ...``) with the bus
and runner options of the run: the process builds its host from the plan with the
lock-step's builder, so there is one way to build a node.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from bench.rig.plan import RecorderSettings, RigPlan
from bench.rig.planfile import PLAN_FILE

PR_SET_PDEATHSIG = 1  # linux/prctl.h


@dataclass
class ChildSpec:
    name: str
    argv: list[str]
    heartbeat: str | None  # DBC node whose Status shows it is up (None: a ready file)
    restart_args: list[str] = field(default_factory=list)  # added when restarted


def child_specs(
    plan: RigPlan,
    run_dir: Path,
    bus_args: list[str],
    *,
    time_scale: float = 1.0,
    secoc_key: Path | None = None,
    rt_priority: str = "auto",
) -> list[ChildSpec]:
    """Every node of ``plan`` as a process, in the plan's start order: each builds its host
    from the plan file in ``run_dir`` (:func:`~bench.rig.planfile.write_plan` it before
    starting them)."""
    plan_path = run_dir / PLAN_FILE
    specs = []
    for node in plan.nodes:
        if isinstance(node.settings, RecorderSettings):
            module = ["bench.recorder", "--out", str(run_dir)]
        else:
            module = ["bench.rig.node_process", str(plan_path), node.name]
        argv = [sys.executable, "-m", *module, *bus_args]
        argv += ["--time-scale", f"{time_scale:g}", "--rt-priority", str(rt_priority)]
        restart: list[str] = []
        if node.secured and secoc_key is not None:
            argv += ["--secoc-key", str(secoc_key)]
        if node.resumable:
            argv += ["--checkpoint", str(run_dir / "nodes" / f"{node.name}.ckpt")]
            restart = ["--resume"]
        if isinstance(node.settings, RecorderSettings):
            restart = ["--append"]
        specs.append(ChildSpec(node.name, argv, node.heartbeat, restart))
    return specs


@dataclass
class Child:
    spec: ChildSpec
    proc: subprocess.Popen
    log: Path
    ready: Path
    report: Path
    started: float


class ProcessGroup:
    """The rig's child processes: started with their report and ready files in the run
    directory, each in its own session, dying with the supervisor.

    A restart takes a warm spare where one is ready (:meth:`prepare_spare`): a process of
    the node's restart command that has imported and built everything and waits on its
    standard input (``--standby``), so the node is back on the bus in the time it takes to
    resume and open its buses, not a Python start-up (about 1 s of CPU with the compiled
    kernels, on cores the running nodes share)."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.nodes_dir = run_dir / "nodes"
        self.children: dict[str, Child] = {}
        self.spares: dict[str, subprocess.Popen] = {}

    def _argv(self, spec: ChildSpec, restart: bool) -> tuple[list[str], Path, Path, Path]:
        log, ready, report = (
            node_file(self.run_dir, spec.name, s) for s in ("out", "ready", "json")
        )
        extra = spec.restart_args if restart else []
        argv = [*spec.argv, *extra, "--report", str(report), "--ready-file", str(ready)]
        return argv, log, ready, report

    def _popen(self, argv: list[str], log: Path, mode: str, **options: object) -> subprocess.Popen:
        with open(log, mode) as handle:  # the child's from here on
            return subprocess.Popen(
                argv,
                preexec_fn=die_with_parent,
                stdout=handle,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
                **options,
            )

    def start(self, spec: ChildSpec, restart: bool = False) -> Child:
        argv, log, ready, report = self._argv(spec, restart)
        if restart:
            with open(log, "a") as handle:
                stamp = datetime.now(UTC).isoformat()
                handle.write(f"--- restarted by the supervisor ({stamp})\n")
        warm = restart and self.spare_ready(spec.name)
        spare = self.spares.pop(spec.name, None) if restart else None
        proc = None
        if spare is not None and spare.poll() is None and warm:
            try:
                spare.stdin.write(b"go\n")
                spare.stdin.close()
                proc = spare
            except OSError:  # it died meanwhile: start one afresh
                self._discard(spare)
        elif spare is not None:
            self._discard(spare)
        if restart:  # the next spare says it is ready with a marker of its own
            node_file(self.run_dir, spec.name, "spare").unlink(missing_ok=True)
        if proc is None:
            proc = self._popen(argv, log, "a" if restart else "w")
        child = Child(spec, proc, log, ready, report, time.monotonic())
        self.children[spec.name] = child
        return child

    def prepare_spare(self, spec: ChildSpec) -> None:
        """Start a warm spare of ``spec``'s restart command (see the class)."""
        if spec.name in self.spares:
            return
        argv, log, _, _ = self._argv(spec, restart=True)
        marker = node_file(self.run_dir, spec.name, "spare")
        marker.unlink(missing_ok=True)
        self.spares[spec.name] = self._popen(
            [*argv, "--standby", str(marker)], log, "a", stdin=subprocess.PIPE
        )

    def spare_ready(self, name: str) -> bool:
        """The spare of ``name`` has built its node and waits (its marker file exists)."""
        return name in self.spares and node_file(self.run_dir, name, "spare").exists()

    def _discard(self, proc: subprocess.Popen) -> None:
        """End a spare: the end of its input tells it to exit; a kill if it does not."""
        with contextlib.suppress(OSError):
            proc.stdin.close()
        try:
            proc.wait(timeout=2)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)

    def ready(self, name: str) -> bool:
        child = self.children.get(name)
        return child is not None and child.ready.exists()

    def dead(self, finished_ok: frozenset[str] = frozenset()) -> list[tuple[Child, int, str]]:
        """Children that exited (those in ``finished_ok`` excepted when they exited 0):
        (child, exit code, what to say)."""
        out = []
        for name, child in self.children.items():
            code = child.proc.poll()
            if code is not None and not (name in finished_ok and code == 0):
                out.append((child, code, f"{name} exited with code {code}: {_tail(child.log)}"))
        return out

    def exited_ok(self, name: str) -> bool:
        child = self.children.get(name)
        return child is not None and child.proc.poll() == 0

    def kill(self, child: Child) -> None:
        """A hung child goes at once."""
        if child.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.proc.pid, signal.SIGKILL)
            child.proc.wait(timeout=5)

    def stop_all(self, grace_s: float = 10.0) -> None:
        """End the spares, then SIGTERM every child in the reverse of their start order
        (the plan's: the scenario first, the recorder, which must see everything, last),
        then SIGKILL what is left after ``grace_s``."""
        for name, proc in self.spares.items():
            self._discard(proc)
            node_file(self.run_dir, name, "spare").unlink(missing_ok=True)
        self.spares.clear()
        order = list(reversed(self.children))
        for name in order:
            child = self.children[name]
            if child.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for name in order:
            child = self.children[name]
            try:
                child.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.kill(child)

    def reports(self) -> dict[str, dict]:
        """Exit code and report of every child."""
        nodes: dict[str, dict] = {}
        for name, child in self.children.items():
            info: dict = {"exit_code": child.proc.returncode}
            report = read_report(child.report)
            if report is not None:
                info["report"] = report
            nodes[name] = info
        return nodes


def node_file(run_dir: Path, name: str, suffix: str) -> Path:
    """``run_dir/nodes/NAME.SUFFIX``: a node's log (out), ready file, report (json), and
    for an attached node its claim and exit status."""
    return run_dir / "nodes" / f"{name}.{suffix}"


def read_report(path: Path) -> dict | None:
    """A node's report file, or None when it left none (or an unreadable one)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the supervisor dies, however it dies (a
    SIGKILLed supervisor must not leave a rig running forever). Linux only; elsewhere the
    children rely on the supervisor's clean shutdown."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text().strip().splitlines()
    except OSError:
        return "(no log)"
    return " | ".join(text[-lines:]) if text else "(empty log)"
