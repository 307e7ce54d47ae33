"""A loopback TCP proxy that adds a one-way delay (and optional jitter) in each direction.

The kernel here has no netem, so tests and users put this between a client and the router
to emulate a slow link:

    python -m eaog.deploy.delay_proxy --listen 127.0.0.1:17448 --target 127.0.0.1:7447 --delay 0.5

Each chunk read from one side is stamped ``now + delay (+ jitter)`` and written to the other
side no earlier than that. Release times never decrease, so jitter cannot reorder bytes. The
queue of each direction is bounded: when it is full the proxy stops reading that side and
TCP's own flow control pushes back on the sender. Loopback addresses only — it is a test
instrument, not a relay — except for a target in a private range from inside a network
namespace of its own (``deploy/twohost.py`` creates two, joined by a veth pair: nothing
else is reachable from there).

A blackout (:meth:`DelayProxy.blackout`, or SIGUSR1 with ``--blackout SECONDS``) holds every
byte of every connection, and every new connection, until it ends: a link that is down, as
TCP sees it (zenoh then drops its session once its lease runs out, and opens a new one
after).

Publishes, subscribes and serves nothing (it does not speak Zenoh; it forwards bytes).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import ipaddress
import os
import random
import signal
import sys
import threading
import time
from collections.abc import Awaitable, Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Final

from eaog.services.transport.signals import stop_event

Address = tuple[str, int]

#: Largest chunk read at once, and chunks queued per direction before reading pauses.
CHUNK_BYTES: Final = 65536
QUEUE_CHUNKS: Final = 256
#: Loop turns granted at stop to connections asyncio is still accepting.
_SETTLE_TURNS: Final = 20
#: Bound on starting and stopping the background loop.
_THREAD_TIMEOUT_S: Final = 10.0


def in_own_network_namespace() -> bool:
    """Whether this process runs in a network namespace eaog made (``ip netns add
    eaog-…``, bind-mounted under /run/netns): one that reaches nothing but its veth peer."""
    try:
        own = os.stat("/proc/self/ns/net")
        named = [os.stat(path) for path in Path("/run/netns").glob("eaog-*")]
    except OSError:
        return False
    return any((n.st_dev, n.st_ino) == (own.st_dev, own.st_ino) for n in named)


def _target(address: Address) -> Address:
    """A loopback target, or a private one from inside a namespace of our own."""
    host, port = address
    with contextlib.suppress(ValueError):
        ip = ipaddress.ip_address(host)
        if ip.is_private and not ip.is_loopback and in_own_network_namespace():
            if not 0 <= port <= 65535:
                raise ValueError(f"delay proxy target port {port} is out of range")
            return host, port
    return _loopback(address, "target")


def _loopback(address: Address, role: str) -> Address:
    """``address`` with ``localhost`` resolved; refuses anything but a loopback IP."""
    host, port = address
    if host == "localhost":
        host = "127.0.0.1"
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"delay proxy {role} {host!r} is not an IP address; the proxy is "
                         "loopback-only (use 127.0.0.1 or ::1)") from None
    if not ip.is_loopback:
        raise ValueError(f"delay proxy {role} {host} is not a loopback address; the proxy "
                         "is loopback-only (use 127.0.0.1 or ::1)")
    if not 0 <= port <= 65535:
        raise ValueError(f"delay proxy {role} port {port} is out of range")
    return host, port


class _TrackedProtocol(asyncio.StreamReaderProtocol):
    """A stream protocol that keeps its transport in ``transports`` while connected, so the
    proxy can close every socket at stop, even one whose handler has not started yet."""

    def __init__(self, transports: set[asyncio.BaseTransport],
                 on_connect: Callable[[asyncio.StreamReader, asyncio.StreamWriter],
                                      Awaitable[None]] | None,
                 reader: asyncio.StreamReader | None = None) -> None:
        super().__init__(reader or asyncio.StreamReader(limit=CHUNK_BYTES), on_connect)
        self._tracked = transports
        self._mine: asyncio.BaseTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._mine = transport
        self._tracked.add(transport)
        super().connection_made(transport)

    def connection_lost(self, exc: Exception | None) -> None:
        if self._mine is not None:
            self._tracked.discard(self._mine)
        super().connection_lost(exc)


class DelayProxy:
    """Forward TCP connections from ``listen`` to ``target``, delaying each direction.

    Use as a context manager: it runs its own asyncio loop on a background thread and stops
    it (closing every connection) on exit. ``listen`` may use port 0; :attr:`port` is then
    the port actually bound.
    """

    def __init__(self, listen: Address, target: Address, delay_s: float,
                 jitter_s: float = 0.0, seed: int | None = None) -> None:
        if delay_s < 0 or jitter_s < 0:
            raise ValueError(f"delay and jitter must be >= 0, got {delay_s}, {jitter_s}")
        self.listen = _loopback(listen, "listen address")
        self.target = _target(target)
        self.delay_s = delay_s
        self.jitter_s = jitter_s
        self._rng = random.Random(seed)
        self.port = self.listen[1]
        #: Bytes forwarded client->target and target->client, and connections accepted.
        self.bytes_up = 0
        self.bytes_down = 0
        self.connections = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stopped: asyncio.Event | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._transports: set[asyncio.BaseTransport] = set()
        self._failure: list[BaseException] = []
        #: Until when (the loop's monotonic clock) nothing passes: a blackout.
        self._dark_until = 0.0

    def blackout(self, seconds: float) -> None:
        """Hold every byte, and every new connection, for ``seconds`` from now (any thread,
        or a signal handler: one float is set)."""
        self._dark_until = time.monotonic() + seconds

    async def _light(self) -> None:
        """Wait out a blackout (bounded by its length, checked again after each wait)."""
        loop = asyncio.get_running_loop()
        for _ in range(1000):
            dark = self._dark_until - loop.time()
            if dark <= 0:
                return
            await asyncio.sleep(dark)

    # --- background-thread use ------------------------------------------------------------

    def __enter__(self) -> DelayProxy:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def start(self) -> None:
        """Bind and start forwarding on a background thread; raises if binding fails."""
        ready = threading.Event()
        failure = self._failure

        def main() -> None:
            try:
                asyncio.run(self.run(ready))
            except BaseException as exc:  # raised by start() or, if later, by close()
                failure.append(exc)
                ready.set()

        self._thread = threading.Thread(target=main, name="delay-proxy", daemon=True)
        self._thread.start()
        if not ready.wait(_THREAD_TIMEOUT_S):
            raise TimeoutError("delay proxy did not start")
        if failure:
            self._thread.join(_THREAD_TIMEOUT_S)
            self._thread = None
            raise failure.pop()

    def close(self) -> None:
        """Stop accepting, drop every connection, end the loop (bounded wait)."""
        loop, stopped = self._loop, self._stopped
        if loop is not None and stopped is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # loop already finished
                loop.call_soon_threadsafe(stopped.set)
        if self._thread is not None:
            self._thread.join(_THREAD_TIMEOUT_S)
            if self._thread.is_alive():
                raise TimeoutError("delay proxy did not stop")
            self._thread = None
        if self._failure:
            raise RuntimeError("delay proxy failed while running") from self._failure[0]

    # --- the proxy itself -----------------------------------------------------------------

    async def run(self, ready: threading.Event | None = None) -> None:
        """Serve until :meth:`close` is called (from any thread)."""
        loop = self._loop = asyncio.get_running_loop()
        self._stopped = asyncio.Event()
        server = await loop.create_server(
            lambda: _TrackedProtocol(self._transports, self._accept), *self.listen)
        self.port = server.sockets[0].getsockname()[1]
        if ready is not None:
            ready.set()
        async with server:
            await self._stopped.wait()
            # Stop accepting first, keeping the server open: a connection accepted a moment
            # ago is still being set up by asyncio's own task, and in Python 3.11 that task
            # leaks the socket if the server is closed under it. Give such tasks a few loop
            # turns to hand over to our handler; then close the server and every transport.
            for sock in server.sockets:
                loop.remove_reader(sock.fileno())
            current = asyncio.current_task()
            for _ in range(_SETTLE_TURNS):
                await asyncio.sleep(0)
                if all(t is current or t in self._tasks for t in asyncio.all_tasks()):
                    break
            server.close()
            for transport in list(self._transports):
                transport.close()
            for task in list(self._tasks):
                task.cancel()
            if self._tasks:
                await asyncio.wait(self._tasks, timeout=_THREAD_TIMEOUT_S)

    async def _accept(self, client_r: asyncio.StreamReader,
                      client_w: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        self.connections += 1
        writers = [client_w]
        try:
            await self._light()
            target_r, target_w = await self._connect_target()
            writers.append(target_w)
            await asyncio.gather(self._pipe(client_r, target_w, up=True),
                                 self._pipe(target_r, client_w, up=False))
        except (OSError, asyncio.CancelledError):
            pass  # target refused, a side reset, or the proxy is closing: drop the pair
        finally:
            for writer in writers:
                await _close(writer)
            self._tasks.discard(task)

    async def _connect_target(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        """``asyncio.open_connection``, with the transport tracked like accepted ones."""
        loop = asyncio.get_running_loop()
        reader = asyncio.StreamReader(limit=CHUNK_BYTES, loop=loop)
        protocol = _TrackedProtocol(self._transports, None, reader)
        transport, _ = await loop.create_connection(lambda: protocol, *self.target)
        return reader, asyncio.StreamWriter(transport, protocol, reader, loop)

    def _release_time(self, now: float, last: float) -> float:
        jitter = self._rng.uniform(-self.jitter_s, self.jitter_s) if self.jitter_s else 0.0
        return max(now + max(0.0, self.delay_s + jitter), last)

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                    up: bool) -> None:
        """One direction: a reader stamping chunks into a bounded queue, a writer releasing
        them on time. EOF is delayed like data and passed on as a half-close."""
        loop = asyncio.get_running_loop()
        chunks: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue(QUEUE_CHUNKS)

        async def read() -> None:
            last = 0.0
            while True:
                try:
                    data = await reader.read(CHUNK_BYTES)
                except OSError:
                    data = b""
                last = self._release_time(loop.time(), last)
                await chunks.put((last, data))
                if not data:
                    return

        async def write() -> None:
            while True:
                release, data = await chunks.get()
                wait = release - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                await self._light()
                if not data:
                    if writer.can_write_eof():
                        with contextlib.suppress(OSError):
                            writer.write_eof()
                    return
                if up:  # counted first: the peer may read the bytes before write() returns
                    self.bytes_up += len(data)
                else:
                    self.bytes_down += len(data)
                writer.write(data)
                try:
                    await writer.drain()
                except OSError:
                    return

        reading = asyncio.ensure_future(read())
        try:
            await write()
        finally:
            reading.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await reading


async def _close(writer: asyncio.StreamWriter) -> None:
    """Close a stream and wait (bounded) until its transport is gone, so no transport is
    left for the garbage collector to warn about."""
    writer.close()
    with contextlib.suppress(OSError, asyncio.CancelledError, TimeoutError):
        await asyncio.wait_for(writer.wait_closed(), timeout=1.0)


def _address(text: str) -> Address:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m eaog.deploy.delay_proxy",
                                     description="Loopback TCP proxy adding a one-way delay.")
    parser.add_argument("--listen", type=_address, required=True, metavar="HOST:PORT")
    parser.add_argument("--target", type=_address, required=True, metavar="HOST:PORT")
    parser.add_argument("--delay", type=float, required=True, metavar="SECONDS",
                        help="one-way delay added in each direction")
    parser.add_argument("--jitter", type=float, default=0.0, metavar="SECONDS",
                        help="uniform +/- jitter on each chunk's delay (order is kept)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the jitter")
    parser.add_argument("--blackout", type=float, default=0.0, metavar="SECONDS",
                        help="on SIGUSR1, hold everything this long (a link that is down)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        proxy = DelayProxy(args.listen, args.target, args.delay, args.jitter, args.seed)
    except ValueError as exc:
        print(f"delay proxy: {exc}", file=sys.stderr)
        return 2
    stop = stop_event()
    if args.blackout > 0:
        signal.signal(signal.SIGUSR1, lambda signum, frame: proxy.blackout(args.blackout))
    with proxy:
        print(f"delay proxy ready: {proxy.listen[0]}:{proxy.port} -> "
              f"{proxy.target[0]}:{proxy.target[1]} delay {args.delay:g} s", flush=True)
        while not stop.wait(timeout=1.0):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
