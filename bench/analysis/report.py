"""The run report: metrics.json, figures in the style of the seed paper, and report.md.

Figures (PNG, in ``figures/``):

* ``adhesion.png``: true and estimated adhesion coefficient per axle (paper Figs. 3, 6, 7),
  with the Kalman baseline;
* ``error.png``: percentage error after the lag is removed (paper Figs. 8, 9);
* ``speeds.png``: axle speeds (as measured, times the assumed radius) against train speed;
* ``pressures.png``: brake cylinder pressures with the anti-slip valve states.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from bench.analysis.evaluate import (
    AXLES,
    baseline_estimates,
    brake_application,
    evaluate,
    online_estimates,
    truth,
)
from bench.analysis.logs import RunData, load_run
from bench.codec import Catalogue
from bench.runtime.process import write_json

FIGURES = ("adhesion", "error", "speeds", "pressures")


def make_report(run_dir: str | Path, catalogue: Catalogue | None = None) -> dict:
    """Analyse a run directory; write metrics.json, figures/*.png and report.md."""
    catalogue = catalogue or Catalogue.load()
    run = load_run(run_dir, catalogue)
    result = evaluate(run, catalogue)
    figures = run.run_dir / "figures"
    figures.mkdir(exist_ok=True)
    t0 = brake_application(run) or 0.0
    result["figures"] = _figures(run, result, catalogue, figures, t0)
    write_json(run.run_dir / "metrics.json", result)
    (run.run_dir / "report.md").write_text(_markdown(run, result))
    return result


def _figures(run: RunData, result: dict, catalogue: Catalogue, out: Path, t0: float) -> list:
    made = []
    gt = truth(run)
    if gt is not None:
        t_truth, mu_truth = gt
        t_est, mu_est = online_estimates(run)
        t_base, mu_base = baseline_estimates(run, catalogue, result.get("pressure_delay_s"))
        fig, axes = plt.subplots(AXLES, 1, figsize=(10, 9), sharex=True)
        for i, ax in enumerate(axes):
            ax.plot(t_truth - t0, mu_truth[i], color="black", lw=1.0, label="theoretical (plant)")
            ax.plot(t_est[i] - t0, mu_est[i], color="tab:red", lw=0.9, label="estimated (paper)")
            ax.plot(
                t_base[i] - t0,
                mu_base[i],
                color="tab:blue",
                lw=0.7,
                ls="--",
                label="Kalman baseline",
            )
            ax.set_ylabel(f"axle {i + 1}  μ")
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[-1].set_xlabel("time after the brake command (s)")
        fig.suptitle(f"Adhesion coefficient, theoretical and estimated: {_title(run)}")
        made.append(_save(fig, out / "adhesion.png"))
        acc = (result.get("accuracy") or {}).get("paper")
        if acc is not None:
            lag = acc["lag_s"]
            start, end = acc["window_s"]
            fig, axes = plt.subplots(AXLES, 1, figsize=(10, 8), sharex=True)
            for i, ax in enumerate(axes):
                grid = np.arange(start, end, 0.01)
                true = np.interp(grid, t_truth, mu_truth[i])
                est = np.interp(grid + lag, t_est[i], mu_est[i])
                keep = true >= 0.01
                pct = np.where(keep, (true - est) / np.where(keep, true, 1.0) * 100, np.nan)
                ax.plot(grid - t0, pct, color="tab:red", lw=0.7)
                ax.axhline(5, color="grey", ls=":")
                ax.axhline(-5, color="grey", ls=":")
                ax.set_ylim(-30, 30)
                ax.set_ylabel(f"axle {i + 1}  %")
                ax.grid(alpha=0.3)
            axes[-1].set_xlabel("time after the brake command (s)")
            fig.suptitle(
                f"Percentage error after removing the {lag * 1e3:.0f} ms lag (±5 % dotted)"
            )
            made.append(_save(fig, out / "error.png"))
    train = run.series("plant", "GroundTruthTrain")
    radius = run.manifest.get("scenario", {}).get("estimator", {}).get("wheel_radius_m") or 0.42
    if train is not None:
        fig, ax = plt.subplots(figsize=(10, 4.5))
        ax.plot(train.t - t0, 3.6 * train["Speed"], color="black", lw=1.4, label="train (plant)")
        for i in range(AXLES):
            s = run.series("vehicle", f"AxleSpeed{i + 1}")
            if s is not None:
                ax.plot(s.t - t0, 3.6 * radius * s["Omega"], lw=0.6, label=f"axle {i + 1}")
        ax.set_xlabel("time after the brake command (s)")
        ax.set_ylabel("km/h")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        ax.set_title("Axle speeds (received by the vehicle segment) and train speed")
        made.append(_save(fig, out / "speeds.png"))
    fig, axes = plt.subplots(AXLES, 1, figsize=(10, 8), sharex=True)
    for i, ax in enumerate(axes):
        s = run.series("vehicle", f"BrakeCylinderPressure{i + 1}")
        if s is None:
            continue
        t = s.t - t0
        ax.plot(t, s["Pressure"], color="black", lw=0.8)
        top = max(50.0, float(np.max(s["Pressure"])) * 1.05)
        ax.fill_between(
            t,
            0,
            top,
            where=s["ValveState"] == 2,
            color="tab:red",
            alpha=0.25,
            step="post",
            label="vent",
        )
        ax.fill_between(
            t,
            0,
            top,
            where=s["ValveState"] == 1,
            color="tab:orange",
            alpha=0.2,
            step="post",
            label="hold",
        )
        ax.set_ylabel(f"axle {i + 1}  kPa")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time after the brake command (s)")
    fig.suptitle("Brake cylinder pressure and anti-slip valve state")
    made.append(_save(fig, out / "pressures.png"))
    made += _restart_figures(run, result, out, t0)
    return made


def _restart_figures(run: RunData, result: dict, out: Path, t0: float) -> list:
    """The estimate around each estimator restart: how long until it is right again."""
    made = []
    events = (result.get("faults") or {}).get("events") or []
    gt = truth(run)
    for k, e in enumerate(
        x for x in events if x.get("back_epoch") and x.get("node") == "estimator"
    ):
        if gt is None:
            break
        t_truth, mu_truth = gt
        t_est, mu_est = online_estimates(run)
        died, back = e["detected_epoch"], e["back_epoch"]
        fig, axes = plt.subplots(AXLES, 1, figsize=(10, 8), sharex=True)
        for i, ax in enumerate(axes):
            near = (t_truth > died - 3) & (t_truth < back + 5)
            ax.plot(t_truth[near] - t0, mu_truth[i][near], color="black", lw=1.0, label="truth")
            near = (t_est[i] > died - 3) & (t_est[i] < back + 5)
            ax.plot(t_est[i][near] - t0, mu_est[i][near], color="tab:red", lw=0.9, label="estimate")
            ax.axvline(died - t0, color="grey", ls="--", lw=0.8)
            ax.axvline(back - t0, color="tab:blue", ls=":", lw=0.8)
            per_axle = e.get("reconverged_per_axle_s") or []
            if i < len(per_axle):
                ax.axvline(back + per_axle[i] - t0, color="tab:green", lw=0.8)
            ax.set_ylabel(f"axle {i + 1}  μ")
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[-1].set_xlabel(
            "time after the brake command (s): dashed killed (detected), dotted first frame "
            "of the new process, green within 5 % again"
        )
        fig.suptitle(
            f"Estimator restart at {died - t0:.1f} s: right again "
            f"{_fmt(e.get('reconverged_after_s'), 2, ' s')} after its first frame"
        )
        made.append(_save(fig, out / f"estimator-restart-{k + 1}.png"))
    return made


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
                f"| {_fmt(e.get('scenario_time_s'), 1)} | {e.get('node')} | {what} | "
                f"{e.get('action')} | {_fmt(e.get('back_after_s'), 2, ' s')} | "
                f"{_fmt(e.get('reconverged_after_s'), 2, ' s')} |"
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


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=90)

    plt.close(fig)
    return f"figures/{path.name}"


def _title(run: RunData) -> str:
    scenario = run.manifest.get("scenario", {})
    short = scenario.get("description", "").split(":")[0]
    return f"{scenario.get('name', '?')} ({short})"


def _fmt(value, digits: int = 2, unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"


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
                    f"| {method} | {label} | {_fmt(s['median'])} | {_fmt(s['p95'])} | "
                    f"{_fmt(s['max'], 1)} | {_fmt(s['rmse'], 4)} | {s['samples']} |"
                )
        lines += ["", "Per axle, lag removed (median / p95 %):", ""]
        lines.append("| method | " + " | ".join(f"axle {i + 1}" for i in range(AXLES)) + " |")
        lines.append("| --- " * (AXLES + 1) + "|")
        for method, a in acc.items():
            cells = [f"{_fmt(x['median'])} / {_fmt(x['p95'])}" for x in a["per_axle"]]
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
        f"* speed at the brake command: {_fmt(stop.get('speed_at_command_kmh'), 1, ' km/h')}",
        f"* stopping distance: {_fmt(stop.get('stopping_distance_m'), 1, ' m')} in "
        f"{_fmt(stop.get('stopping_time_s'), 1, ' s')}",
        f"* WSP cycles (vents) per axle: {result.get('wsp_cycles')}",
        f"* air consumed: {_fmt(result.get('air_consumed_nl'), 0, ' NL')}",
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
            f"| {name} | {_fmt(n['ticks'])} | {_fmt(n['overruns'])} | "
            f"{_fmt(n['lateness_p99_ms'], 3, ' ms')} | {_fmt(n['rx_accepted'])} | "
            f"{_fmt(n['rx_rejected'])} |"
        )
    lines += _faults_markdown(result.get("faults") or {})
    lines += ["", "## Figures", ""]
    for figure in result.get("figures", []):
        lines += [f"![{Path(figure).stem}]({figure})", ""]
    return "\n".join(lines) + "\n"
