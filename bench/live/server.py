"""The monitor's web server: the page, its assets and a stream of snapshots.

Plain HTTP from the standard library; the page gets its data as Server-Sent Events
(``/events``: one JSON snapshot per update, only the new points of each series), the
browser's own one-way stream over HTTP, so nothing but plotly.js is needed on the page, and
plotly.js comes from the plotly package installed with the bench: nothing from the
internet. Each page has its own thread and its own cursor: a slow browser gets its next
update later, with everything since the last one in it.
"""

from __future__ import annotations

import errno
import json
import threading
import time
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import urlparse

from bench.errors import UsageError

PAGE_DIR = Path(__file__).resolve().parent / "page"
DEFAULT_PORT = 8050
#: at least 5 updates a second (the page's floor), at most this often
UPDATE_S = 0.2
ASSETS = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/monitor.js": ("monitor.js", "text/javascript; charset=utf-8"),
    "/monitor.css": ("monitor.css", "text/css; charset=utf-8"),
}

#: snapshot(cursor) -> page data; control(request) -> playback state (None: live)
Provider = Callable[[dict], dict]
Control = Callable[[dict], dict]


def _plotly_js() -> bytes:
    from plotly.offline import get_plotlyjs

    return get_plotlyjs().encode()


class LiveServer:
    def __init__(
        self,
        provider: Provider,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        control: Control | None = None,
        update_s: float = UPDATE_S,
    ) -> None:
        self.provider = provider
        self.control = control
        self.update_s = update_s
        self.stopping = threading.Event()
        self.updates_sent = 0
        self._assets = {path: (PAGE_DIR / name).read_bytes() for path, (name, _) in ASSETS.items()}
        self._assets["/plotly.min.js"] = _plotly_js()
        handler = _handler(self)
        try:
            self.httpd = ThreadingHTTPServer((host, port), handler)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise UsageError("--port", f"{port} is already in use on {host}") from None
            raise UsageError(
                "--host", f"{host}: cannot serve on port {port}: {exc.strerror}"
            ) from None
        self.httpd.daemon_threads = True
        self.host, self.port = self.httpd.server_address[:2]
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def start(self) -> None:
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.stopping.set()
        self.httpd.shutdown()
        self.httpd.server_close()


def _handler(server: LiveServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, *_args: object) -> None:  # no line per request
            pass

        def do_GET(self) -> None:
            path = urlparse(self.path).path
            if path == "/events":
                self._events()
                return
            if path == "/plotly.min.js":
                self._send(server._assets[path], "text/javascript; charset=utf-8")
                return
            asset = ASSETS.get(path)
            if asset is None:
                self._send(b"not found\n", "text/plain", HTTPStatus.NOT_FOUND)
                return
            self._send(server._assets[path], asset[1])

        def do_POST(self) -> None:
            if urlparse(self.path).path != "/control" or server.control is None:
                self._send(b"not found\n", "text/plain", HTTPStatus.NOT_FOUND)
                return
            try:
                length = int(self.headers.get("Content-Length", "0"))
                request = json.loads(self.rfile.read(min(length, 10_000)) or b"{}")
                if not isinstance(request, dict):
                    raise ValueError("a JSON object expected")
                state = server.control(request)
            except ValueError as exc:
                self._send(f"{exc}\n".encode(), "text/plain", HTTPStatus.BAD_REQUEST)
                return
            self._send(json.dumps(state).encode(), "application/json")

        def _send(self, body: bytes, kind: str, status: HTTPStatus = HTTPStatus.OK) -> None:
            self.send_response(status)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def _events(self) -> None:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            cursor: dict = {}
            while not server.stopping.is_set():
                started = time.monotonic()
                snapshot = server.provider(cursor)
                cursor = snapshot.pop("cursor", cursor)
                snapshot["served_epoch"] = time.time()
                try:
                    self.wfile.write(b"data: " + json.dumps(snapshot).encode() + b"\n\n")
                    self.wfile.flush()
                except OSError:
                    return  # the page went away
                server.updates_sent += 1
                server.stopping.wait(max(0.0, server.update_s - (time.monotonic() - started)))

    return Handler
