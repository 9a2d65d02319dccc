"""The run report: metrics.json, the figures (bench.analysis.figures) and report.md."""

from __future__ import annotations

from pathlib import Path

from bench.analysis.evaluate import brake_application, estimate_methods, evaluate
from bench.analysis.formatting import fmt, markdown_table
from bench.analysis.logs import RunData, load_run
from bench.codec import Catalogue
from bench.runtime.report import write_json


def make_report(
    run_dir: str | Path,
    catalogue: Catalogue | None = None,
    frames: dict[str, list[tuple[float, int, bytes]]] | None = None,
) -> dict:
    """Analyse a run directory; write metrics.json, figures/*.png and report.md
    (``frames``: its logs' frames as they read back, when the caller has them)."""
    catalogue = catalogue or Catalogue.load()
    run = load_run(run_dir, catalogue, frames)
    figures = run.run_dir / "figures"
    figures.mkdir(exist_ok=True)
    t0 = brake_application(run) or 0.0
    # matplotlib: only when figures are drawn
    from bench.analysis.figures import draw_data_figures, run_figures

    drawing = draw_data_figures(run, figures, t0)  # meanwhile, the metrics
    try:
        estimates = estimate_methods(run, catalogue)
        result = evaluate(run, catalogue, estimates=estimates)
    except BaseException:
        drawing.abandon()
        raise
    result["figures"] = run_figures(run, result, catalogue, figures, t0, estimates, drawing)
    write_json(run.run_dir / "metrics.json", result)
    (run.run_dir / "report.md").write_text(run_markdown(run, result))
    return result


def accuracy_summary(result: dict) -> list[str]:
    """A line per method for the terminal: its errors with the lag removed."""
    lines = []
    for method, a in (result.get("accuracy") or {}).items():
        s = a["lag_removed"]
        published = a.get("published_lag_s") or 0.0
        lines.append(
            f"accuracy of {method} ({'online' if a.get('online') else 'replayed'}"
            + (f", {published * 1e3:.0f} ms published lag" if published else "")
            + f", {a['lag_s'] * 1e3:.0f} ms lag removed): median {s['median']:.2f} %, "
            f"p95 {s['p95']:.2f} %, max {s['max']:.1f} %"
        )
    return lines


def run_markdown(run: RunData, result: dict) -> str:
    """report.md: the set-up, then each part of metrics.json as a table, then the figures."""
    lines = [
        *_setup_section(run.manifest),
        *_accuracy_section(result),
        *_braking_section(result),
        *_bus_section(result),
        *_nodes_section(result),
        *_faults_section(result.get("faults") or {}),
        "",
        "## Figures",
        "",
    ]
    for figure in result.get("figures", []):
        lines += [f"![{Path(figure).stem}]({figure})", ""]
    return "\n".join(lines) + "\n"


def _setup_section(manifest: dict) -> list[str]:
    scenario = manifest.get("scenario", {})
    outcome = manifest.get("outcome") or {}
    transport = manifest.get("transport", {})
    gateway = manifest.get("gateway") or {}
    return [
        f"# Bench run: {scenario.get('name')}",
        "",
        f"{scenario.get('description', '')}",
        "",
        f"* started {manifest.get('started')}, transport **{transport.get('name')}** "
        f"({transport.get('reason')})",
        f"* outcome: {'ok' if outcome.get('ok') else 'FAILED'} ({outcome.get('reason')})",
        f"* gateway: {1e3 * gateway.get('latency_s', 0):.0f} ms each way, "
        f"noise {dict(gateway.get('noise', []))}, "
        f"scale {gateway.get('noise_scale')}",
    ]


def _accuracy_section(result: dict) -> list[str]:
    lines = ["", "## Accuracy (design.md section 5)", ""]
    acc = result.get("accuracy") or {}
    if not acc:
        lines.append("No accuracy: the run has no braking phase with ground truth and estimates.")
        return lines
    rows = []
    for method, a in acc.items():
        how = "online" if a.get("online") else "replayed"
        published = a.get("published_lag_s") or 0.0
        for label, key in (
            ("no", "raw"),
            (f"yes ({a['lag_s'] * 1e3:.0f} ms, {a['lag_source']})", "lag_removed"),
        ):
            s = a[key]
            valid = a.get("valid_only") if key == "lag_removed" else None
            rows.append(
                [
                    f"{method} ({how})",
                    f"{published * 1e3:.0f} ms",
                    label,
                    fmt(s["median"]),
                    fmt(s["p95"]),
                    fmt(s["max"], 1),
                    fmt(s["rmse"], 4),
                    str(s["samples"]),
                    f"{fmt(valid['median'])} / {fmt(valid['p95'])}" if valid else "",
                    fmt(100 * a["coverage"], 1, " %") if valid and a.get("coverage") else "",
                ]
            )
    header = [
        "method",
        "published lag",
        "lag removed",
        "median %",
        "p95 %",
        "max %",
        "RMSE of μ",
        "samples",
        "valid only: median / p95 %",
        "coverage",
    ]
    lines += markdown_table(header, rows)
    lines += ["", "Per axle, lag removed (median / p95 %):", ""]
    axles = max(len(a["per_axle"]) for a in acc.values())
    lines += markdown_table(
        ["method", *(f"axle {i + 1}" for i in range(axles))],
        (
            [method, *(f"{fmt(x['median'])} / {fmt(x['p95'])}" for x in a["per_axle"])]
            for method, a in acc.items()
        ),
    )
    window = result.get("accuracy_window_s") or [0, 0]
    lines += [
        "",
        f"Window: {window[1] - window[0]:.1f} s, from 2 s after the brake command "
        "until 5 km/h, samples with μ ≥ 0.01. Online: the estimate the node sent; replayed: "
        "the method run offline on the recorded vehicle segment (the frames the estimator "
        "received). Each estimate is first aligned by its published lag (the fixed-lag "
        "method's estimate is of that much earlier), then the metric removes the lag it "
        "finds. The errors count every estimate a method produced; *valid only* leaves out "
        "those it flagged (the force not observable: a wheel held at zero or slower than the "
        "sensor resolves), and the coverage is the share of the scored samples with a valid "
        "estimate.",
        *_tradeoff_lines(result.get("lag_tradeoff") or []),
        *_available_lines(result.get("available")),
    ]
    return lines


def _available_lines(available: dict | None) -> list[str]:
    """The node's available-adhesion estimate against the plant's."""
    if available is None:
        return []
    if not available.get("valid"):
        return ["", f"Available adhesion, estimated: never valid ({available.get('why')})."]
    return [
        "",
        "Available adhesion, estimated (`AdhesionAvailableEstimate`, the peak of each axle's "
        "curve from its slides) against the plant's: from the first valid estimate on, "
        f"median {fmt(available['median'])} %, p95 **{fmt(available['p95'])} %**, max "
        f"{fmt(available['max'], 1)} %; valid {fmt(100 * available['coverage_after_first'], 1)}"
        f" % of the time after the first; first valid "
        f"{fmt(available['first_valid_after_window_start_s'], 1, ' s')} into the window; "
        f"{available['axles_with_an_estimate']} of {available['axles']} axles.",
    ]


def _tradeoff_lines(points: list[dict]) -> list[str]:
    if not points:
        return []
    lines = ["", "Accuracy against lag (`figures/lag.png`):", ""]
    lines += markdown_table(
        ["method", "published lag", "lag behind the truth", "median %", "p95 %", "coverage"],
        (
            [
                p["method"],
                f"{p['published_lag_s'] * 1e3:.0f} ms",
                f"{p['lag_behind_truth_s'] * 1e3:.0f} ms",
                fmt(p["median"]),
                fmt(p["p95"]),
                fmt(100 * p["coverage"], 1, " %") if p.get("coverage") is not None else "",
            ]
            for p in points
        ),
    )
    return lines


def _braking_section(result: dict) -> list[str]:
    stop = result.get("stopping") or {}
    return [
        "",
        "## Braking",
        "",
        f"* speed at the brake command: {fmt(stop.get('speed_at_command_kmh'), 1, ' km/h')}",
        f"* stopping distance: {fmt(stop.get('stopping_distance_m'), 1, ' m')} in "
        f"{fmt(stop.get('stopping_time_s'), 1, ' s')}",
        f"* WSP cycles (vents) per axle: {result.get('wsp_cycles')}",
        f"* air consumed: {fmt(result.get('air_consumed_nl'), 0, ' NL')}",
        *_wsp_lines(result.get("wsp")),
    ]


def _wsp_lines(wsp: dict | None) -> list[str]:
    """The WSP-test measures (bench.analysis.utilisation), README "The report"."""
    if wsp is None:
        return ["* WSP test: no available-adhesion ground truth in this run"]
    u = wsp["utilisation"]
    lines = [
        f"* adhesion utilisation: **{fmt(100 * u['car'], 1, ' %')}** (car; available adhesion "
        "turned into deceleration over the braking window)",
        f"* ideal adhesion-limited stop: {fmt(wsp['ideal_stopping_distance_m'], 0, ' m')}; "
        f"this run {fmt(wsp['stop_vs_ideal'], 2, ' ×')} of it",
        "",
    ]
    lines += markdown_table(
        ["axle", "utilisation", "longest lock", "deepest slip", "vents"],
        (
            [
                str(i + 1),
                fmt(100 * u["axles"][i], 1, " %"),
                fmt(wsp["longest_lock_s"][i], 2, " s"),
                fmt(wsp["deepest_slip_m_s"][i], 2, " m/s"),
                str(wsp["vents_per_axle"][i]),
            ]
            for i in range(len(u["axles"]))
        ),
    )
    return lines


def _bus_section(result: dict) -> list[str]:
    lines = ["", "## Bus", ""]
    lines += markdown_table(
        ["segment", "frames", "frames/s", "load measured", "load from the DBC"],
        (
            [
                name,
                str(b["frames"]),
                f"{b['frames_per_s']:.0f}",
                f"{100 * b['load_measured']:.1f} %",
                f"{100 * b['load_dbc']:.1f} %",
            ]
            for name, b in (result.get("bus_load") or {}).items()
        ),
    )
    lines.append("")
    lines += markdown_table(
        ["gateway direction", "configured", "measured median", "measured p99", "frames"],
        (
            [
                direction,
                f"{g['configured_ms']:.1f} ms",
                f"{g['median_ms']:.2f} ms",
                f"{g['p99_ms']:.2f} ms",
                str(g["matched_frames"]),
            ]
            for direction, g in (result.get("gateway_latency") or {}).items()
        ),
    )
    return lines


def _nodes_section(result: dict) -> list[str]:
    lines = ["", "## Nodes", ""]
    lines += markdown_table(
        ["node", "ticks", "overruns", "lateness p99", "frames accepted", "rejected"],
        (
            [
                name,
                fmt(n["ticks"]),
                fmt(n["overruns"]),
                fmt(n["lateness_p99_ms"], 3, " ms"),
                fmt(n["rx_accepted"]),
                fmt(n["rx_rejected"]),
            ]
            for name, n in (result.get("nodes") or {}).items()
        ),
    )
    return lines


def _faults_section(f: dict) -> list[str]:
    lines = ["", "## Faults", ""]
    lines.append(
        f"* run {'**degraded**' if f.get('degraded') else 'not degraded'}; "
        f"on node failure: {f.get('on_node_failure') or 'n/a'}"
    )
    events = f.get("events") or []
    if events:
        lines.append("")
        lines += markdown_table(
            ["t (s)", "node", "what", "action", "back after", "estimator right again after"],
            (
                [
                    fmt(e.get("scenario_time_s"), 1),
                    str(e.get("node")),
                    str(e.get("what", "")).split(":")[0],
                    str(e.get("action")),
                    fmt(e.get("back_after_s"), 2, " s"),
                    fmt(e.get("reconverged_after_s"), 2, " s"),
                ]
                for e in events
            ),
        )
    timeouts = {k: v for k, v in (f.get("timeouts") or {}).items() if v}
    lines.append(f"* input timeouts per node: {timeouts or 'none'}")
    for node, reactions in (f.get("reactions") or {}).items():
        shown = {k: v for k, v in reactions.items() if v and (not isinstance(v, list) or any(v))}
        if shown:
            lines.append(f"* {node}: {shown}")
    degraded = {k: v for k, v in (f.get("degraded_heartbeat_s") or {}).items() if v}
    lines.append(f"* heartbeat DEGRADED or FAULT (s): {degraded or 'never'}")
    return lines
