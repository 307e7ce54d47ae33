"""The console's web server: one page, its script, a JSON state the page polls, and the one
POST that sends an operator's verdict.

Loopback only, and only for the Unix user who started it. Any user of the machine can
reach 127.0.0.1, so reaching it proves nothing: what does is a key only that user can read.
The key is drawn at start and written into a login page, a file of its own in a 0700
folder (0600), never into a page, a URL, a command line or a recording. Opening that file
posts the key to ``/login``, which answers with a session cookie (HttpOnly, SameSite=Lax);
the mission's state, its graph and every verdict need that cookie (401 without). This is
how Jupyter keeps a notebook server its user's, without the key in a URL another user could
read in ``/proc``. Besides: every request must name the console in its ``Host`` header (a
page of another site that rebinds its name to 127.0.0.1 is refused); a verdict comes as
JSON with the ``X-Console`` header (which a cross-site form cannot set), from no foreign
``Origin``. The page may not be framed.
"""

from __future__ import annotations

import hmac
import html
import json
import os
import secrets
import tempfile
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.cookies import CookieError, SimpleCookie
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any, Final
from urllib.parse import parse_qs, urlsplit

import msgspec

from eaog.protocol.messages import DecisionAck, Verdict

#: Only this address is ever bound.
LOOPBACK: Final = "127.0.0.1"
#: Largest verdict (or login) body read.
_MAX_BODY: Final = 4096
#: The header every verdict carries: a cross-site form cannot set one.
CSRF_HEADER: Final = "X-Console"
#: The session cookie's name, and the login page's file name.
COOKIE: Final = "eaog_console"
LOGIN_FILE: Final = "console-login.html"

#: Sends a verdict (mission, decision id, verdict, note) and returns the planner's ack.
Decide = Callable[[str, str, Verdict, str], DecisionAck]


def _asset(name: str) -> bytes:
    return resources.files("eaog.services.console").joinpath(name).read_bytes()


class ConsoleServer:
    """The HTTP server, on its own thread once :meth:`start` ed."""

    def __init__(self, port: int, view: Callable[[str | None], dict[str, Any]],
                 decide: Decide, graph_svg: Callable[[str | None], str | None],
                 folder: Path | None = None) -> None:
        """``folder``: where the login page is written (a private one, 0700; default a new
        temporary one)."""
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} is not a TCP port")
        self._key = secrets.token_urlsafe(32)
        self._session = secrets.token_urlsafe(32)
        self._folder = folder
        self._made: Path | None = None  # the temporary folder made for the login page
        self.login_file: Path | None = None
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
        self.login_file = self._write_login()
        self._thread = threading.Thread(target=self._http.serve_forever, name="console:http",
                                        daemon=True)
        self._thread.start()

    def close(self) -> None:
        if self._thread is not None:
            self._http.shutdown()
            self._thread.join(timeout=5.0)
        self._http.server_close()
        if self.login_file is not None:
            self.login_file.unlink(missing_ok=True)  # the key is worth nothing now
        if self._made is not None:
            self._made.rmdir()

    def _write_login(self) -> Path:
        """The login page: opened in the browser, it posts the key to ``/login``."""
        if self._folder is None:
            self._made = folder = Path(tempfile.mkdtemp(prefix="eaog-console-"))  # 0700
        else:
            folder = self._folder
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        if os.stat(folder).st_mode & 0o077:
            raise PermissionError(f"{folder} is open to other users: the console's login "
                                  "page goes only into a folder of its user's (chmod 700)")
        path = folder / LOGIN_FILE
        page = (f'<!doctype html><meta charset="utf-8"><title>eaog console login</title>'
                f'<form method="post" action="{html.escape(self.url)}login">'
                f'<input type="hidden" name="key" value="{html.escape(self._key)}">'
                '<noscript><button>Open the console</button></noscript></form>'
                '<script>document.forms[0].submit()</script>\n')
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            out.write(page)
        return path

    def key_ok(self, key: str) -> bool:
        return hmac.compare_digest(key.encode(), self._key.encode())

    def session_ok(self, cookie_header: str | None) -> bool:
        if not cookie_header:
            return False
        try:
            morsel = SimpleCookie(cookie_header).get(COOKIE)
        except CookieError:
            return False
        return morsel is not None and hmac.compare_digest(morsel.value.encode(),
                                                          self._session.encode())

    def session_cookie(self) -> str:
        return f"{COOKIE}={self._session}; HttpOnly; SameSite=Lax; Path=/"

    def hosts(self) -> set[str]:
        return {f"{LOOPBACK}:{self.port}", f"localhost:{self.port}"}

    def page(self) -> bytes:
        return self._page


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

    def _signed_in(self) -> bool:
        if self.server_console.session_ok(self.headers.get("Cookie")):
            return True
        self._refuse(HTTPStatus.UNAUTHORIZED, "not signed in: open the console's login page "
                     "(`eaog run --console` prints where it is; only its user can read it)")
        return False

    def _post_ok(self) -> bool:
        console = self.server_console
        origin = self.headers.get("Origin")
        if origin is not None and origin.removeprefix("http://") not in console.hosts():
            return self._refuse(HTTPStatus.FORBIDDEN, f"foreign origin {origin}")
        if not self._signed_in():
            return False
        if CSRF_HEADER not in self.headers:
            return self._refuse(HTTPStatus.FORBIDDEN, f"a verdict carries {CSRF_HEADER}")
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
        if url.path == "/console.js":
            self._send(HTTPStatus.OK, console._script, "text/javascript; charset=utf-8")
        elif url.path in ("/", "/api/state", "/api/graph.svg") and not self._signed_in():
            return
        elif url.path == "/":
            self._send(HTTPStatus.OK, console.page(), "text/html; charset=utf-8")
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
        if not self._host_ok():
            return
        if urlsplit(self.path).path == "/login":
            self._login()
            return
        if not self._post_ok():
            return
        if urlsplit(self.path).path != "/api/decide":
            self._refuse(HTTPStatus.NOT_FOUND, "POST /api/decide only")
            return
        data = self._body()
        if data is None:
            return
        try:
            body = msgspec.json.decode(data, type=_Verdict)
        except msgspec.DecodeError as exc:
            self._refuse(HTTPStatus.BAD_REQUEST, f"not a verdict: {exc}")
            return
        ack = self.server_console._decide(body.mission, body.decision_id, body.verdict,
                                          body.note)
        self._json({"accepted": ack.accepted, "detail": ack.detail})

    def _body(self) -> bytes | None:
        """The request's body, 1 to ``_MAX_BODY`` bytes; None (refused) otherwise."""
        try:
            length = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            length = -1
        if not 0 < length <= _MAX_BODY:
            self._refuse(HTTPStatus.BAD_REQUEST, f"a body of 1 to {_MAX_BODY} bytes")
            return None
        return self.rfile.read(length)

    def _login(self) -> None:
        """The login page's form (its ``Origin`` is ``null``: a file): the key, then a
        session cookie and the page; a wrong key gets nothing."""
        data = self._body()
        if data is None:
            return
        key = parse_qs(data.decode("ascii", "replace")).get("key", [""])[0]
        if not self.server_console.key_ok(key):
            self._refuse(HTTPStatus.FORBIDDEN, "wrong key")
            return
        self.send_response(HTTPStatus.SEE_OTHER)
        self.send_header("Location", "/")
        self.send_header("Set-Cookie", self.server_console.session_cookie())
        self.send_header("Content-Length", "0")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()


class _Verdict(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    mission: str
    decision_id: str
    verdict: Verdict
    note: str = ""
