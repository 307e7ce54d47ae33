"""A real headless browser for the console's tests: Debian's Chromium, driven over the
DevTools protocol (CDP) by a small WebSocket client of the standard library's (no driver
or extra package to install; only what a test needs: navigate, evaluate, mouse clicks,
screenshots)."""

from __future__ import annotations

import base64
import json
import os
import re
import secrets
import shutil
import socket
import struct
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from types import TracebackType
from typing import Any, Final
from urllib.parse import urlsplit

#: How long Chromium may take to say where its DevTools listen.
_START_S: Final = 60.0
_DEVTOOLS = re.compile(r"DevTools listening on (ws://\S+)")


def chromium() -> str | None:
    """The system's Chromium (``apt-get install chromium``), if any."""
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


class _WebSocket:
    """Just enough of RFC 6455 for CDP: text frames out (masked), text frames in."""

    def __init__(self, url: str, timeout_s: float) -> None:
        parts = urlsplit(url)
        self._sock = socket.create_connection((parts.hostname or "127.0.0.1", parts.port or 80),
                                              timeout=timeout_s)
        key = base64.b64encode(secrets.token_bytes(16)).decode()
        self._sock.sendall((f"GET {parts.path} HTTP/1.1\r\nHost: {parts.netloc}\r\n"
                            "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
                            ).encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self._sock.recv(4096)
            if not chunk:
                raise ConnectionError("DevTools closed the WebSocket handshake")
            head += chunk
        status = head.split(b"\r\n", 1)[0]
        if b" 101 " not in status:
            raise ConnectionError(f"DevTools refused the WebSocket: {status!r}")
        self._buffer = head.split(b"\r\n\r\n", 1)[1]

    def _read(self, n: int) -> bytes:
        while len(self._buffer) < n:
            chunk = self._sock.recv(1 << 16)
            if not chunk:
                raise ConnectionError("DevTools closed the WebSocket")
            self._buffer += chunk
        out, self._buffer = self._buffer[:n], self._buffer[n:]
        return out

    def send(self, text: str) -> None:
        data = text.encode()
        head = bytes([0x81])
        if len(data) < 126:
            head += bytes([0x80 | len(data)])
        elif len(data) < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", len(data))
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", len(data))
        mask = secrets.token_bytes(4)
        self._sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def receive(self) -> str:
        message = b""
        while True:
            first, second = self._read(2)
            length = second & 0x7F
            if length == 126:
                length = struct.unpack(">H", self._read(2))[0]
            elif length == 127:
                length = struct.unpack(">Q", self._read(8))[0]
            mask = self._read(4) if second & 0x80 else b""
            payload = self._read(length)
            if mask:
                payload = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
            opcode = first & 0x0F
            if opcode == 0x8:
                raise ConnectionError("DevTools closed the WebSocket")
            if opcode in (0x9, 0xA):  # ping, pong: nothing for CDP
                continue
            message += payload
            if first & 0x80:
                return message.decode()

    def close(self) -> None:
        self._sock.close()


class Browser:
    """One headless Chromium with one page, closed (and its profile removed) on exit."""

    def __init__(self, width: int = 1280, height: int = 1400, timeout_s: float = 30.0) -> None:
        binary = chromium()
        if binary is None:
            raise FileNotFoundError("no chromium (apt-get install chromium)")
        self.timeout_s = timeout_s
        self._profile = tempfile.mkdtemp(prefix="eaog-chromium-")
        args = [binary, "--headless", "--disable-gpu", "--no-first-run",
                "--no-default-browser-check", "--disable-extensions",
                "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
                f"--user-data-dir={self._profile}", f"--window-size={width},{height}",
                "about:blank"]
        if os.geteuid() == 0:
            args.insert(1, "--no-sandbox")  # Chromium's sandbox refuses to run as root
        self._proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.PIPE, text=True)
        self._ids = 0
        try:
            self._ws = _WebSocket(self._page_socket(), timeout_s)
            self.call("Page.enable")
            self.call("Runtime.enable")
        except BaseException:
            self.close()
            raise

    def _page_socket(self) -> str:
        assert self._proc.stderr is not None
        end = time.monotonic() + _START_S
        browser_url = None
        while time.monotonic() < end and browser_url is None:
            line = self._proc.stderr.readline()
            if not line and self._proc.poll() is not None:
                raise RuntimeError(f"chromium exited ({self._proc.returncode})")
            found = _DEVTOOLS.search(line)
            if found:
                browser_url = found.group(1)
        if browser_url is None:
            raise TimeoutError("chromium did not say where its DevTools listen")
        netloc = urlsplit(browser_url).netloc
        with urllib.request.urlopen(f"http://{netloc}/json/list", timeout=10) as answer:
            targets = json.loads(answer.read())
        return str(next(t for t in targets if t["type"] == "page")["webSocketDebuggerUrl"])

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        ws = getattr(self, "_ws", None)
        if ws is not None:
            ws.close()
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(10)
        if self._proc.stderr is not None:
            self._proc.stderr.close()
        shutil.rmtree(self._profile, ignore_errors=True)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        """One CDP command and its result (events meanwhile are dropped)."""
        self._ids += 1
        wanted = self._ids
        self._ws.send(json.dumps({"id": wanted, "method": method, "params": params}))
        while True:
            message = json.loads(self._ws.receive())
            if message.get("id") == wanted:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                result: dict[str, Any] = message.get("result", {})
                return result

    def open(self, url: str) -> None:
        self.call("Page.navigate", url=url)
        self.wait_for("document.readyState === 'complete'")

    def sign_in(self, login_file: Path) -> None:
        """Open the operator console's login page (a file only its user reads): it posts
        its key and lands on the console's page, signed in."""
        self.call("Page.navigate", url=login_file.as_uri())
        end = time.monotonic() + self.timeout_s
        while True:  # two navigations: the page, then its form's; evaluating may hit either
            try:
                if self.evaluate("location.protocol === 'http:' && document.readyState === "
                                 "'complete' && document.querySelector('#mission') !== null"):
                    return
            except RuntimeError:
                pass  # the document went away between two polls
            if time.monotonic() > end:
                raise TimeoutError(f"signing in with {login_file} never showed the console")
            time.sleep(0.1)

    def evaluate(self, expression: str) -> Any:
        """The expression's value in the page (a promise is awaited)."""
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True,
                           awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float | None = None) -> Any:
        """Poll until the expression is truthy; its value."""
        end = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > end:
                raise TimeoutError(f"the page never made {expression!r} true")
            time.sleep(0.1)

    def click(self, selector: str) -> None:
        """A real mouse click (pressed, released) at the middle of the element."""
        box = self.evaluate(f"(() => {{ const e = document.querySelector({json.dumps(selector)});"
                            " if (!e) return null; e.scrollIntoView({block: 'center'});"
                            " const r = e.getBoundingClientRect();"
                            " return [r.x + r.width / 2, r.y + r.height / 2]; })()")
        if box is None:
            raise LookupError(f"no element {selector!r} on the page")
        x, y = box
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left",
                      clickCount=1)

    def screenshot(self, path: Path, full_page: bool = True) -> Path:
        """A PNG of the page (the whole page, beyond the window, with ``full_page``)."""
        if not full_page:
            data = self.call("Page.captureScreenshot", format="png")["data"]
            path.write_bytes(base64.b64decode(data))
            return path
        # A window as tall as the page (no scrollbar, nothing cut at its edges), then back.
        width = self.evaluate("window.innerWidth")
        for _ in range(3):  # the page may grow once the scrollbar is gone
            height = self.evaluate("document.documentElement.scrollHeight")
            self.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                      deviceScaleFactor=1, mobile=False)
            if self.evaluate("document.documentElement.scrollHeight") <= height:
                break
        try:
            data = self.call("Page.captureScreenshot", format="png")["data"]
        finally:
            self.call("Emulation.clearDeviceMetricsOverride")
        path.write_bytes(base64.b64decode(data))
        return path
