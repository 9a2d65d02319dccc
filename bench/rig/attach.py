"""The attach handshake: nodes that someone else starts (docker compose runs each in its own
container) take part in a ``bench run`` as if its supervisor had started them.

The supervisor publishes an invitation in the runs directory every container shares
(``RUNS/.attach.json``): a fresh run id, the run directory and the command of every
attached node, the same command it would have run itself. Each node's agent (``bench agent
NODE``) claims its place once, starts its node with that command (report, ready file and
log in the run directory, like any child of the supervisor), and stops it when the
supervisor says the run is over or when the invitation goes stale: the supervisor touches
it twice a second, and a file older than ``STALE_S`` means the supervisor is gone. The
supervisor removes the invitation when it has written everything; each agent then exits
with its node's status, so that every container of the rig ends with the run.

An agent serves one run. A node of an earlier run cannot pass for one of this run: the
supervisor waits for ready files in this run's fresh directory, and it refuses to invite
anyone while heartbeats of a rig it did not start are on the bus.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from bench.errors import UsageError
from bench.rig.processes import ChildSpec, ProcessGroup, node_file
from bench.runtime.report import write_json

INVITATION = ".attach.json"
#: an invitation not touched for this long belongs to a supervisor that is gone
STALE_S = 3.0
TOUCH_S = 0.5
#: an agent waits this long after the supervisor's release before it exits, so that the
#: supervisor's container is the first to end (compose --exit-code-from takes its status)
LINGER_S = 1.0
#: a cancellation stays up this long: every agent polling at 0.05 s and a bus holder at
#: 0.1 s has seen it
CANCEL_HOLD_S = 1.0


@dataclass(frozen=True)
class Invitation:
    run_id: str
    run_dir: Path
    commands: dict[str, list[str]]  # node -> argv after the interpreter
    stopping: bool = False

    def as_dict(self) -> dict:
        return {
            "run_id": self.run_id,
            "run_dir": str(self.run_dir),
            "nodes": self.commands,
            "stopping": self.stopping,
        }


def read_invitation(runs_dir: Path, stale_s: float = STALE_S) -> Invitation | None:
    """The invitation in ``runs_dir`` if there is a live one, else None (none, unreadable,
    half written, or not touched for ``stale_s``)."""
    path = runs_dir / INVITATION
    try:
        age = time.time() - path.stat().st_mtime
        data = json.loads(path.read_text())
        invitation = Invitation(
            str(data["run_id"]),
            Path(data["run_dir"]),
            {str(k): [str(a) for a in v] for k, v in data["nodes"].items()},
            bool(data.get("stopping", False)),
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return invitation if age < stale_s else None


class Inviter:
    """The supervisor's side of the handshake: publish, keep alive, stop, wait, release."""

    def __init__(
        self, runs_dir: Path, run_dir: Path, specs: list[ChildSpec], run_id: str | None = None
    ) -> None:
        self.path = runs_dir / INVITATION
        self.names = [s.name for s in specs]
        self.invitation = Invitation(
            run_id or uuid.uuid4().hex,
            run_dir.resolve(),
            {s.name: s.argv[1:] for s in specs},  # the agent runs its own interpreter
        )
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def run_id(self) -> str:
        return self.invitation.run_id

    def publish(self) -> None:
        if read_invitation(self.path.parent) is not None:
            raise UsageError(
                "--attach-dir",
                f"{self.path.parent}: another bench run is inviting nodes there (its "
                f"{INVITATION} is live): one attached rig per runs directory",
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_json(self.path, self.invitation.as_dict())
        self._thread = threading.Thread(target=self._touch, name="attach-keepalive", daemon=True)
        self._thread.start()

    def _touch(self) -> None:
        while not self._done.wait(TOUCH_S):
            with contextlib.suppress(OSError):
                os.utime(self.path)

    def claimed(self, name: str) -> bool:
        return node_file(self.invitation.run_dir, name, "claim").exists()

    def ready(self, name: str) -> bool:
        return node_file(self.invitation.run_dir, name, "ready").exists()

    def exit_code(self, name: str) -> int | None:
        try:
            return int(json.loads(node_file(self.invitation.run_dir, name, "exit").read_text()))
        except (OSError, ValueError):
            return None

    def stop(self, grace_s: float = 15.0) -> None:
        """Tell the agents to stop their nodes and wait for each to have exited."""
        if self._thread is None:
            return
        stopping = Invitation(**{**self.invitation.__dict__, "stopping": True})
        with contextlib.suppress(OSError):
            write_json(self.path, stopping.as_dict())
        deadline = time.monotonic() + grace_s
        claimed = [n for n in self.names if self.claimed(n)]
        while time.monotonic() < deadline and any(self.exit_code(n) is None for n in claimed):
            time.sleep(0.05)

    def release(self) -> None:
        """The run is written: the agents may go (if it never invited them, they are told
        it is cancelled, so that they do not wait for it for ever)."""
        self._done.set()
        if self._thread is None:
            cancel(self.path.parent, self.names, self.run_id)
        else:
            self._thread.join()
            current = read_invitation(self.path.parent, stale_s=float("inf"))
            if current is not None and current.run_id == self.run_id:
                with contextlib.suppress(OSError):
                    self.path.unlink()
            self._thread = None


def cancel(runs_dir: Path, names: list[str], run_id: str | None = None) -> None:
    """Tell the agents of ``names`` waiting in ``runs_dir`` that the run they wait for
    will not start (it failed before it invited them): a stopping invitation, held until
    they have seen it."""
    if not names or read_invitation(runs_dir) is not None:
        return  # none to tell, or another run's invitation is live: leave it alone
    notice = Invitation(run_id or uuid.uuid4().hex, runs_dir, {n: [] for n in names}, True)
    path = runs_dir / INVITATION
    try:
        runs_dir.mkdir(parents=True, exist_ok=True)
        write_json(path, notice.as_dict())
        time.sleep(CANCEL_HOLD_S)
        path.unlink()
    except OSError:
        pass


def _claim(invitation: Invitation, name: str) -> bool:
    """Take ``name``'s place in the run, once: the first agent to create the claim file."""
    path = node_file(invitation.run_dir, name, "claim")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        return False
    except OSError:
        return False
    with os.fdopen(fd, "w") as handle:
        handle.write(f"{invitation.run_id} {socket.gethostname()} {os.getpid()}\n")
    return True


class Agent:
    """The node's side: wait for an invitation naming it, run the node, report, exit."""

    def __init__(
        self,
        runs_dir: Path,
        name: str,
        *,
        poll_s: float = 0.05,
        stale_s: float = STALE_S,
        linger_s: float = LINGER_S,
        show=print,
    ) -> None:
        self.runs_dir = runs_dir
        self.name = name
        self.poll_s = poll_s
        self.stale_s = stale_s
        self.linger_s = linger_s
        self.show = show
        self._stop = False

    def _on_signal(self, _signum: int, _frame: object) -> None:
        self._stop = True

    def serve(self) -> int:
        """One run; returns the node's exit status (0 when the run ended or was cancelled
        without it, or when asked to stop before any run)."""
        previous = signal.signal(signal.SIGTERM, self._on_signal)
        try:
            invitation = self._wait_for_invitation()
            if invitation is None:
                return 0
            return self._run(invitation)
        finally:
            signal.signal(signal.SIGTERM, previous)

    def _wait_for_invitation(self) -> Invitation | None:
        self.show(f"{self.name}: waiting for a bench run in {self.runs_dir}")
        passed_over = ""
        while not self._stop:
            invitation = read_invitation(self.runs_dir, self.stale_s)
            if (
                invitation is not None
                and self.name not in invitation.commands
                and invitation.run_id != passed_over
            ):  # once per run: a misspelt node would otherwise wait in silence
                passed_over = invitation.run_id
                invited = ", ".join(sorted(invitation.commands)) or "nothing"
                self.show(
                    f"{self.name}: run {invitation.run_id} attaches {invited}, not "
                    f"{self.name}; waiting for another run"
                )
            if invitation is not None and self.name in invitation.commands:
                if invitation.stopping:
                    self.show(f"{self.name}: run {invitation.run_id} ended without it")
                    return None
                if _claim(invitation, self.name):
                    return invitation
            time.sleep(self.poll_s)
        return None

    def _current(self, run_id: str) -> Invitation | None:
        invitation = read_invitation(self.runs_dir, self.stale_s)
        return invitation if invitation is not None and invitation.run_id == run_id else None

    def _run(self, invitation: Invitation) -> int:
        self.show(f"{self.name}: joined run {invitation.run_id} ({invitation.run_dir})")
        group = ProcessGroup(invitation.run_dir)
        argv = [sys.executable, *invitation.commands[self.name]]
        child = group.start(ChildSpec(self.name, argv, ""))
        asked = ""
        while child.proc.poll() is None:
            current = self._current(invitation.run_id)
            if self._stop:
                asked = "stopped by a signal"
            elif current is None:
                asked = "the supervisor is gone"
            elif current.stopping:
                asked = "the run is over"
            if asked:
                group.stop_all()
                break
            time.sleep(self.poll_s)
        code = child.proc.wait()
        write_json(node_file(invitation.run_dir, self.name, "exit"), code)
        self.show(f"{self.name}: node exited with {code}" + (f" ({asked})" if asked else ""))
        # the supervisor goes first: it still reads this node's report
        while not self._stop and self._current(invitation.run_id) is not None:
            time.sleep(self.poll_s)
        time.sleep(self.linger_s)
        return code


def wait_for_run_end(
    runs_dir: Path, poll_s: float = 0.1, stale_s: float = STALE_S, show=print
) -> None:
    """Return once a run has been invited in ``runs_dir`` and has been released (or its
    supervisor is gone): what the compose rig's ``bus`` service holds its namespace for."""
    run_id = None
    while run_id is None:
        invitation = read_invitation(runs_dir, stale_s)
        run_id = invitation.run_id if invitation is not None else None
        time.sleep(poll_s)
    show(f"holding the bus for run {run_id}")
    while True:
        invitation = read_invitation(runs_dir, stale_s)
        if invitation is None or invitation.run_id != run_id:
            break
        time.sleep(poll_s)
    time.sleep(2 * LINGER_S)
