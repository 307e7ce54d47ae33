"""Helpers shared by the tests that start real processes and sockets."""

from __future__ import annotations

import contextlib
import queue
import socket
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO, Any

from eaog.services.transport import TransportConfig


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def stop_process(process: subprocess.Popen[Any], timeout_s: float) -> None:
    """Terminate, then kill; always reaps the process and closes its output pipe."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout_s)
    if process.stdout is not None:
        process.stdout.close()


#: Bound on the router coming up (its ``ready`` line) and on it going down.
ROUTER_START_S = 30.0
ROUTER_STOP_S = 15.0




def line_queue(stream: IO[str]) -> queue.Queue[str | None]:
    """A queue fed with ``stream``'s lines by a daemon thread (None at EOF)."""
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        for line in stream:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return lines


@dataclass
class RouterProcess:
    process: subprocess.Popen[str]
    port: int
    lines: queue.Queue[str | None]

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def stop(self) -> None:
        stop_process(self.process, ROUTER_STOP_S)


def start_router(*extra: str) -> RouterProcess:
    """Spawn ``python -m eaog.services.transport.router`` on a free port; returns once it
    printed its ``ready`` line (retries another port if one was taken meanwhile)."""
    for _ in range(3):
        port = free_port()
        process = subprocess.Popen(
            [sys.executable, "-m", "eaog.services.transport.router",
             "--listen", f"tcp/127.0.0.1:{port}", *extra],
            stdout=subprocess.PIPE, text=True)
        assert process.stdout is not None
        router = RouterProcess(process, port, line_queue(process.stdout))
        try:
            line = router.lines.get(timeout=ROUTER_START_S)
        except queue.Empty:
            line = None
        if line is not None and line.startswith("eaog router ready"):
            return router
        router.stop()
    raise RuntimeError("the router did not start on three free ports")


def client_config(endpoint: str, **overrides: Any) -> TransportConfig:
    return TransportConfig(mode="client", connect=(endpoint,), **overrides)


@contextlib.contextmanager
def services_in_process(*services: tuple[str, list[str]]) -> Iterator[TransportConfig]:
    """The named service programs (with their arguments), each in a thread over a fresh
    in-process network, as ``eaog run --in-process`` composes them; stopped on the way out.
    Yields the network's transport for the test's own node."""
    from eaog.services.program import program

    transport = TransportConfig(connect=(f"inproc/test-{uuid.uuid4().hex[:8]}",))
    stop = threading.Event()
    threads = []
    for name, args in services:
        _, body = program(name).prepare(args, transport, announce=False)
        threads.append(threading.Thread(target=body, args=(stop,), daemon=True,
                                        name=f"test:{name}"))
        threads[-1].start()
    try:
        yield transport
    finally:
        stop.set()
        for thread in threads:
            thread.join(timeout=15)
