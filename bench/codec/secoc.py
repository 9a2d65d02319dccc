"""Message authentication in the style of AUTOSAR SecOC: who may command the brakes.

The E2E CRC and counter catch corruption and loss; anyone on the bus can compute them, so
they do nothing against a malicious sender. A secured message (one with an
``Authenticator`` signal in the DBC, today ``BrakeCommand``) also carries a truncated
AES-128-CMAC over its data ID, its payload and a 32-bit freshness value (FV):

* the FV counts the sender's frames of that message; only its low 4 bits travel, as the E2E
  alive counter (SecOC's "truncated freshness value"), so the frame layout does not change;
* the MAC (CMAC per RFC 4493, leftmost 24 bits kept, as SecOC profile 1) fills bits 40-63;
  the CRC is computed last and covers it.

The receiver rebuilds the full FV from its last accepted one and the counter, tries a few
16-frame wraps forward (frames lost in between), and accepts only an FV newer than the last:
a replayed frame is rejected (``replay`` when its MAC matches an older FV, else
``auth_failure``), and so is a frame from anyone without the key. Pure code; the key comes
from a file (:func:`load_key`).
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from bench.errors import BenchError

KEY_BYTES = 16
MAC_BYTES = 3
FV_MODULO = 1 << 32
COUNTER_BITS = 4
WRAP = 1 << COUNTER_BITS
#: Forward search in normal operation: up to 4 x 16 - 1 = 63 lost frames (1.3 s at 20 ms).
FORWARD_WRAPS = 4
#: After an outage (no good frame for the receiver's timeout) or before the first frame:
#: up to 1024 frames (20 s of BrakeCommand), e.g. a sender or receiver restarting.
RESYNC_WRAPS = 64
#: How far back a frame is recognised as a replay (256 frames, 5 s); older replays are
#: counted as authentication failures (they are rejected all the same).
REPLAY_WRAPS = 16

#: What :meth:`Verifier.check` finds wrong (the receiver's rejection reasons of the same name).
AUTH_FAILURE = "auth_failure"
REPLAY = "replay"


class SecOcError(BenchError, ValueError):
    """A key file that is missing, unreadable or not a 128-bit key."""


def load_key(path: str | Path) -> bytes:
    """A 128-bit key from ``path``: 32 hex digits (whitespace ignored) or 16 raw bytes."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise SecOcError(f"SecOC key file not found: {path}") from None
    except OSError as exc:
        raise SecOcError(f"cannot read SecOC key file {path}: {exc.strerror}") from None
    text = b"".join(raw.split())
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = raw
    if len(key) != KEY_BYTES:
        raise SecOcError(
            f"SecOC key file {path}: expected a 128-bit key (32 hex digits or 16 bytes), "
            f"got {len(key)} bytes"
        )
    return key


def write_key(path: str | Path) -> bytes:
    """Create a fresh random key at ``path`` (hex, readable by its owner only)."""
    key = secrets.token_bytes(KEY_BYTES)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(key.hex() + "\n")
    return key


class Authenticator:
    """Truncated CMACs of one key (the CMAC key schedule is done once)."""

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise SecOcError(f"a SecOC key has {KEY_BYTES} bytes, got {len(key)}")
        self._base = cmac.CMAC(algorithms.AES(key))

    def full_mac(self, message: bytes) -> bytes:
        mac = self._base.copy()
        mac.update(message)
        return mac.finalize()

    def mac(self, data_id: int, authentic: bytes, fv: int) -> bytes:
        """The transmitted MAC: leftmost 24 bits over data ID | authentic bytes | FV."""
        message = data_id.to_bytes(2, "big") + authentic + (fv % FV_MODULO).to_bytes(4, "big")
        return self.full_mac(message)[:MAC_BYTES]


def _authentic(payload: bytes | bytearray, auth_byte: int) -> bytes:
    """Everything the MAC covers: the payload without its CRC byte and the MAC itself."""
    return bytes(payload[1:auth_byte]) + bytes(payload[auth_byte + MAC_BYTES :])


class Signer:
    """The sender's side: freshness counters and MACs of the secured messages it sends."""

    def __init__(self, key: bytes, fv_start: dict[str, int] | None = None) -> None:
        self.auth = Authenticator(key)
        self.fv: dict[str, int] = dict(fv_start or {})

    def next_fv(self, name: str) -> int:
        """The FV of the next frame of ``name``; its low 4 bits are the alive counter."""
        fv = self.fv.get(name, -1) + 1
        self.fv[name] = fv
        return fv

    def skip(self, frames: int) -> None:
        """Move every FV on (a sender resuming after a restart must never reuse one)."""
        for name in self.fv:
            self.fv[name] += frames

    def sign(self, payload: bytearray, data_id: int, auth_byte: int, fv: int) -> None:
        """Write the MAC into ``payload`` (its CRC is computed afterwards)."""
        payload[auth_byte : auth_byte + MAC_BYTES] = self.auth.mac(
            data_id, _authentic(payload, auth_byte), fv
        )


class Verifier:
    """The receiver's side: the last accepted FV per secured message."""

    def __init__(self, key: bytes) -> None:
        self.auth = Authenticator(key)
        self.last_fv: dict[str, int] = {}

    def check(
        self, name: str, data: bytes, data_id: int, auth_byte: int, resync: bool
    ) -> str | None:
        """``None`` if ``data`` is authentic and fresh (and remember its FV), else why not.

        ``resync``: the message has been silent for its timeout (or never received): search
        further ahead, the sender may have restarted or moved on."""
        counter = data[1] & (WRAP - 1)
        received = bytes(data[auth_byte : auth_byte + MAC_BYTES])
        authentic = _authentic(data, auth_byte)
        last = self.last_fv.get(name)
        base = -1 if last is None else last
        wraps = RESYNC_WRAPS if (last is None or resync) else FORWARD_WRAPS
        first = base + 1 + ((counter - (base + 1)) % WRAP)
        mac = self.auth.mac
        for k in range(wraps):
            fv = first + k * WRAP
            if mac(data_id, authentic, fv) == received:
                self.last_fv[name] = fv
                return None
        if last is not None:
            for k in range(1, REPLAY_WRAPS + 1):
                fv = first - k * WRAP
                if fv < 0:
                    break
                if mac(data_id, authentic, fv) == received:
                    return REPLAY
        return AUTH_FAILURE
