"""SecOC-style authentication of BrakeCommand: the MAC, freshness, keys, and an attack on a
real brake unit process (forged and replayed commands from a test-side sender)."""

from __future__ import annotations

import itertools
import json
import os
import random
import signal
import stat
import time
from pathlib import Path

import can
import pytest

from bench.codec import Catalogue, Encoder, Receiver
from bench.codec.e2e import profile2_crc
from bench.codec.secoc import Authenticator, SecOcError, Signer, Verifier, load_key, write_key
from bench.runtime.host import NodeHost
from bench.transport import select_transport
from bench.vehicle import load_vehicle
from brake_unit_emulator.node import BrakeUnitNode

from .conftest import SEGMENTS, Processes, wait_for_file

KEY = bytes(range(16))
OTHER_KEY = bytes(range(1, 17))


def command(catalogue: Catalogue, mode: str) -> dict[str, float]:
    """BrakeCommand values: RELEASE, or EMERGENCY (full demand)."""
    demand = 100.0 if mode == "EMERGENCY" else 0.0
    code = catalogue.code("BrakeCommand", "Mode", mode)
    return {"Mode": code, "Demand": demand, "CarMass": 64000.0}


CYCLE = 0.020


def forge(catalogue: Catalogue, values: dict[str, float], counter: int, rng: random.Random):
    """What an attacker without the key can send: the right layout, counter and CRC, a
    guessed MAC."""
    spec = catalogue["BrakeCommand"]
    payload = bytearray(Encoder(catalogue).encode("BrakeCommand", values, counter=counter)[1])
    payload[spec.auth_byte : spec.auth_byte + 3] = rng.randbytes(3)
    payload[0] = profile2_crc(payload, spec.data_id)
    return spec.frame_id, bytes(payload)


def test_cmac_is_rfc4493_aes_cmac() -> None:
    auth = Authenticator(bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c"))
    assert auth.full_mac(b"").hex() == "bb1d6929e95937287fa37d129b756746"
    message = bytes.fromhex("6bc1bee22e409f96e93d7e117393172a")
    assert auth.full_mac(message).hex() == "070a16b46b4d4144f79bdd9dd04a287c"


def test_signed_frames_are_accepted_in_sequence(catalogue: Catalogue) -> None:
    encoder = Encoder(catalogue, Signer(KEY))
    receiver = Receiver(catalogue, ["BrakeCommand"], verifier=Verifier(KEY))
    macs = set()
    for k in range(100):
        frame_id, payload = encoder.encode("BrakeCommand", command(catalogue, "RELEASE"))
        assert payload[1] & 0x0F == k % 16  # the counter is the FV's low bits
        macs.add(payload[5:8])
        assert receiver.decode(frame_id, payload, k * CYCLE) is not None, receiver.counts()
    assert len(macs) > 95  # a fresh MAC per frame, although the content never changes


def test_forged_tampered_replayed_and_wrong_key_are_rejected(catalogue: Catalogue) -> None:
    encoder = Encoder(catalogue, Signer(KEY))
    stranger = Encoder(catalogue, Signer(OTHER_KEY))
    receiver = Receiver(catalogue, ["BrakeCommand"], verifier=Verifier(KEY))
    rng = random.Random(1)
    recorded = []
    t = 0.0
    for _ in range(40):
        frame = encoder.encode("BrakeCommand", command(catalogue, "RELEASE"))
        recorded.append(frame)
        assert receiver.decode(*frame, t) is not None
        t += CYCLE
        counter = (frame[1][1] + 1) & 0x0F
        assert (
            receiver.decode(*forge(catalogue, command(catalogue, "EMERGENCY"), counter, rng), t)
            is None
        )
        tampered = bytearray(frame[1])
        tampered[1] ^= 0x20  # Mode (bits 12-15): release -> emergency
        tampered[0] = profile2_crc(tampered, catalogue["BrakeCommand"].data_id)
        assert receiver.decode(frame[0], bytes(tampered), t) is None
        assert (
            receiver.decode(*stranger.encode("BrakeCommand", command(catalogue, "EMERGENCY")), t)
            is None
        )
    for frame in recorded[-30:]:  # replayed within the replay window
        assert receiver.decode(*frame, t) is None
    counts = receiver.counts()
    assert counts["rejected_auth_failure"] == 3 * 40
    assert counts["rejected_replay"] == 30
    assert counts["accepted"] == 40
    # the genuine sender is not disturbed by any of it
    assert (
        receiver.decode(*encoder.encode("BrakeCommand", command(catalogue, "RELEASE")), t + CYCLE)
        is not None
    )


def test_without_a_verifier_a_forgery_gets_through(catalogue: Catalogue) -> None:
    """The threat itself: E2E alone accepts a command from anyone."""
    receiver = Receiver(catalogue, ["BrakeCommand"])
    frame = receiver.decode(
        *forge(catalogue, command(catalogue, "EMERGENCY"), 0, random.Random(2)), 0.0
    )
    assert frame is not None and frame.signals["Mode"] == catalogue.code(
        "BrakeCommand", "Mode", "EMERGENCY"
    )


@pytest.mark.parametrize(("lost", "accepted"), [(3, True), (63, True), (900, True), (1100, False)])
def test_resynchronises_after_loss_up_to_the_window(
    catalogue: Catalogue, lost: int, accepted: bool
) -> None:
    encoder = Encoder(catalogue, Signer(KEY))
    receiver = Receiver(catalogue, ["BrakeCommand"], verifier=Verifier(KEY))
    assert (
        receiver.decode(*encoder.encode("BrakeCommand", command(catalogue, "RELEASE")), 0.0)
        is not None
    )
    for _ in range(lost):
        encoder.encode("BrakeCommand", command(catalogue, "RELEASE"))  # sent, never received
    frame = receiver.decode(
        *encoder.encode("BrakeCommand", command(catalogue, "RELEASE")), (lost + 1) * CYCLE
    )
    assert (frame is not None) is accepted, receiver.counts()


def test_a_restarted_sender_skips_ahead_and_is_accepted(catalogue: Catalogue) -> None:
    signer = Signer(KEY)
    encoder = Encoder(catalogue, signer)
    receiver = Receiver(catalogue, ["BrakeCommand"], verifier=Verifier(KEY))
    for k in range(200):
        assert (
            receiver.decode(
                *encoder.encode("BrakeCommand", command(catalogue, "RELEASE")), k * CYCLE
            )
            is not None
        )
    # the sender restarts from a checkpoint taken 50 frames ago, 2 s later
    resumed = Signer(KEY, {"BrakeCommand": signer.fv["BrakeCommand"] - 50})
    resumed.skip(round(2.0 / CYCLE) + 16)
    again = Encoder(catalogue, resumed)
    assert (
        receiver.decode(
            *again.encode("BrakeCommand", command(catalogue, "RELEASE")), 200 * CYCLE + 2.0
        )
        is not None
    )


def test_key_files(tmp_path: Path) -> None:
    path = tmp_path / "k.key"
    key = write_key(path)
    assert load_key(path) == key
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    (tmp_path / "raw.key").write_bytes(KEY)
    assert load_key(tmp_path / "raw.key") == KEY
    (tmp_path / "short.key").write_text("00112233")
    with pytest.raises(SecOcError, match="expected a 128-bit key"):
        load_key(tmp_path / "short.key")
    with pytest.raises(SecOcError, match="not found"):
        load_key(tmp_path / "missing.key")


def _brake_unit_pressure(catalogue: Catalogue, secoc_key: bytes | None) -> float:
    """Peak cylinder pressure of an in-process brake unit under forged emergency commands
    interleaved with the genuine (release) ones."""
    node = BrakeUnitNode.from_vehicle(load_vehicle(), sample_s=catalogue.period("AxleSpeed"))
    host = NodeHost(node, catalogue, secoc_key=secoc_key)
    driver = Encoder(catalogue, Signer(KEY))
    reader = Receiver(catalogue)
    rng = random.Random(3)
    peak = 0.0
    for ms in range(3000):
        t = ms / 1000
        if ms % 20 == 0:
            frame_id, payload = driver.encode("BrakeCommand", command(catalogue, "RELEASE"))
            host.receive("vehicle", frame_id, payload, t)
            if ms >= 1000:  # the attack: a forged emergency command right after each
                counter = (payload[1] + 1) & 0x0F
                host.receive(
                    "vehicle",
                    *forge(catalogue, command(catalogue, "EMERGENCY"), counter, rng),
                    t + 1e-4,
                )
        for _, frame_id, data in host.step(t):
            frame = reader.decode(frame_id, data, t)
            if frame is not None and frame.name == "BrakeCylinderPressure1":
                peak = max(peak, frame.signals["Pressure"])
    return peak


def test_the_brake_unit_brakes_on_a_forgery_unless_it_verifies(catalogue: Catalogue) -> None:
    assert _brake_unit_pressure(catalogue, None) > 300.0  # fooled
    assert _brake_unit_pressure(catalogue, KEY) < 5.0  # not fooled


@pytest.mark.realtime
@pytest.mark.timeout(120)
def test_forged_and_replayed_commands_on_a_real_bus(
    procs: Processes, tmp_path: Path, udp_port: int, catalogue: Catalogue
) -> None:
    """A driver and a brake unit process sharing a key; the test side records the driver's
    service-brake commands, then (once the driver has released) replays them and sends
    forged emergency commands. The brake unit must stay released and count both."""
    key_file = tmp_path / "secoc.key"
    write_key(key_file)
    scenario = tmp_path / "service_then_release.toml"
    scenario.write_text(
        'name = "service_then_release"\n[driver]\nlead_in_s = 0\n'
        '[[brake]]\nat_s = 0\nmode = "service"\ndemand = 100\n'
        '[[brake]]\nat_s = 2\nmode = "release"\n'
    )
    bus_args = ["--transport", "udp_multicast", "--udp-port", str(udp_port)]
    common = [*bus_args, "--secoc-key", str(key_file)]
    unit_report = tmp_path / "bu.json"
    unit = procs.spawn(
        [
            "-m",
            "brake_unit_emulator",
            *common,
            "--ready-file",
            str(tmp_path / "bu.ready"),
            "--report",
            str(unit_report),
        ],
        "brake_unit",
    )
    wait_for_file(tmp_path / "bu.ready", 60, unit)
    bus = select_transport("udp_multicast", SEGMENTS, udp_port=udp_port).open("vehicle")
    driver = procs.spawn(
        ["-m", "bench.driver", "--scenario", str(scenario), *common, "--duration", "6"],
        "driver",
    )
    reader = Receiver(catalogue)
    command_id = catalogue["BrakeCommand"].frame_id
    rng = random.Random(4)
    recorded: list[bytes] = []
    pressures: list[tuple[float, float]] = []
    replayed = forged = 0
    try:
        start = None
        next_attack = 0.0
        while True:
            msg = bus.recv(0.002)
            now = time.monotonic()
            if msg is not None:
                if msg.arbitration_id == command_id:
                    start = start or now
                    if now - start < 1.8:
                        recorded.append(bytes(msg.data))
                frame = reader.decode(msg.arbitration_id, bytes(msg.data), now)
                if frame is not None and frame.name == "BrakeCylinderPressure1" and start:
                    pressures.append((now - start, frame.signals["Pressure"]))
            if start is None:
                continue
            tau = now - start
            if tau > 5.5:
                break
            if tau > 3.0 and now >= next_attack and recorded:
                data = recorded[replayed % len(recorded)]
                bus.send(can.Message(arbitration_id=command_id, data=data, is_extended_id=False))
                replayed += 1
                fid, fake = forge(
                    catalogue, command(catalogue, "EMERGENCY"), rng.randrange(16), rng
                )
                bus.send(can.Message(arbitration_id=fid, data=fake, is_extended_id=False))
                forged += 1
                next_attack = now + 0.010
    finally:
        bus.shutdown()
    os.kill(unit.pid, signal.SIGTERM)  # before the driver stops (that would be a timeout)
    assert unit.wait(timeout=20) == 0, procs.log(unit)
    assert driver.wait(timeout=20) == 0, procs.log(driver)
    braked = [p for t, p in pressures if 0.8 < t < 2.0]
    assert braked and max(braked) > 200.0  # the genuine service command was obeyed
    # released at 2 s and still venting (release takes ~2.5 s) while the attack runs from
    # 3 s: the pressure only ever falls (an obeyed forgery would fill to ~380 kPa)
    attacked = [p for t, p in pressures if t > 3.0]
    assert attacked and attacked[0] < 100.0
    assert all(b <= a + 0.5 for a, b in itertools.pairwise(attacked))
    report = json.loads(unit_report.read_text())["host"]
    rx = report["rx"]
    assert forged > 100 and replayed > 100
    # every forgery fails the MAC; a replay matches an old freshness value (those recorded
    # more than 5 s before are beyond the replay window and count as MAC failures)
    assert rx["rejected_replay"] + rx["rejected_auth_failure"] == forged + replayed
    assert rx["rejected_replay"] >= 0.8 * replayed
    assert report["node_stats"]["command_invalid_events"] == 0


def test_an_authenticated_run_is_the_same_run(catalogue: Catalogue) -> None:
    """The smoke scenario on the lock-step with and without SecOC: every command accepted,
    the same train, and the frames on the bus carry MACs."""
    from bench.rig.lockstep import Lockstep
    from bench.rig.plan import make_plan
    from bench.scenario import load_scenario

    scenario = load_scenario("smoke")
    setup = scenario.gateway
    runs = {}
    for key in (None, KEY):
        plan = make_plan(scenario, "smoke", setup, catalogue, secoc=key is not None)
        sim = Lockstep(plan, catalogue, secoc_key=key)
        runs[key] = (sim.run(), {h.name: h.host for h in sim.hosts})
    (plain, _), (secured, hosts) = runs[None], runs[KEY]
    rx = hosts["brake_unit"].receiver.counts()
    assert rx["rejected_auth_failure"] == rx["rejected_replay"] == 0
    command_id = catalogue["BrakeCommand"].frame_id
    macs = [d[5:8] for _, f, d in secured.frames["vehicle"] if f == command_id]
    assert len(macs) > 100 and len(set(macs)) > 0.9 * len(macs)
    assert all(d[5:8] == b"\0\0\0" for _, f, d in plain.frames["vehicle"] if f == command_id)
    # the physics does not know: the same stop, to the metre
    assert hosts["plant"].node.train.x == pytest.approx(
        runs[None][1]["plant"].node.train.x, abs=1.0
    )
