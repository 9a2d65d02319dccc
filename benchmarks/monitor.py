"""What the live page costs the rig: C1 in real time without and with ``bench run --live``
and a headless Chromium showing the page. Prints JSON: the monitor's and the browser's CPU
per simulated second, every node's overruns and lateness p99 in both runs, and from the page
its update rate and frame-to-screen delay.

    python benchmarks/monitor.py [--scenario C1] [--no-browser] [--screenshot PNG --at 60]
                                 [--quick]

``--quick``: the quick scenario (benchmarks/quick.toml: smoke's stop cut off after 4 s)
without the browser, so the monitor's own cost only: the page's figures need Chromium and
a longer run.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import realtime  # benchmarks/realtime.py: the run and its CPU sampling

realtime.MODULES["bench"] = "monitor"  # python -m bench monitor, the run's child
PORT = 18050
CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
TARGETS = {"update_hz_min": 5.0, "frame_to_screen_ms_max": 500.0}


class Page(threading.Thread):
    """Headless Chromium on the page once the monitor serves it, until ``done``."""

    def __init__(self, out: Path, screenshot: Path | None = None, at_s: float = 60.0) -> None:
        super().__init__(daemon=True)
        self.out, self.done, self.stats, self.cpu_s = out, threading.Event(), None, None
        self.screenshot, self.at_s = screenshot, at_s
        self.rates: list[float] = []

    def run(self) -> None:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        log = self.out / "monitor.out"
        while not self.done.is_set() and not (log.exists() and "monitor: http" in log.read_text()):
            time.sleep(0.2)
        options = webdriver.ChromeOptions()
        options.binary_location = CHROMIUM
        for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
                     "--disable-background-networking", "--disable-component-update",
                     "--disable-sync", "--window-size=1400,1800"):  # fmt: skip
            options.add_argument(flag)
        service = Service(CHROMEDRIVER)
        driver = webdriver.Chrome(options=options, service=service)
        try:
            driver.get(f"http://127.0.0.1:{PORT}/")
            start = time.monotonic()
            while not self.done.is_set():
                self.stats = driver.execute_script("return window.monitorStats")
                self.stats["seconds"] = time.monotonic() - start
                # the page's own rate: updates over its last 2 s
                self.rates.append(len(self.stats["times"]) / 2.0)
                if self.screenshot is not None and self.stats["seconds"] >= self.at_s:
                    driver.execute_script(
                        "const w = document.getElementById('window'); w.value = '60';"
                        "w.dispatchEvent(new Event('change'));"
                    )
                    time.sleep(1.0)
                    driver.save_screenshot(str(self.screenshot))
                    self.screenshot = None
                time.sleep(1.0)
            pids = realtime._descendants(service.process.pid)
            self.cpu_s = sum((realtime._stat(p) or (0, 0.0))[1] for p in pids)
        finally:
            driver.quit()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", help="(default C1)")
    parser.add_argument("--no-browser", action="store_true", help="the monitor alone")
    parser.add_argument("--screenshot", type=Path, help="save the page here, --at seconds in")
    parser.add_argument("--at", type=float, default=60.0, help="(default 60)")
    parser.add_argument("--quick", action="store_true", help="the quick scenario, no browser")
    args = parser.parse_args()
    args.scenario = args.scenario or (realtime.QUICK_SCENARIO if args.quick else "C1")
    if args.quick:
        args.no_browser = True
    if not args.no_browser:
        missing = [b for b in (CHROMIUM, CHROMEDRIVER) if not Path(b).exists()]
        if missing:
            parser.error(
                f"no {', '.join(missing)}: install Debian's chromium and chromium-driver "
                "(and the [browser] extra), or measure the monitor alone with --no-browser"
            )
    results = {}
    with tempfile.TemporaryDirectory() as scratch:
        results["without"] = realtime.run_case(args.scenario, 0, [], Path(scratch) / "a")
        out = Path(scratch) / "b"
        page = None
        if not args.no_browser:
            page = Page(realtime.case_dir(out, args.scenario, 0), args.screenshot, args.at)
        if page is not None:
            page.start()
        live = ["--live", "--live-port", str(PORT)]
        results["with"] = realtime.run_case(args.scenario, 0, live, out)
        if page is not None:
            page.done.set()
            page.join(timeout=60)
    simulated = results["with"]["simulated_s"] or 1.0
    monitor_cpu = results["with"]["nodes"].get("monitor", {}).get("cpu_s")
    summary = {
        "scenario": args.scenario,
        "browser": page is not None,
        "monitor_cpu_s": monitor_cpu,
        "monitor_cpu_per_simulated_s": None
        if monitor_cpu is None
        else round(monitor_cpu / simulated, 4),
        "worst_overruns_pct": {k: r["worst_overruns_pct"] for k, r in results.items()},
        "worst_lateness_p99_ms": {k: r["worst_lateness_p99_ms"] for k, r in results.items()},
        "exit_status": {k: r["exit_status"] for k, r in results.items()},
        "targets": TARGETS,
    }
    if page is not None and page.stats:
        delays = sorted(page.stats["delays"])
        summary["browser_cpu_per_simulated_s"] = (
            None if page.cpu_s is None else round(page.cpu_s / simulated, 4)
        )
        summary["page_updates_per_s"] = {
            "whole_run": round(page.stats["updates"] / page.stats["seconds"], 2),
            "median_of_2s_windows": sorted(page.rates)[len(page.rates) // 2]
            if page.rates
            else None,
            "min_of_2s_windows": min(page.rates[2:], default=None),
        }
        summary["page_renders_per_s"] = round(page.stats["rendered"] / page.stats["seconds"], 2)
        if delays:
            summary["frame_to_screen_ms"] = {
                "median": round(delays[len(delays) // 2], 1),
                "p95": round(delays[int(0.95 * (len(delays) - 1))], 1),
                "max": round(delays[-1], 1),
            }
    summary["runs"] = results
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
