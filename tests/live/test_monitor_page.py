"""``bench monitor`` in a real browser: a short real run with the live page, and a recorded
run played back through it (headless Chromium, Selenium)."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from ..conftest import Processes, wait_until
from ..support.cli import bench
from .conftest import console_errors, free_port, screenshot

#: wall-clock rigs: real node processes on a real bus (pytest -m realtime)
pytestmark = pytest.mark.realtime

PANELS = (
    "panel-speed",
    "panel-pressure",
    "panel-adhesion",
    "panel-wsp",
    "panel-error",
    "panel-health",
    "panel-bus",
)
PLOTS = ("plot-speed", "plot-pressure", "plot-mu1", "plot-mu2", "plot-mu3", "plot-mu4")
TABLES = ("valves", "wsp", "errors", "nodes", "bus", "latency")


def _js(driver, script: str):
    return driver.execute_script(script)


def _frames_on_page(driver) -> int:
    cells = _js(
        driver,
        "return [...document.querySelectorAll('#bus tbody tr')].map(r => r.cells[1].textContent)",
    )
    return sum(int(c) for c in cells if c.isdigit())


def _node_status(driver, node: str) -> str | None:
    return _js(
        driver,
        "for (const r of document.querySelectorAll('#nodes tbody tr'))"
        f" if (r.cells[0].textContent === '{node}') return r.cells[1].textContent; return null;",
    )


def _assert_every_panel_renders(driver) -> None:
    for panel in PANELS:
        element = driver.find_element("id", panel)
        assert element.is_displayed() and element.text.strip(), panel
    for plot in PLOTS:
        # plotly has drawn it: its SVG with at least one line of data
        paths = _js(
            driver, f"return document.querySelectorAll('#{plot} .scatterlayer path').length"
        )
        assert paths > 0, plot
    for table in TABLES:
        rows = _js(driver, f"return document.querySelectorAll('#{table} tbody tr').length")
        assert rows > 0, table


def _wait_for_page(driver, url: str, mode: str) -> None:
    driver.get(url)
    wait_until(lambda: _js(driver, "return window.monitorStats.rendered") >= 3, 30, "renders")
    assert driver.find_element("id", "mode").text == mode


@pytest.mark.timeout(300)
def test_live_page_of_a_real_run(tmp_path: Path, udp_port: int, procs: Processes, browser) -> None:
    port = free_port()
    out = tmp_path / "run"
    run = procs.spawn(
        ["-m", "bench", "run", "--scenario", "C1", "--live", "--live-port", str(port),
         "--transport", "udp_multicast", "--udp-port", str(udp_port), "--out", str(out),
         "--no-report", "--max-overruns", "0.2"],
        "run",
    )  # fmt: skip
    wait_until(lambda: "live: http" in procs.log(run) or run.poll() is not None, 60, "the URL")
    url = next(line.split()[1] for line in procs.log(run).splitlines() if line.startswith("live:"))
    assert url == f"http://127.0.0.1:{port}/"
    _wait_for_page(browser, url, "live")
    wait_until(lambda: _node_status(browser, "driver") == "OK", 60, "the scenario to start")
    wait_until(lambda: _js(browser, "return window.monitorStats.rendered") >= 10, 30, "renders")
    _assert_every_panel_renders(browser)
    # values change as frames arrive
    frames, t = _frames_on_page(browser), browser.find_element("id", "time").text
    wait_until(lambda: _frames_on_page(browser) > frames + 1000, 10, "frames to be counted")
    wait_until(lambda: browser.find_element("id", "time").text != t, 10, "the time to move")
    assert all(_node_status(browser, n) == "OK" for n in ("plant", "brake_unit", "gateway"))
    # a node killed mid-run is FAULT on the page within 2 s
    pid = int((out / "nodes" / "brake_unit.ready").read_text())
    os.kill(pid, signal.SIGKILL)
    killed = time.monotonic()
    wait_until(lambda: _node_status(browser, "brake_unit") == "FAULT", 2.0, "FAULT on the page")
    print(f"brake_unit FAULT on the page {time.monotonic() - killed:.2f} s after the kill")
    stats = _js(browser, "return window.monitorStats")
    delays = sorted(stats["delays"])
    print(
        f"updates {stats['updates']}, renders {stats['rendered']}, frame to screen median "
        f"{delays[len(delays) // 2]:.0f} ms, max {delays[-1]:.0f} ms"
    )
    screenshot(browser, "monitor-live")
    assert console_errors(browser) == []
    os.killpg(run.pid, signal.SIGINT)
    run.wait(timeout=60)
    report = json.loads((out / "monitor.json").read_text())
    assert report["host"]["frames"]["plant"] > 1000  # it counted the run's frames to the end


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("recorded") / "smoke"
    result = bench("run", "--lockstep", "--scenario", "smoke", "--no-report", "--out", str(out))
    assert result.returncode == 0, result.stdout[-2000:]
    return out


@pytest.mark.timeout(180)
def test_playback_of_a_recorded_run(recorded: Path, procs: Processes, browser) -> None:
    port = free_port()
    player = procs.spawn(
        ["-m", "bench", "monitor", str(recorded), "--port", str(port), "--speed", "2"], "monitor"
    )
    wait_until(lambda: "monitor: http" in procs.log(player), 30, "the URL")
    _wait_for_page(browser, f"http://127.0.0.1:{port}/", "playback")
    wait_until(lambda: float(browser.find_element("id", "time").text or 0) > 3, 30, "playback")
    assert browser.find_element("id", "playback").is_displayed()
    # pause: the time stands while updates go on; resume: it moves again. Paused first,
    # with most of the 19 s recording still to play (at twice real time it ends 9 s after
    # the start: on a slow day the panels' checks took that long, and there was nothing
    # left to resume)
    browser.find_element("id", "pause").click()
    wait_until(lambda: browser.find_element("id", "pause").text == "resume", 5, "paused")
    held = browser.find_element("id", "time").text
    updates = _js(browser, "return window.monitorStats.updates")
    wait_until(
        lambda: _js(browser, "return window.monitorStats.updates") > updates + 5, 10, "updates"
    )
    assert browser.find_element("id", "time").text == held
    browser.find_element("id", "pause").click()
    wait_until(lambda: browser.find_element("id", "time").text != held, 5, "playing again")
    _assert_every_panel_renders(browser)
    screenshot(browser, "monitor-playback")
    assert console_errors(browser) == []
