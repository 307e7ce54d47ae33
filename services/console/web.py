"""The console's web server: one page, its script, a JSON state the page polls, and the one
POST that sends an operator's verdict.

Loopback only, and no open door into an authenticated stack: it binds 127.0.0.1 and
nothing else; every request must name it in its ``Host`` header (a page of another site
that rebinds its name to 127.0.0.1 is refused); a verdict must carry the random token the
page was served with (another site's page cannot read it) as a header (which a cross-site
form cannot set), in JSON, from no foreign ``Origin``. The page may not be framed.
"""

from __future__ import annotations

import hmac
import json
import secrets
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any, Final
from urllib.parse import parse_qs, urlsplit

import msgspec

from eaog.protocol.messages import DecisionAck, Verdict

#: Only this address is ever bound.
LOOPBACK: Final = "127.0.0.1"
#: Largest verdict body read.
_MAX_BODY: Final = 4096
TOKEN_HEADER: Final = "X-Console-Token"

#: Sends a verdict (mission, decision id, verdict, note) and returns the planner's ack.
Decide = Callable[[str, str, Verdict, str], DecisionAck]


def _asset(name: str) -> bytes:
    return resources.files("eaog.services.console").joinpath(name).read_bytes()


class ConsoleServer:
    """The HTTP server, on its own thread once :meth:`start` ed."""

    def __init__(self, port: int, view: Callable[[str | None], dict[str, Any]],
                 decide: Decide, graph_svg: Callable[[str | None], str | None]) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} is not a TCP port")
        self.token = secrets.token_urlsafe(32)
        self._view, self._decide, self._graph_svg = view, decide, graph_svg
        self._page = _asset("page.html")
        self._script = _asset("console.js")
        console = self

        class Handler(_Handler):
            server_console = console

        try:
            self._http = ThreadingHTTPServer((LOOPBACK, port), Handler)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot serve the page on {LOOPBACK}:{port}: "
                          f"{exc.strerror}") from exc
        self._http.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        port: int = self._http.server_address[1]
        return port

    @property
    def url(self) -> str:
        return f"http://{LOOPBACK}:{self.port}/"

    def start(self) -> None:
        self._thread = threading.Thread(target=self._http.serve_forever, name="console:http",
                                        daemon=True)
        self._thread.start()

    def close(self) -> None:
        if self._thread is not None:
            self._http.shutdown()
            self._thread.join(timeout=5.0)
        self._http.server_close()

    def hosts(self) -> set[str]:
        return {f"{LOOPBACK}:{self.port}", f"localhost:{self.port}"}

    def page(self) -> bytes:
        return self._page.replace(b"{{TOKEN}}", self.token.encode("ascii"))


class _Handler(BaseHTTPRequestHandler):
    server_console: ConsoleServer
    protocol_version = "HTTP/1.1"
    server_version = "eaog-console"

    def log_message(self, format: str, *args: Any) -> None:
        pass  # the page polls twice a second: no line per request

    # --- checks ----------------------------------------------------------------------------

    def _host_ok(self) -> bool:
        if self.headers.get("Host", "") in self.server_console.hosts():
            return True
        self._send(HTTPStatus.MISDIRECTED_REQUEST, b"this console answers only as "
                   + self.server_console.url.encode() + b"\n", "text/plain")
        return False

    def _post_ok(self) -> bool:
        console = self.server_console
        origin = self.headers.get("Origin")
        if origin is not None and origin.removeprefix("http://") not in console.hosts():
            return self._refuse(HTTPStatus.FORBIDDEN, f"foreign origin {origin}")
        token = self.headers.get(TOKEN_HEADER, "")
        if not hmac.compare_digest(token.encode(), console.token.encode()):
            return self._refuse(HTTPStatus.FORBIDDEN, "missing or wrong console token")
        if self.headers.get_content_type() != "application/json":
            return self._refuse(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "send application/json")
        return True

    def _refuse(self, status: HTTPStatus, why: str) -> bool:
        self._json({"accepted": False, "detail": why}, status)
        return False

    # --- answers ---------------------------------------------------------------------------

    def _send(self, status: HTTPStatus, body: bytes, kind: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Frame-Options", "DENY")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        self.send_header("Content-Security-Policy",
                         "default-src 'self'; style-src 'self' 'unsafe-inline'; "
                         "img-src 'self' data:; frame-ancestors 'none'")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, data: Any, status: HTTPStatus = HTTPStatus.OK) -> None:
        self._send(status, json.dumps(data).encode(), "application/json")

    def do_GET(self) -> None:
        if not self._host_ok():
            return
        url = urlsplit(self.path)
        mission = parse_qs(url.query).get("mission", [None])[0]
        console = self.server_console
        if url.path == "/":
            self._send(HTTPStatus.OK, console.page(), "text/html; charset=utf-8")
        elif url.path == "/console.js":
            self._send(HTTPStatus.OK, console._script, "text/javascript; charset=utf-8")
        elif url.path == "/api/state":
            self._json(console._view(mission))
        elif url.path == "/api/graph.svg":
            svg = console._graph_svg(mission)
            if svg is None:
                self._send(HTTPStatus.NOT_FOUND, b"no graph (yet)\n", "text/plain")
            else:
                self._send(HTTPStatus.OK, svg.encode(), "image/svg+xml")
        else:
            self._send(HTTPStatus.NOT_FOUND, b"not here\n", "text/plain")

    do_HEAD = do_GET

    def do_POST(self) -> None:
        if not self._host_ok() or not self._post_ok():
            return
        if urlsplit(self.path).path != "/api/decide":
            self._refuse(HTTPStatus.NOT_FOUND, "POST /api/decide only")
            return
        try:
            length = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            length = -1
        if not 0 < length <= _MAX_BODY:
            self._refuse(HTTPStatus.BAD_REQUEST, f"a body of 1 to {_MAX_BODY} bytes")
            return
        try:
            body = msgspec.json.decode(self.rfile.read(length), type=_Verdict)
        except msgspec.DecodeError as exc:
            self._refuse(HTTPStatus.BAD_REQUEST, f"not a verdict: {exc}")
            return
        ack = self.server_console._decide(body.mission, body.decision_id, body.verdict,
                                          body.note)
        self._json({"accepted": ack.accepted, "detail": ack.detail})


class _Verdict(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    mission: str
    decision_id: str
    verdict: Verdict
    note: str = ""
