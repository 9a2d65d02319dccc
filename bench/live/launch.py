"""``bench run --live``: the monitor as a child of the run, on the run's buses."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from bench.errors import UsageError
from bench.rig.processes import die_with_parent

#: the monitor must be serving this soon (it imports plotly and opens its buses)
START_TIMEOUT_S = 30.0


class LiveMonitor:
    """``bench monitor`` on the run's transport; its output and report in the run
    directory (``monitor.out``, ``monitor.json``: not a node of the rig)."""

    def __init__(
        self,
        run_dir: Path,
        bus_args: list[str],
        host: str,
        port: int,
        events: Path | None = None,
        vehicle: str | None = None,
    ) -> None:
        """``events``: the supervisor's failure events file, for the page's node health;
        ``vehicle``: the run's (its wheel radius and axle count), as its scenario names it."""
        self.log = run_dir / "monitor.out"
        argv = [sys.executable, "-m", "bench", "monitor", *bus_args, "--host", host]
        if vehicle:
            argv += ["--vehicle", vehicle]
        argv += ["--port", str(port), "--rt-priority", "off"]
        if events is not None:
            argv += ["--events", str(events)]
        argv += ["--report", str(run_dir / "monitor.json")]
        run_dir.mkdir(parents=True, exist_ok=True)
        with open(self.log, "w") as out:
            self.proc = subprocess.Popen(
                argv,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=die_with_parent,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
        self.url = self._wait_for_url()

    def _wait_for_url(self) -> str:
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            text = self.log.read_text() if self.log.exists() else ""
            for line in text.splitlines():
                if line.startswith("monitor: http"):
                    return line.split()[1]
            if self.proc.poll() is not None:
                last = text.strip().splitlines()[-1:] or ["(no output)"]
                raise UsageError("--live", f"the monitor did not start: {last[0]}")
            time.sleep(0.05)
        self.stop()
        raise UsageError("--live", f"the monitor was not serving after {START_TIMEOUT_S:.0f} s")

    def stop(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)
