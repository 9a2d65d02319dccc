"""The files of a sweep directory: results.csv, results.json, the heat maps and report.md."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

from bench.analysis.formatting import fmt, markdown_table
from bench.runtime.report import write_json


def write_results(out: Path, rows: Sequence[dict], settings: dict) -> None:
    """Write the sweep directory ``out`` of ``rows`` (one per point) run with ``settings``."""
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "results.csv", rows)
    write_json(out / "results.json", {"settings": settings, "points": list(rows)})
    from bench.analysis.sweep_figures import heatmaps  # matplotlib: only when drawn

    figures = heatmaps(out / "figures", rows, settings["methods"])
    (out / "report.md").write_text(sweep_markdown(rows, settings, figures))


def write_csv(path: Path, rows: Sequence[dict]) -> None:
    """One line per point; a failed point's row has its error and blanks."""
    with path.open("w", newline="") as handle:
        fields = list(dict.fromkeys(k for row in rows for k in row))  # error rows lack some
        writer = csv.DictWriter(handle, fieldnames=fields, restval="")
        writer.writeheader()
        writer.writerows(rows)


def sweep_markdown(rows: Sequence[dict], settings: dict, figures: Sequence[str]) -> str:
    """report.md: what ran, a line per point, the heat maps."""
    methods = settings["methods"]
    failed = [r for r in rows if "error" in r]
    simulated = sum(r.get("simulated_s", 0.0) for r in rows)
    summary = (
        f"{len(rows)} of {settings['points']} lock-step points, {settings['wall_s']:.0f} s "
        f"wall ({settings['executor']}, {settings.get('jobs') or 'all'} workers), "
        f"{simulated:.0f} s simulated"
        + (", interrupted" if settings.get("interrupted") else "")
        + (f", {len(failed)} failed (see the error column of results.csv)" if failed else "")
        + ". Errors are percentage errors of mu with the lag removed (design.md section 5)."
    )
    header = ["condition", "WSP", "latency ms", "noise", "seed"]
    for m in methods:
        header += [f"{m} median %", f"{m} p95 %"]
    header += ["stop m", "WSP cycles/axle", "utilisation %", "stop / ideal", "longest lock s"]
    table = markdown_table(header, (_point_cells(r, methods) for r in rows))
    lines = ["# Sweep", "", summary, "", *_beyond_the_paper(rows, methods), *table, ""]
    lines += _wsp_comparison(rows)
    lines += [f"![{Path(f).stem}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def _beyond_the_paper(rows: Sequence[dict], methods: Sequence[str]) -> list[str]:
    """How often the fixed-lag method's p95 is below the paper's, and where it is not."""
    if "paper" not in methods or "fixed-lag" not in methods:
        return []
    both = [
        r
        for r in rows
        if _measured(r.get("paper_p95")) is not None
        and _measured(r.get("fixed-lag_p95")) is not None
    ]
    if not both:
        return []
    better = [r for r in both if r["fixed-lag_p95"] < r["paper_p95"]]
    worse = [r for r in both if r not in better]
    line = (
        f"The fixed-lag method's p95 is below the paper's method's at {len(better)} of "
        f"{len(both)} points ({100 * len(better) / len(both):.0f} %)"
    )
    if worse:
        line += "; not at " + ", ".join(
            f"{r['condition']} {r['latency_ms']:g} ms × {r['noise_scale']:g} "
            f"({fmt(r['fixed-lag_p95'])} against {fmt(r['paper_p95'])} %)"
            for r in worse[:12]
        )
        line += " …" if len(worse) > 12 else ""
    return [line + ".", ""]


def _wsp_comparison(rows: Sequence[dict]) -> list[str]:
    """With more than one WSP: each point's utilisation and longest lock per WSP, side by
    side, and the difference to the first (alphabetical) one."""
    wsps = sorted({r["wsp"] for r in rows if "wsp" in r and "error" not in r})
    if len(wsps) < 2:
        return []
    by_point: dict[tuple, dict[str, dict]] = {}
    for r in rows:
        if "error" not in r:
            key = (r["condition"], r["latency_ms"], r["noise_scale"], r["seed"])
            by_point.setdefault(key, {})[r["wsp"]] = r
    header = ["condition", "latency ms", "noise", "seed"]
    header += [f"{w} utilisation %" for w in wsps] + [f"{w} lock s" for w in wsps]
    header += [f"{w} − {wsps[0]}" for w in wsps[1:]]
    body = []
    for (condition, latency, noise, seed), runs in sorted(by_point.items()):
        u = {w: _measured(runs[w].get("utilisation")) if w in runs else None for w in wsps}
        cells = [condition, f"{latency:g}", f"{noise:g}", str(seed)]
        cells += [fmt(u[w], 1) for w in wsps]
        locks = [_measured(runs[w].get("longest_lock_s")) if w in runs else None for w in wsps]
        cells += [fmt(lock, 2) for lock in locks]
        for w in wsps[1:]:
            both = u[w] is not None and u[wsps[0]] is not None
            cells.append(fmt(u[w] - u[wsps[0]], 1) if both else "-")
        body.append(cells)
    return ["## WSPs side by side", "", *markdown_table(header, body), ""]


def _point_cells(row: dict, methods: Sequence[str]) -> list[str]:
    cells = [
        row["condition"],
        str(row.get("wsp", "-")),
        f"{row['latency_ms']:g}",
        f"{row['noise_scale']:g}",
        str(row["seed"]),
    ]
    for m in methods:
        cells += [fmt(_measured(row.get(f"{m}_median"))), fmt(_measured(row.get(f"{m}_p95")))]
    cells += [
        fmt(_measured(row.get("stopping_distance_m")), 0),
        fmt(_measured(row.get("wsp_cycles")), 0),
        fmt(_measured(row.get("utilisation")), 1),
        fmt(_measured(row.get("stop_vs_ideal")), 2),
        fmt(_measured(row.get("longest_lock_s")), 2),
    ]
    return cells


def _measured(value: object) -> object:
    """None for a statistic a point has no value of (missing, or NaN in a row)."""
    return None if isinstance(value, float) and math.isnan(value) else value
