"""The run report: metrics.json, the figures (bench.analysis.figures) and report.md."""

from __future__ import annotations

from pathlib import Path

from bench.analysis.evaluate import AXLES, brake_application, evaluate
from bench.analysis.figures import run_figures
from bench.analysis.formatting import fmt
from bench.analysis.logs import RunData, load_run
from bench.codec import Catalogue
from bench.runtime.process import write_json


def make_report(run_dir: str | Path, catalogue: Catalogue | None = None) -> dict:
    """Analyse a run directory; write metrics.json, figures/*.png and report.md."""
    catalogue = catalogue or Catalogue.load()
    run = load_run(run_dir, catalogue)
    result = evaluate(run, catalogue)
    figures = run.run_dir / "figures"
    figures.mkdir(exist_ok=True)
    t0 = brake_application(run) or 0.0
    result["figures"] = run_figures(run, result, catalogue, figures, t0)
    write_json(run.run_dir / "metrics.json", result)
    (run.run_dir / "report.md").write_text(_markdown(run, result))
    return result


def _faults_markdown(f: dict) -> list[str]:
    lines = ["", "## Faults", ""]
    lines.append(
        f"* run {'**degraded**' if f.get('degraded') else 'not degraded'}; "
        f"on node failure: {f.get('on_node_failure') or 'n/a'}"
    )
    events = f.get("events") or []
    if events:
        lines += [
            "",
            "| t (s) | node | what | action | back after | estimator right again after |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for e in events:
            what = str(e.get("what", "")).split(":")[0]
            lines.append(
                f"| {fmt(e.get('scenario_time_s'), 1)} | {e.get('node')} | {what} | "
                f"{e.get('action')} | {fmt(e.get('back_after_s'), 2, ' s')} | "
                f"{fmt(e.get('reconverged_after_s'), 2, ' s')} |"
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


def _markdown(run: RunData, result: dict) -> str:
    m = run.manifest
    scenario = m.get("scenario", {})
    outcome = m.get("outcome") or {}
    lines = [
        f"# Bench run: {scenario.get('name')}",
        "",
        f"{scenario.get('description', '')}",
        "",
        f"* started {m.get('started')}, transport **{m.get('transport', {}).get('name')}** "
        f"({m.get('transport', {}).get('reason')})",
        f"* outcome: {'ok' if outcome.get('ok') else 'FAILED'} ({outcome.get('reason')})",
        f"* gateway: {1e3 * (m.get('gateway') or {}).get('latency_s', 0):.0f} ms each way, "
        f"noise {dict((m.get('gateway') or {}).get('noise', []))}, "
        f"scale {(m.get('gateway') or {}).get('noise_scale')}",
        "",
        "## Accuracy (design.md section 5)",
        "",
    ]
    acc = result.get("accuracy") or {}
    if acc:
        lines += [
            "| method | lag removed | median % | p95 % | max % | RMSE of μ | samples |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]
        for method, a in acc.items():
            for label, key in (
                ("no", "raw"),
                (f"yes ({a['lag_s'] * 1e3:.0f} ms, {a['lag_source']})", "lag_removed"),
            ):
                s = a[key]
                lines.append(
                    f"| {method} | {label} | {fmt(s['median'])} | {fmt(s['p95'])} | "
                    f"{fmt(s['max'], 1)} | {fmt(s['rmse'], 4)} | {s['samples']} |"
                )
        lines += ["", "Per axle, lag removed (median / p95 %):", ""]
        lines.append("| method | " + " | ".join(f"axle {i + 1}" for i in range(AXLES)) + " |")
        lines.append("| --- " * (AXLES + 1) + "|")
        for method, a in acc.items():
            cells = [f"{fmt(x['median'])} / {fmt(x['p95'])}" for x in a["per_axle"]]
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        window = result.get("accuracy_window_s") or [0, 0]
        lines += [
            "",
            f"Window: {window[1] - window[0]:.1f} s, from 2 s after the brake command "
            "until 5 km/h, samples with μ ≥ 0.01. The Kalman baseline ran offline on the "
            "recorded vehicle segment: the frames the estimator received.",
        ]
    else:
        lines.append("No accuracy: the run has no braking phase with ground truth and estimates.")
    stop = result.get("stopping") or {}
    lines += [
        "",
        "## Braking",
        "",
        f"* speed at the brake command: {fmt(stop.get('speed_at_command_kmh'), 1, ' km/h')}",
        f"* stopping distance: {fmt(stop.get('stopping_distance_m'), 1, ' m')} in "
        f"{fmt(stop.get('stopping_time_s'), 1, ' s')}",
        f"* WSP cycles (vents) per axle: {result.get('wsp_cycles')}",
        f"* air consumed: {fmt(result.get('air_consumed_nl'), 0, ' NL')}",
        "",
        "## Bus",
        "",
        "| segment | frames | frames/s | load measured | load from the DBC |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, b in (result.get("bus_load") or {}).items():
        lines.append(
            f"| {name} | {b['frames']} | {b['frames_per_s']:.0f} | "
            f"{100 * b['load_measured']:.1f} % | {100 * b['load_dbc']:.1f} % |"
        )
    lines += [
        "",
        "| gateway direction | configured | measured median | measured p99 | frames |",
        "| --- | --- | --- | --- | --- |",
    ]
    for direction, g in (result.get("gateway_latency") or {}).items():
        lines.append(
            f"| {direction} | {g['configured_ms']:.1f} ms | {g['median_ms']:.2f} ms | "
            f"{g['p99_ms']:.2f} ms | {g['matched_frames']} |"
        )
    lines += [
        "",
        "## Nodes",
        "",
        "| node | ticks | overruns | lateness p99 | frames accepted | rejected |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, n in (result.get("nodes") or {}).items():
        lines.append(
            f"| {name} | {fmt(n['ticks'])} | {fmt(n['overruns'])} | "
            f"{fmt(n['lateness_p99_ms'], 3, ' ms')} | {fmt(n['rx_accepted'])} | "
            f"{fmt(n['rx_rejected'])} |"
        )
    lines += _faults_markdown(result.get("faults") or {})
    lines += ["", "## Figures", ""]
    for figure in result.get("figures", []):
        lines += [f"![{Path(figure).stem}]({figure})", ""]
    return "\n".join(lines) + "\n"
