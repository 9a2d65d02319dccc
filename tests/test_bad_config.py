"""Bad configuration at every entry point: one line, exit status 2, nothing started.

Each case runs the real command line in a subprocess and checks that stderr is exactly one
line, starting with ``error:`` and naming the problem (the file and field, the flag or the
value), with no traceback; and that nothing was started: the files the test wrote are all
there is in its directory afterwards (``--out`` absent or empty, no node ready file or
report). Unit-level checks of the same errors live in tests/test_config.py.
"""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import pytest

from bench.vehicle import VEHICLES_DIR

from .conftest import REPO

EMU_CAR = (VEHICLES_DIR / "emu_car.toml").read_text()

#: What each test writes into its directory; ``{tmp}`` is that directory.
FILES = {
    "syntax.toml": "[gateway\nlatency_ms = 5\n",
    "top_field.toml": "colour = 'red'\n",
    "gateway_field.toml": "[gateway]\nlatncy_ms = 5\n",
    "train_field.toml": "[train]\nspeed = 3\n",
    "wrong_type.toml": "[train]\ninitial_speed_kmh = 'fast'\n",
    "negative_latency.toml": "[gateway]\nlatency_ms = -5\n",
    "rule_latency.toml": "[[gateway.rule]]\nmessages = ['AxleSpeed']\nlatency_ms = -1\n",
    "nan_latency.toml": "[gateway]\nlatency_ms = nan\n",
    "inf_jitter.toml": "[gateway]\njitter_ms = inf\n",
    "noise_signal.toml": '[gateway.noise]\n"AxleSpeed.Speed" = 0.1\n',
    "rule_message.toml": "[[gateway.rule]]\nmessages = ['Nonsense']\ndrop = 0.1\n",
    "rule_field.toml": "[[gateway.rule]]\nmessages = ['AxleSpeed']\ndelay_ms = 5\n",
    "icy.toml": "[adhesion]\ncondition = 'icy'\n",
    "fuzzy_wsp.toml": "[brake_unit]\nwsp = 'fuzzy'\n",
    "radii.toml": "[train]\nwheel_radius_m = [0.42, 0.42]\n",
    "with_car.toml": "vehicle = '{tmp}/car.toml'\n",
    "car.toml": EMU_CAR.replace("count = 4", "count = 4\nnoise = 1"),
    "broken.dbc": 'VERSION ""\nBO_ garbage here\n',
    "binary.dbc": "\x00\x01\x02 not a DBC \x7f",
    "empty.dbc": 'VERSION ""\n',
    "segments_only.dbc": 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_:\n\n'
    'BA_DEF_ BU_ "BenchSegment" ENUM "plant","vehicle","both";\n',
    "runs/bad_json/manifest.json": "{\n",
    "runs/not_object/manifest.json": "[]\n",
}

ENTRY = {
    "run": ["bench", "run"],
    "lockstep": ["bench", "run", "--lockstep"],
    "sweep": ["bench", "sweep", "--latency", "0ms", "--noise", "0", "--jobs", "1"],
    "report": ["bench", "report"],
    "agent": ["bench", "agent"],
    "monitor": ["bench", "monitor"],
    "plant": ["plant"],
    "brake_unit": ["brake_unit_emulator"],
    "estimator": ["estimator_node"],
    "gateway": ["bench.gateway"],
    "driver": ["bench.driver"],
    "recorder": ["bench.recorder"],
}
#: Options added per entry point: where to write (which must stay empty), a bounded run.
NODE = "--ready-file {tmp}/node.ready --report {tmp}/node.json --duration 3"
EXTRA = {
    "run": "--out {tmp}/out",
    "lockstep": "--out {tmp}/out",
    "sweep": "--out {tmp}/out --no-progress",
    "report": "",
    "agent": "--runs {tmp}/out",
    "monitor": "--port 0 --duration 3",
    "recorder": "--out {tmp}/out " + NODE,
}


def case(name: str, entry: str, args: str, *needles: str) -> object:
    """``entry`` run with ``args`` fails with one line containing every one of ``needles``."""
    return pytest.param(entry, args, needles, id=f"{entry}-{name}")


SOCKETCAN = "--transport socketcan --segment-channel plant=nosuchcan9"
CASES = [
    # bench run (real time): all checked before the recorder, gateway and nodes start
    case("toml-syntax", "run", "--scenario {tmp}/syntax.toml {bus}", "syntax.toml", "not valid"),
    case("unknown-top-field", "run", "--scenario {tmp}/top_field.toml {bus}", "colour: unknown"),
    case(
        "negative-latency",
        "run",
        "--scenario {tmp}/negative_latency.toml {bus}",
        "negative_latency.toml",
        "gateway.latency_ms: must be >= 0",
    ),
    case(
        "negative-rule-latency",
        "run",
        "--scenario {tmp}/rule_latency.toml {bus}",
        "rule_latency.toml",
        "gateway.rule[0].latency_ms: must be >= 0",
    ),
    case("negative-latency-flag", "run", "--latency=-5ms {bus}", "--latency", ">= 0", "-5ms"),
    case("negative-latency-flag-spaced", "run", "--latency -5ms {bus}", "--latency", "=VALUE"),
    case("nan-noise-flag", "run", "--noise AxleSpeed.Omega=nan {bus}", "--noise", "=nan"),
    case("unknown-signal-flag", "run", "--noise AxleSpeed.Speed=1 {bus}", "--noise", "'Speed'"),
    case(
        "unknown-rule-message",
        "run",
        "--scenario {tmp}/rule_message.toml {bus}",
        "rule_message.toml",
        "gateway.rule[0].messages",
        "'Nonsense'",
    ),
    case("bad-vehicle", "run", "--scenario {tmp}/with_car.toml {bus}", "car.toml", "wheelset.no"),
    case("radii-vs-axles", "run", "--scenario {tmp}/radii.toml {bus}", "radii.toml", "wheel_rad"),
    case("missing-scenario", "run", "--scenario {tmp}/nothing.toml {bus}", "not found", "nothi"),
    case("broken-dbc", "run", "--dbc {tmp}/broken.dbc {bus}", "cannot load DBC", "broken.dbc"),
    case("zero-heartbeat-timeout", "run", "--heartbeat-timeout 0 {bus}", "--heartbeat-timeout"),
    case("nan-startup-timeout-run", "run", "--startup-timeout nan {bus}", "--startup-timeout"),
    case("unknown-agent", "agent", "no_such_node", "no_such_node"),
    case("unknown-interface", "monitor", "--interface nosuchbus --channel x", "nosuchbus"),
    case("socketcan-missing", "monitor", SOCKETCAN, "nosuchcan9"),
    case("run-without-logs", "monitor", "{tmp}/runs/bad_json", "bad_json", "no plant.log"),
    case("not-a-run-dir", "monitor", "{tmp}/nothing_here", "nothing_here", "not a directory"),
    case("unknown-host", "monitor", "--host no.such.host.invalid", "--host", "no.such.host"),
    case("interface-without-channels", "run", "--transport pcan", "pcan", "--segment-channel"),
    case(
        "channel-not-segment-channel",
        "run",
        "--transport pcan --segment-channel can0",
        "--segment-channel",
        "SEGMENT=CHANNEL",
    ),
    case(
        "channel-of-an-unknown-segment",
        "run",
        "--transport pcan --segment-channel train=can0",
        "no segment 'train'",
    ),
    case("missing-socketcan-channel", "run", SOCKETCAN, "nosuchcan9"),
    # bench run --lockstep
    case("unknown-train-field", "lockstep", "--scenario {tmp}/train_field.toml", "train.speed"),
    case(
        "unknown-noise-signal",
        "lockstep",
        "--scenario {tmp}/noise_signal.toml",
        "noise_signal.toml",
        "gateway.noise",
        "no signal 'Speed'",
    ),
    case("inf-jitter", "lockstep", "--scenario {tmp}/inf_jitter.toml", "jitter_ms: must be fin"),
    case("unknown-condition", "lockstep", "--scenario {tmp}/icy.toml", "icy.toml", "'icy'"),
    case("unknown-wsp", "lockstep", "--scenario {tmp}/fuzzy_wsp.toml", "brake_unit.wsp", "'fuzzy'"),
    case("unknown-wsp-flag", "run", "--wsp fuzzy {bus}", "--wsp", "fuzzy"),
    case("unreadable-dbc", "lockstep", "--dbc {tmp}/binary.dbc", "cannot load DBC", "binary"),
    # bench sweep: every condition checked like bench run before any point runs
    case("wrong-type", "sweep", "--conditions {tmp}/wrong_type.toml", "initial_speed_kmh: exp"),
    case(
        "unknown-noise-signal",
        "sweep",
        "--conditions C1,{tmp}/noise_signal.toml",
        "noise_signal.toml",
        "no signal 'Speed'",
    ),
    case("nan-latency", "sweep", "--conditions C1 --latency nanms", "--latency", "nanms"),
    case("inf-noise", "sweep", "--conditions C1 --noise 1,inf", "--noise", "inf"),
    case("no-conditions", "sweep", "--conditions ,", "--conditions"),
    # bench report
    case("manifest-not-json", "report", "{tmp}/runs/bad_json", "manifest.json", "not valid"),
    case("manifest-not-object", "report", "{tmp}/runs/not_object", "manifest.json", "object"),
    # the nodes, each on its own
    case("unknown-gateway-field", "plant", "--scenario {tmp}/gateway_field.toml {bus}", "latncy"),
    case("nan-latency", "plant", "--scenario {tmp}/nan_latency.toml {bus}", "must be finite"),
    case("dbc-without-segments", "plant", "--dbc {tmp}/empty.dbc {bus}", "no segments"),
    case("dbc-without-messages", "plant", "--dbc {tmp}/segments_only.dbc {bus}", "no message"),
    case("missing-socketcan-channel", "plant", SOCKETCAN, "nosuchcan9"),
    case("toml-syntax", "brake_unit", "--vehicle {tmp}/syntax.toml {bus}", "syntax.toml"),
    case("nan-startup-timeout", "brake_unit", "--startup-timeout nan {bus}", "--startup-timeout"),
    case("missing-vehicle", "estimator", "--vehicle {tmp}/nocar.toml {bus}", "not found", "noc"),
    case("nan-wheel-radius", "estimator", "--wheel-radius nan {bus}", "--wheel-radius", "nan"),
    case(
        "missing-socketcan-channel",
        "estimator",
        "--interface socketcan --channel nosuchcan9",
        "nosuchcan9",
    ),
    case(
        "unknown-rule-message",
        "gateway",
        "--scenario {tmp}/rule_message.toml {bus}",
        "rule_message.toml",
        "gateway.rule[0].messages",
    ),
    case("unknown-rule-field", "gateway", "--scenario {tmp}/rule_field.toml {bus}", "delay_ms"),
    case("negative-jitter-flag", "gateway", "--jitter=-1ms {bus}", "--jitter", "must be >= 0"),
    case("dbc-without-nodes", "driver", "--dbc {tmp}/segments_only.dbc {bus}", "no node 'Driver'"),
    case("unknown-transport", "recorder", "--transport nonsense", "unknown transport", "nonsense"),
    case("missing-socketcan-channel", "recorder", SOCKETCAN, "nosuchcan9"),
]


def write_files(tmp: Path) -> set[Path]:
    for name, text in FILES.items():
        path = tmp / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text.replace("{tmp}", str(tmp)))
    return set(tmp.rglob("*"))


@pytest.mark.parametrize(("entry", "args", "names"), CASES)
def test_bad_configuration_is_one_line_and_starts_nothing(
    tmp_path: Path, entry: str, args: str, names: tuple[str, ...]
) -> None:
    before = write_files(tmp_path)
    port = random.randrange(20000, 60000, 2)
    text = f"{args} {EXTRA.get(entry, NODE)}".format(
        tmp=tmp_path, bus=f"--transport udp_multicast --udp-port {port}"
    )
    argv = [sys.executable, "-m", *ENTRY[entry], *text.split()]
    result = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=60)
    lines = result.stderr.strip().splitlines()
    assert "Traceback" not in result.stderr, result.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert all(name in lines[0] for name in names), (names, lines[0])
    assert result.returncode == 2, result.stderr
    out = tmp_path / "out"
    assert not out.exists() or not any(out.iterdir()), sorted(out.iterdir())
    assert set(tmp_path.rglob("*")) - {out} == before  # nothing written: nothing started
