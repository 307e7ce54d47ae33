"""DelayProxy against a plain TCP echo server: delay per direction, byte order under jitter,
half-close, loopback-only, and a clean stop (in-process and as a command)."""

from __future__ import annotations

import contextlib
import queue
import signal
import socket
import socketserver
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest

from eaog.deploy.delay_proxy import DelayProxy, parse_args

TIMEOUT_S = 20.0



class _Echo(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        while data := self.request.recv(65536):
            self.request.sendall(data)


@pytest.fixture
def echo_port() -> Iterator[int]:
    server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), _Echo)
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server.server_address[1]
    finally:
        server.shutdown()
        server.server_close()
        thread.join(TIMEOUT_S)


def _connect(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT_S)
    sock.settimeout(TIMEOUT_S)
    return sock


def _recv_exactly(sock: socket.socket, size: int) -> bytes:
    data = bytearray()
    while len(data) < size:
        chunk = sock.recv(size - len(data))
        if not chunk:
            break
        data += chunk
    return bytes(data)


def test_adds_the_delay_in_each_direction(echo_port: int) -> None:
    with DelayProxy(("127.0.0.1", 0), ("127.0.0.1", echo_port), delay_s=0.2) as proxy, \
            _connect(proxy.port) as sock:
        started = time.monotonic()
        sock.sendall(b"ping")
        assert _recv_exactly(sock, 4) == b"ping"
        assert time.monotonic() - started >= 0.4
        assert proxy.bytes_up == proxy.bytes_down == 4


def test_a_blackout_holds_every_byte_and_new_connections_until_it_ends(
        echo_port: int) -> None:
    """Nothing passes while the link is down, in either direction, on a connection that
    was open or one opened meanwhile; everything passes after, in order."""
    with DelayProxy(("127.0.0.1", 0), ("127.0.0.1", echo_port), delay_s=0.0) as proxy, \
            _connect(proxy.port) as sock:
        sock.sendall(b"before")
        assert _recv_exactly(sock, 6) == b"before"
        proxy.blackout(1.0)
        started = time.monotonic()
        sock.sendall(b"during")
        with _connect(proxy.port) as late:
            late.sendall(b"late")
            assert _recv_exactly(late, 4) == b"late"
            assert time.monotonic() - started >= 0.9
        assert _recv_exactly(sock, 6) == b"during"
        sock.sendall(b"after")
        assert _recv_exactly(sock, 5) == b"after"


def test_keeps_byte_order_under_jitter(echo_port: int) -> None:
    payload = b"".join(i.to_bytes(4, "big") for i in range(20_000))
    with DelayProxy(("127.0.0.1", 0), ("127.0.0.1", echo_port), delay_s=0.02,
                    jitter_s=0.02, seed=7) as proxy, _connect(proxy.port) as sock:
        for offset in range(0, len(payload), 997):  # many small writes -> many chunks
            sock.sendall(payload[offset:offset + 997])
        assert _recv_exactly(sock, len(payload)) == payload


def test_half_close_is_forwarded(echo_port: int) -> None:
    with DelayProxy(("127.0.0.1", 0), ("127.0.0.1", echo_port), delay_s=0.05) as proxy, \
            _connect(proxy.port) as sock:
        sock.sendall(b"bye")
        sock.shutdown(socket.SHUT_WR)
        assert _recv_exactly(sock, 3) == b"bye"
        assert sock.recv(1) == b""  # the echo server saw EOF and closed


def test_unreachable_target_closes_the_client() -> None:
    with socket.socket() as unused:
        unused.bind(("127.0.0.1", 0))
        dead_port = unused.getsockname()[1]
    with DelayProxy(("127.0.0.1", 0), ("127.0.0.1", dead_port), delay_s=0.0) as proxy, \
            _connect(proxy.port) as sock, \
            contextlib.suppress(ConnectionResetError):  # closed or reset: either way, gone
        assert sock.recv(1) == b""


@pytest.mark.parametrize(("listen", "target"), [
    (("0.0.0.0", 0), ("127.0.0.1", 1)),
    (("127.0.0.1", 0), ("10.0.0.1", 80)),
    (("127.0.0.1", 0), ("example.org", 80)),
])
def test_refuses_non_loopback_addresses(listen: tuple[str, int],
                                        target: tuple[str, int]) -> None:
    with pytest.raises(ValueError, match="loopback-only"):
        DelayProxy(listen, target, delay_s=0.1)


def test_close_drops_connections_and_stops_the_thread(echo_port: int) -> None:
    proxy = DelayProxy(("127.0.0.1", 0), ("127.0.0.1", echo_port), delay_s=5.0)
    with proxy, _connect(proxy.port) as sock:
        sock.sendall(b"queued for five seconds")  # still in the proxy's queue at close
        port = proxy.port
    assert proxy._thread is None
    with pytest.raises(ConnectionRefusedError):
        _connect(port).close()


def test_command_line_runs_until_sigterm(echo_port: int) -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    process = subprocess.Popen(
        [sys.executable, "-m", "eaog.deploy.delay_proxy", "--listen", f"127.0.0.1:{port}",
         "--target", f"127.0.0.1:{echo_port}", "--delay", "0.1"],
        stdout=subprocess.PIPE, text=True)
    assert process.stdout is not None
    lines: queue.Queue[str] = queue.Queue()
    stdout = process.stdout

    def pump() -> None:
        for line in stdout:
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()
    try:
        assert lines.get(timeout=TIMEOUT_S).startswith("delay proxy ready")
        with _connect(port) as sock:
            sock.sendall(b"hi")
            assert _recv_exactly(sock, 2) == b"hi"
        process.send_signal(signal.SIGTERM)
        assert process.wait(TIMEOUT_S) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(TIMEOUT_S)
        process.stdout.close()


def test_command_line_refuses_a_public_listen_address() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "eaog.deploy.delay_proxy", "--listen", "0.0.0.0:17448",
         "--target", "127.0.0.1:7447", "--delay", "0.5"],
        capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 2
    assert "loopback" in done.stderr


def test_parse_args() -> None:
    args = parse_args(["--listen", "127.0.0.1:17448", "--target", "[::1]:7447",
                       "--delay", "0.5", "--jitter", "0.1", "--seed", "3"])
    assert args.listen == ("127.0.0.1", 17448)
    assert args.target == ("::1", 7447)
    assert (args.delay, args.jitter, args.seed) == (0.5, 0.1, 3)
    with pytest.raises(SystemExit):
        parse_args(["--listen", "nope", "--target", "127.0.0.1:1", "--delay", "1"])


def test_a_taken_port_fails_at_start(echo_port: int) -> None:
    with pytest.raises(OSError):
        DelayProxy(("127.0.0.1", echo_port), ("127.0.0.1", echo_port), delay_s=0.0).start()
