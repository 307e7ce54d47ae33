"""The stack's supervisor: starts the router, then every service of a profile, and keeps them up.

    eaog up --profile deploy/profiles/local.toml

Readiness is a liveliness token (``eaog/alive/{token}``), never a sleep. Every child is its own
command (``subprocess.Popen``: fork and exec in C, no Python runs in the child), because a
process forked after ``zenoh.open`` hangs opening its own session (seen with zenoh 1.x). Each
child gets its own process group, so a terminal's Ctrl-C reaches only the supervisor, which
then shuts the stack down in order: services wave by wave in reverse start order, the router last,
each SIGINT -> SIGTERM -> SIGKILL with timeouts (as ``ros2 launch``). A crashed child is
restarted with exponential back-off up to its limit. With ``[router] external = true`` the
router is another host's: the supervisor connects to ``router.connect`` and starts,
restarts and stops only services.
Every line a child writes (stdout and stderr) is printed as ``[name] line``; the supervisor's
own lines are ``[supervisor] …``.

Liveliness: watches ``eaog/alive/*`` through one client :class:`Node`; declares nothing.
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import queue
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Final, TextIO

import msgspec

from eaog.deploy.delay_proxy import DelayProxy
from eaog.deploy.profile import (
    ROUTER,
    SUPERVISOR,
    ProfileError,
    ProfileSpec,
    RestartSpec,
    expand,
    for_task,
    free_loopback_port,
    placeholder_values,
    service_commands,
    with_delays,
)
from eaog.protocol import keys
from eaog.services.persist import STATE_DIR_ENV, Tally
from eaog.services.program import UsageError, program, program_of_command
from eaog.services.transport import Node, NodeClosed, ServicesMissing, TransportConfig, heartbeat
from eaog.services.transport.access import (
    CREDENTIALS_ENV,
    TLS_ROOT_CA_ENV,
    AccessError,
    AccessFolder,
    default_folder,
    joining,
    read_credentials,
)

#: Lines of each child's output kept for error messages.
_TAIL_LINES: Final = 20
#: Longest a wait sleeps before it rechecks stop requests, exits and due restarts.
_SLICE_S: Final = 0.1
#: Longest single attempt to open a session with an external router.
_CONNECT_SLICE_S: Final = 1.0
#: How long to wait for a child after SIGKILL, and for its output to drain.
_KILL_WAIT_S: Final = 10.0
#: A child whose token went while its process still runs is hung (SIGSTOP, a frozen
#: process: the router drops a session only when its lease ran out without keep-alives)
#: once this much longer has passed without its exit: a process that is ending on its own
#: is reaped well within it.
_HUNG_GRACE_S: Final = 2.0
#: A child the kernel holds stopped (SIGSTOP: state ``T`` in ``/proc/PID/stat``) this long
#: is frozen, not busy: a process working, however hard, is running or sleeping. It is
#: killed and restarted at once, not after its session's 20 s lease. (A process stopped
#: under a debugger, state ``t``, is left alone.)
_STOPPED_GRACE_S: Final = 1.0
#: The recorder's token: a reset leaves it running (the recording goes on).
_RECORDER: Final = "recorder"
#: Files of the state folder: the supervisor's pid, and how many resets it has done.
SUPERVISOR_PID: Final = "supervisor.pid"
RESETS: Final = "resets"
#: The line ``eaog.services.transport.router`` prints once it listens.
_ROUTER_READY: Final = "eaog router ready"


def _host(endpoint: str) -> str:
    """``tls/192.168.10.2:7447`` -> ``192.168.10.2``."""
    return endpoint.partition("/")[2].rsplit(":", 1)[0].strip("[]")


class StackFailed(RuntimeError):
    """:meth:`Supervisor.start` could not bring the stack up (everything is stopped again).
    ``failed`` names the children that did not come up."""

    def __init__(self, message: str, failed: Sequence[str], *, interrupted: bool = False) -> None:
        super().__init__(message)
        self.failed = tuple(failed)
        self.interrupted = interrupted


class ServiceGaveUp(RuntimeError):
    """A child crashed more often than its restart limit; it is no longer restarted."""

    def __init__(self, message: str, name: str, restarts: int, returncode: int | None) -> None:
        super().__init__(message)
        self.name = name
        self.restarts = restarts
        self.returncode = returncode


def _how(returncode: int) -> str:
    if returncode < 0:
        try:
            return f"was killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"was killed by signal {-returncode}"
    return f"exited with code {returncode}"


class _Child:
    """One supervised process across its restarts (``generation`` counts the launches)."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], token: str,
                 restart: RestartSpec, ready_timeout_s: float, marker: str | None = None,
                 cpus: tuple[int, ...] | None = None, optional: bool = False) -> None:
        self.name = name
        #: Nothing waits for it, and its failure never stops the stack (the console).
        self.optional = optional
        self.cpus = cpus
        self.argv = argv
        self.env = env
        self.token = token
        self.restart = restart
        self.ready_timeout_s = ready_timeout_s
        self.marker = marker
        self.proc: subprocess.Popen[bytes] | None = None
        self.reader: threading.Thread | None = None
        self.exited = threading.Event()
        self.marker_seen = threading.Event()
        self.tail: collections.deque[str] = collections.deque(maxlen=_TAIL_LINES)
        self.generation = 0
        self.restarts = 0
        self.started_at = 0.0
        #: The generation whose readiness was seen: only a ready process is judged by its
        #: heartbeat (starting, it may load meshes for seconds holding the GIL).
        self.ready_generation = 0
        self.restart_due: float | None = None
        self.gave_up = False
        #: When its token went while this generation ran (and which generation), if it did.
        self.silent_since: tuple[float, int] | None = None
        #: When the kernel was first seen holding this generation stopped, if it is.
        self.stopped_since: tuple[float, int] | None = None

    def running(self) -> bool:
        return self.proc is not None and not self.exited.is_set()

    def last_output(self) -> str:
        lines = list(self.tail)
        if not lines:
            return f"  ({self.name} printed nothing)"
        return "\n".join([f"  last output of {self.name}:", *(f"    [{self.name}] {line}"
                                                             for line in lines)])


class Supervisor:
    """Runs one profile's stack. ``start()`` brings it up or raises :class:`StackFailed`;
    ``watch()`` restarts crashes; ``stop()`` shuts down in order. As a context manager it
    starts on entry and stops on exit. Child output and the supervisor's own reports go to
    ``output`` (default ``sys.stdout``). With an external router (``router.external``) it
    starts, supervises and stops the services only."""

    def __init__(self, profile: ProfileSpec, *, output: TextIO | None = None,
                 variables: Mapping[str, str] | None = None,
                 delays: Mapping[str, float] | None = None) -> None:
        """``variables`` override the profile's; a placeholder left unset is a
        :class:`ProfileError`. ``delays``: one-way delays by service name, overriding the
        profile's ``delay_s``."""
        #: Every placeholder's value: the variables resolved, ``{python}``, ``{connect}``.
        self._values = placeholder_values(profile, variables, profile.router.endpoint)
        profile = for_task(profile, self._values)  # a service per agent of the task
        profile = with_delays(profile, delays or {})
        self.profile = profile
        self._out = output if output is not None else sys.stdout
        self._out_lock = threading.Lock()
        self._lock = threading.Lock()
        self._events: queue.Queue[tuple[_Child, int, int]] = queue.Queue()
        self._node: Node | None = None
        self._started = False
        self._stopping = False
        self._stopped = False
        self._made_access = False
        self._made_state = False
        #: Set from signal handlers: plain flags, because taking a lock there can deadlock.
        self._stop_requested = False
        self._reset_requested = False
        self._reset_count = 0
        self._resets: Tally | None = None
        #: The stack's credentials and the router's ACL: made at every start by a
        #: supervisor that runs the router; an external router's folder is copied here.
        self.access = AccessFolder(profile.router.access
                                   or default_folder(profile.router.endpoint))
        #: What the services keep for their restarts (the robot's world): one folder per
        #: stack, made empty at the start, removed at the stop.
        self.state_dir = default_folder(profile.router.endpoint, "state")
        self._identities = [keys.SUPERVISOR, keys.OPERATOR,
                            *(s.token for s in profile.services), *profile.router.identities]
        if profile.router.access is None and not profile.router.external and \
                keys.CONSOLE not in self._identities:
            # Passwords new at every start: the operator may start a console by hand on a
            # stack brought up without one (a kept folder admits its profile's only: other
            # hosts hold copies of it).
            self._identities.append(keys.CONSOLE)
        #: None with an external router: nothing of ours to start, restart or stop.
        self._router: _Child | None = None
        #: The router's addresses on tls/ endpoints: the certificate made for it names them.
        self._tls_hosts = [_host(e) for e in profile.router.listen if e.startswith("tls/")]
        if not profile.router.external:
            router_argv = [sys.executable, "-m", "eaog.services.transport.router",
                           "--users", str(self.access.users)]
            if profile.router.access_control:
                router_argv += ["--acl", str(self.access.acl)]
            if self._tls_hosts:
                router_argv += ["--tls-certificate", str(self.access.router_certificate),
                                "--tls-key", str(self.access.router_key)]
            for listen in profile.router.listen:
                router_argv += ["--listen", listen]
            args = [expand(arg, self._values) for arg in profile.router.args]
            self._router = _Child(ROUTER, router_argv + args,
                                  self._env(ROUTER, profile.router.env, None), ROUTER,
                                  profile.router.restart, profile.ready_timeout_s,
                                  _ROUTER_READY)
        #: A loopback delay proxy in front of the router for each service with a delay.
        self._proxies = {s.name: self._delay_proxy(s.delay_s)
                         for s in profile.services if s.delay_s > 0}
        self._services = [
            _Child(s.name, argv, self._env(s.name, s.env, s.token), s.token, s.restart,
                   s.ready_timeout_s or profile.ready_timeout_s, cpus=s.cpus,
                   optional=s.optional)
            for s, argv in zip(profile.services, self._commands(profile), strict=True)]
        self._waves = self._start_waves()
        self._by_token = {c.token: c for c in self._services}
        #: Whether the router's token is present: without the router every token is gone,
        #: and that says nothing about the services.
        self._router_present = True

    def _delay_proxy(self, delay_s: float) -> DelayProxy:
        """A proxy (not started) from a free loopback port to the router."""
        endpoint = self.profile.router.endpoint
        scheme, _, address = endpoint.partition("/")
        host, _, port = address.rpartition(":")
        if scheme != "tcp" or not port.isdigit():
            raise ProfileError(f"a delayed service needs the router on a tcp/HOST:PORT "
                               f"endpoint, not {endpoint}")
        try:
            return DelayProxy(("127.0.0.1", free_loopback_port()), (host, int(port)),
                              delay_s)
        except ValueError as exc:
            raise ProfileError(f"a delayed service: {exc}") from exc

    def _commands(self, profile: ProfileSpec) -> list[list[str]]:
        """Each service's argv; a delayed one connects to its proxy instead of the router."""
        commands = service_commands(profile, self._values)
        for index, service in enumerate(profile.services):
            proxy = self._proxies.get(service.name)
            if proxy is not None:
                values = {**self._values, "connect": f"tcp/127.0.0.1:{proxy.port}"}
                commands[index] = service_commands(
                    msgspec.structs.replace(profile, services=(service,)), values)[0]
        return commands

    # --- public ---------------------------------------------------------------------------

    def __enter__(self) -> Supervisor:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    @property
    def stop_requested(self) -> bool:
        return self._stop_requested

    def request_stop(self) -> None:
        """Make ``start()`` fail and ``watch()`` return soon. Safe in a signal handler."""
        self._stop_requested = True

    def pids(self) -> dict[str, int]:
        """The pid (also its process group id) of every running child: the router (unless
        external) and the services."""
        return {c.name: c.proc.pid for c in self._children()
                if c.proc is not None and c.running()}

    def launches(self) -> dict[str, int]:
        """How often each child was started (1 + its restarts), by name."""
        return {c.name: c.generation for c in self._children()}

    def start(self) -> None:
        """Router first (its ready line, then its token) or, when external, a session with
        it; then the services wave by wave; returns once every token is present. On any
        failure stops what runs and raises StackFailed."""
        with self._lock:
            if self._started:
                raise RuntimeError("a Supervisor starts once")
            self._started = True
        self._check_commands()
        try:
            self._prepare_access()
            self._prepare_state()
            if self._router is None:
                self._node = self._open_external_node()
            else:
                self._launch(self._router)
                self._await_router_line(self._router)
                self._node = self._open_node(self._router)
                self._await_tokens([self._router])
            for name, proxy in self._proxies.items():
                proxy.start()
                self.say(f"{name} reaches the router through a delay proxy: "
                         f"{proxy.delay_s:g} s each way (127.0.0.1:{proxy.port})")
            for wave in self._waves:
                for child in wave:
                    self._launch(child)
                self._await_required(wave)
        except BaseException:
            self.stop()
            raise
        assert self._node is not None
        self._node.watch_alive(self._on_token)
        if self._router is None:
            self.say(f"stack up: {len(self._services)} service(s) alive, external router at "
                     f"{self.profile.router.endpoint}")
        else:
            self.say(f"stack up: router and {len(self._services)} service(s) alive")

    def request_reset(self) -> None:
        """Ask for :meth:`reset` (safe from a signal handler: ``eaog reset`` sends SIGHUP);
        :meth:`watch` does it."""
        self._reset_requested = True

    def reset(self) -> None:
        """Every service but the recorder starts over from its task's start, for the next
        mission: stopped (the last wave first), its state files removed from the state
        folder, started again wave by wave; returns once every token is back. The counts
        of what each service sent (``sent.*``) and the recorder's state are kept: the
        recording and its accounting go on. Counted in ``resets`` in the state folder."""
        again = [[c for c in wave if c.token != _RECORDER] for wave in self._waves]
        self.say("reset: every service but the recorder starts over from the task's start")
        for wave in reversed(again):
            self._stop_children(list(reversed(wave)))
        for path in self.state_dir.iterdir():
            if not path.name.startswith(("sent.", _RECORDER, RESETS)):
                path.unlink()
        try:
            for wave in again:
                for child in wave:
                    child.restarts = 0
                    self._launch(child)
                self._await_required(wave)
        except StackFailed as exc:
            raise ServiceGaveUp(f"reset: {exc}", exc.failed[0] if exc.failed else "", 0,
                                None) from exc
        self._reset_count += 1
        if self._resets is not None:
            self._resets.write(self._reset_count)
        self.say("reset: done, every service is back")

    def watch(self, timeout_s: float | None = None,
              until: Callable[[], bool] | None = None) -> None:
        """Restart crashed children until ``request_stop()``, ``until()`` is true, or
        ``timeout_s`` passes. Raises ServiceGaveUp when a child exceeds its restart limit;
        calling ``watch()`` again keeps supervising the others."""
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while not (self._stop_requested or self._stopping or (until is not None and until())):
            now = time.monotonic()
            if end is not None and now >= end:
                return
            if self._reset_requested:
                self._reset_requested = False
                self.reset()
            self._restart_due_children(now)
            self._kill_hung_children(now)
            self._kill_stopped_children(now)
            self._kill_silent_children()
            try:
                child, generation, returncode = self._events.get(timeout=_SLICE_S)
            except queue.Empty:
                continue
            self._on_exit(child, generation, returncode)

    def stop(self) -> None:
        """Services wave by wave in reverse start order (a wave's services together), then
        the router; each SIGINT -> SIGTERM -> SIGKILL. Idempotent; returns once every child
        is reaped."""
        with self._lock:
            if self._stopped:
                return
            self._stopping = self._stopped = True
        node, self._node = self._node, None
        if node is not None:
            node.close()
        # Waves start together, so they stop together, the last wave first; the recorder
        # (its own wave) thus hears the others' last messages, and the router goes last.
        for wave in reversed(self._waves):
            self._stop_children(list(reversed(wave)))
        for name, proxy in self._proxies.items():
            try:
                proxy.close()
            except (RuntimeError, TimeoutError) as exc:
                self.say(f"{name}'s delay proxy: {exc}")
        if self._router is not None:
            self._stop_children([self._router])
        if self._made_access:  # the passwords were this run's only
            self.access.remove()
        if self._resets is not None:
            self._resets.close()
            self._resets = None
        if self._made_state:
            shutil.rmtree(self.state_dir, ignore_errors=True)

    def say(self, text: str) -> None:
        """One ``[supervisor]`` line on the output."""
        self._emit(SUPERVISOR, text)

    # --- starting -------------------------------------------------------------------------

    def _check_commands(self) -> None:
        """Every eaog service's arguments, checked before anything starts: a refused one
        is one clear reason (StackFailed), with nothing started and nothing created."""
        refused: dict[str, list[str]] = {}
        for child in self._services:
            found = program_of_command(child.argv)
            if found is None:
                continue  # not an eaog service: only its start can tell
            try:
                program(found[0]).check(found[1])
            except UsageError as exc:
                refused.setdefault(str(exc), []).append(child.name)
        if refused:
            names = [name for group in refused.values() for name in group]
            raise StackFailed("the stack cannot start: " + "; ".join(
                f"{', '.join(group)}: {why}" for why, group in refused.items()), names)

    def _children(self) -> list[_Child]:
        """In start order: the router (unless external), then the services."""
        return ([] if self._router is None else [self._router]) + self._services

    def _start_waves(self) -> list[list[_Child]]:
        """Services started together, wave after wave: a wave ends after a service that
        must be ready before the next ones (``ready_before_next``)."""
        waves: list[list[_Child]] = [[]]
        for spec, child in zip(self.profile.services, self._services, strict=True):
            waves[-1].append(child)
            if spec.ready_before_next:
                waves.append([])
        return [w for w in waves if w]

    def _env(self, name: str, extra: dict[str, str], identity: str | None) -> dict[str, str]:
        """A child's environment: ours, the profile's additions, where the router is and
        (a service) the file of its own credentials, never another's."""
        endpoint = self.profile.router.endpoint
        env = dict(os.environ)
        env.pop(CREDENTIALS_ENV, None)
        env.pop(TLS_ROOT_CA_ENV, None)
        env.update({key: expand(value, self._values) for key, value in extra.items()})
        # Unbuffered: a child's lines reach the prefixer as they are written.
        env.update(PYTHONUNBUFFERED="1", EAOG_CONNECT=endpoint, EAOG_SERVICE=name)
        env[heartbeat.HEARTBEAT_ENV] = str(self._heartbeat_file(name))
        if identity is not None:
            env[CREDENTIALS_ENV] = str(self.access.credentials(identity))
            env[STATE_DIR_ENV] = str(self.state_dir)
            if endpoint.startswith("tls/"):
                env[TLS_ROOT_CA_ENV] = str(self.access.ca)
        return env

    def client_config(self, identity: str = keys.OPERATOR, **settings: Any) -> TransportConfig:
        """A session config for ``identity`` on this stack (its credentials and, over TLS,
        the stack's CA): what the operator's tools and the supervisor itself connect with."""
        return joining(TransportConfig(connect=(self.profile.router.endpoint,), **settings),
                       self.access, identity)

    def credentials(self, identity: str = keys.OPERATOR) -> Path:
        """The file of an identity's credentials for this stack (the operator's tools use
        :data:`~eaog.protocol.keys.OPERATOR`'s)."""
        return self.access.credentials(identity)

    def _prepare_state(self) -> None:
        """An empty state folder: a new stack starts from its scene, never from what a
        stack killed earlier on this endpoint left."""
        shutil.rmtree(self.state_dir, ignore_errors=True)
        self.state_dir.mkdir(mode=0o700, parents=True)
        self._made_state = True
        # Where `eaog reset` finds whom to ask, and sees its reset done.
        (self.state_dir / SUPERVISOR_PID).write_text(f"{os.getpid()}\n", encoding="utf-8")
        self._resets = Tally(self.state_dir / RESETS)

    def _prepare_access(self) -> None:
        """New credentials and ACL for a stack whose router is ours; an external router's
        folder must hold ours already."""
        try:
            if self._router is not None and self.profile.router.access is None:
                AccessFolder.create(self.access.path, self._identities, self._tls_hosts)
                self._made_access = True
                self.say(f"credentials of {len(self._identities)} identities in "
                         f"{self.access.path} (operator: {self.credentials()})")
            elif self._router is not None:  # named in the profile: kept for other hosts
                _, made = AccessFolder.kept(self.access.path, self._identities,
                                            self._tls_hosts)
                self.say(f"{'made' if made else 'kept'} the access folder {self.access.path} "
                         f"(operator: {self.credentials()})")
            else:
                for identity in self._identities:
                    read_credentials(self.access.credentials(identity))
                if self.profile.router.endpoint.startswith("tls/") and not self.access.ca.is_file():
                    raise AccessError(f"no {self.access.ca}: the router host's access folder "
                                      "holds the stack's CA; copy the folder whole")
        except (OSError, AccessError) as exc:
            raise StackFailed(f"access folder {self.access.path}: {exc}", [ROUTER]) from exc

    def _launch(self, child: _Child) -> None:
        """Spawn one generation of ``child`` with a reader (prefixing) and a reaper thread."""
        exited, marker_seen = threading.Event(), threading.Event()
        # The last generation's beats are not this one's.
        self._heartbeat_file(child.name).unlink(missing_ok=True)
        try:
            proc = subprocess.Popen(child.argv, stdin=subprocess.DEVNULL,
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    env=child.env, process_group=0)
        except OSError as exc:
            raise StackFailed(f"cannot start {child.name} ({shlex.join(child.argv)}): {exc}",
                              [child.name]) from exc
        if child.cpus is not None:
            try:
                os.sched_setaffinity(proc.pid, child.cpus)
            except OSError as exc:  # e.g. a CPU this machine does not have
                proc.kill()
                proc.wait()
                raise StackFailed(f"cannot pin {child.name} to CPUs {list(child.cpus)}: {exc}",
                                  [child.name]) from exc
        child.generation += 1
        child.proc, child.exited, child.marker_seen = proc, exited, marker_seen
        child.started_at = time.monotonic()
        child.reader = threading.Thread(target=self._pump, args=(child, proc, marker_seen),
                                        name=f"supervisor:{child.name}:output", daemon=True)
        child.reader.start()
        threading.Thread(target=self._reap, args=(child, proc, child.generation, exited),
                         name=f"supervisor:{child.name}:reaper", daemon=True).start()
        self.say(f"started {child.name} (pid {proc.pid}): {shlex.join(child.argv)}")

    def _await_router_line(self, router: _Child) -> None:
        """The router's ready line, or its early exit (a taken port fails within a second)."""
        deadline = time.monotonic() + router.ready_timeout_s
        while not router.marker_seen.wait(_SLICE_S):
            self._check_interrupted()
            if router.exited.is_set():
                if router.reader is not None:
                    router.reader.join(_KILL_WAIT_S)  # its last words go in the message
                raise StackFailed(self._failure(router, f"router {self._exit_text(router)} "
                                                "before listening"), [ROUTER])
            if time.monotonic() >= deadline:
                raise StackFailed(self._failure(router, f"router not listening after "
                                                f"{router.ready_timeout_s:g} s"), [ROUTER])

    def _open_node(self, router: _Child) -> Node:
        cfg = self.client_config(keys.SUPERVISOR,
                                 connect_timeout_ms=int(router.ready_timeout_s * 1000))
        try:
            return Node(cfg, name=SUPERVISOR)
        except ConnectionError as exc:
            raise StackFailed(self._failure(router, str(exc)), [ROUTER]) from exc

    def _open_external_node(self) -> Node:
        """A session with the external router within ``ready_timeout_s``: attempts of at
        most ``_CONNECT_SLICE_S`` each, so a stop request ends the wait early."""
        endpoint = self.profile.router.endpoint
        timeout_s = self.profile.ready_timeout_s
        self.say(f"connecting to the external router at {endpoint}")
        deadline = time.monotonic() + timeout_s
        error: ConnectionError | None = None
        # Each attempt takes a slice (waiting out the rest of one that failed at once, e.g.
        # an unresolvable host), so the count bounds the loop as the deadline does.
        for _ in range(math.ceil(timeout_s / _CONNECT_SLICE_S) + 1):
            self._check_interrupted()
            attempt_start = time.monotonic()
            left_s = deadline - attempt_start
            if left_s <= 0:
                break
            cfg = self.client_config(
                keys.SUPERVISOR,
                connect_timeout_ms=max(int(min(left_s, _CONNECT_SLICE_S) * 1000), 1),
                # A listener that never answers the handshake must not outlast the deadline.
                open_timeout_ms=max(int(min(left_s, 30.0) * 1000), 1))
            try:
                node = Node(cfg, name=SUPERVISOR)
            except ConnectionError as exc:
                error = exc
                rest_s = min(attempt_start + _CONNECT_SLICE_S, deadline) - time.monotonic()
                if rest_s > 0:
                    time.sleep(rest_s)
                continue
            self.say(f"router ready (external, {endpoint})")
            return node
        raise StackFailed(f"cannot reach the external router at {endpoint} within "
                          f"{timeout_s:g} s (router.external: this supervisor does not "
                          f"start it; is it up and reachable?)\n  last error: {error}",
                          [ROUTER])

    def _await_tokens(self, children: Sequence[_Child]) -> None:
        """Every child's token, in slices so an exit or a stop request ends the wait early."""
        assert self._node is not None
        started = time.monotonic()
        pending = {c.token: c for c in children}
        while pending:
            self._check_interrupted()
            dead = [c for c in pending.values() if c.exited.is_set()]
            now = time.monotonic()
            late = [c for c in pending.values() if now >= started + c.ready_timeout_s]
            if dead or late:
                for c in dead:
                    if c.reader is not None:
                        c.reader.join(_KILL_WAIT_S)  # its last words belong in the message
                reasons = [(c, f"{c.name} {self._exit_text(c)} before declaring "
                            f"{self._token_key(c)}") for c in dead]
                reasons += [(c, f"{c.name} did not declare {self._token_key(c)} within "
                             f"{c.ready_timeout_s:g} s") for c in late if c not in dead]
                text = "\n".join(self._failure(c, why) for c, why in reasons)
                raise StackFailed(f"the stack did not come up:\n{text}",
                                  [c.name for c, _ in reasons])
            budget = min(started + c.ready_timeout_s for c in pending.values()) - now
            try:
                self._node.wait_for(list(pending), max(min(budget, 5 * _SLICE_S), 0.01))
                pending.clear()
            except ServicesMissing as exc:
                pending = {token: pending[token] for token in exc.missing}
        for child in children:
            child.ready_generation = child.generation
            self.say(f"{child.name} ready ({self._token_key(child)})")

    def _await_required(self, wave: Sequence[_Child]) -> None:
        """The wave's tokens; an optional child's readiness is only reported, when it comes
        (a console that cannot start must not keep the stack down)."""
        self._await_tokens([c for c in wave if not c.optional])
        for child in wave:
            if child.optional:
                threading.Thread(target=self._confirm_ready,
                                 args=(child, child.generation, False),
                                 name=f"supervisor:{child.name}:ready", daemon=True).start()

    def _check_interrupted(self) -> None:
        if self._stop_requested:
            raise StackFailed("start interrupted by a stop request", [], interrupted=True)

    # --- watching -------------------------------------------------------------------------

    def _on_exit(self, child: _Child, generation: int, returncode: int) -> None:
        if generation != child.generation or child.gave_up or self._stopping:
            return  # an old generation, or an exit we caused
        if time.monotonic() - child.started_at >= child.restart.reset_after_s:
            child.restarts = 0
        how = _how(returncode)
        limit = child.restart.max_restarts
        if child.restarts >= limit:
            child.gave_up = True
            if child.reader is not None:
                child.reader.join(_KILL_WAIT_S)
            message = (f"{child.name} {how} after {child.restarts} restart(s) (limit {limit}); "
                       f"giving up on it\n{child.last_output()}")
            self.say(message.splitlines()[0])
            if child.optional:  # nothing depends on it: the stack goes on without it
                self.say(f"{child.name} is optional: the stack goes on without it")
                return
            raise ServiceGaveUp(message, child.name, child.restarts, returncode)
        delay = child.restart.delay_s(child.restarts)
        child.restart_due = time.monotonic() + delay
        self.say(f"{child.name} {how}; restart {child.restarts + 1} of {limit} in {delay:g} s")

    def _on_token(self, token: str, present: bool) -> None:
        """A service's token came or went (on the bus thread: notes only)."""
        if token == ROUTER:
            self._router_present = present
            if not present:
                for service in self._services:
                    service.silent_since = None
            return
        child = self._by_token.get(token)
        if child is None:
            return
        if present or not self._router_present:
            child.silent_since = None
        elif child.running():
            child.silent_since = (time.monotonic(), child.generation)

    def _kill_hung_children(self, now: float) -> None:
        """SIGKILL a child whose process runs on without its token (its exit is then a
        crash like any other, and it is restarted): the stack must not wait on a process
        that no longer answers."""
        for child in self._services:
            silent = child.silent_since
            if silent is None or now - silent[0] < _HUNG_GRACE_S:
                continue
            child.silent_since = None
            if silent[1] != child.generation or not child.running() or not \
                    self._router_present:
                continue
            pid = child.proc.pid if child.proc is not None else "?"
            self.say(f"{child.name} (pid {pid}) runs without its token "
                     f"{self._token_key(child)} for {now - silent[0]:.1f} s (stopped or hung: "
                     "the router dropped its session when its lease ran out); killing it")
            self._signal(child, signal.SIGKILL)

    def _kill_stopped_children(self, now: float) -> None:
        """SIGKILL a child the kernel has held stopped for ``_STOPPED_GRACE_S`` (its exit is
        then a crash like any other, and it is restarted): found in about a second, where
        its missing keep-alives would take the router its whole lease."""
        for child in self._children():
            pid = child.proc.pid if child.proc is not None and child.running() else None
            if pid is None or _process_state(pid) != "T":
                child.stopped_since = None
                continue
            since = child.stopped_since
            if since is None or since[1] != child.generation:
                child.stopped_since = (now, child.generation)
                continue
            if now - since[0] < _STOPPED_GRACE_S:
                continue
            child.stopped_since = None
            self.say(f"{child.name} (pid {pid}) has been stopped (SIGSTOP) for "
                     f"{now - since[0]:.1f} s: frozen, not busy; killing it")
            self._signal(child, signal.SIGKILL)

    def _heartbeat_file(self, name: str) -> Path:
        return self.state_dir / f"{name}.heartbeat"

    def _kill_silent_children(self) -> None:
        """SIGKILL a ready child whose heartbeat has been still for ``heartbeat.SILENT_S``:
        it runs no Python, or a piece of its work is past its limit (it said which). A child
        that never beat (not an eaog process) is never judged."""
        now = time.time()
        for child in self._children():
            if child.proc is None or not child.running() or \
                    child.ready_generation != child.generation:
                continue
            still = heartbeat.still_for(self._heartbeat_file(child.name), now)
            if still is None or still < heartbeat.SILENT_S:
                continue
            self.say(f"{child.name} (pid {child.proc.pid}) has not beaten for {still:.1f} s: "
                     "hung, not busy; killing it")
            child.ready_generation = 0  # judged once: its exit is a crash like any other
            self._signal(child, signal.SIGKILL)

    def _restart_due_children(self, now: float) -> None:
        for child in self._children():
            if child.restart_due is None or now < child.restart_due:
                continue
            child.restart_due = None
            child.restarts += 1
            try:
                self._launch(child)
            except StackFailed as exc:
                child.gave_up = True
                if child.optional:
                    self.say(f"{exc}; {child.name} is optional: the stack goes on without it")
                    continue
                raise ServiceGaveUp(str(exc), child.name, child.restarts, None) from exc
            threading.Thread(target=self._confirm_ready, args=(child, child.generation),
                             name=f"supervisor:{child.name}:ready", daemon=True).start()

    def _confirm_ready(self, child: _Child, generation: int, again: bool = True) -> None:
        """After a restart: report the token, or kill a child that never declares it (its
        exit then counts as a crash). Assumes the old token is gone by now: with SIGKILL or a
        crash the router drops it as soon as the TCP connection closes."""
        node = self._node
        if node is None:
            return
        try:
            node.wait_for([child.token], child.ready_timeout_s)
            ready = True
        except ServicesMissing:
            ready = False
        except NodeClosed:
            return
        if generation != child.generation or self._stopping:
            return
        if ready:
            child.ready_generation = generation
            self.say(f"{child.name} ready{' again' if again else ''} "
                     f"({self._token_key(child)})")
        elif child.proc is not None:
            self.say(f"{child.name} did not declare {self._token_key(child)} within "
                     f"{child.ready_timeout_s:g} s of its {'restart' if again else 'start'}; "
                     "killing it")
            self._signal(child, signal.SIGKILL)

    # --- stopping -------------------------------------------------------------------------

    def _stop_children(self, children: Sequence[_Child]) -> None:
        """SIGINT -> SIGTERM -> SIGKILL to all of ``children`` at once, each stage with its
        timeout for all of them together."""
        for child in children:
            child.restart_due = None
        running = [c for c in children if c.proc is not None and c.running()]
        stages = ((signal.SIGINT, self.profile.sigint_timeout_s),
                  (signal.SIGTERM, self.profile.sigterm_timeout_s),
                  (signal.SIGKILL, _KILL_WAIT_S))
        for signum, timeout in stages:
            if not running:
                break
            for child in running:
                self._signal(child, signum)
            end = time.monotonic() + timeout
            for child in running:
                child.exited.wait(max(0.0, end - time.monotonic()))
            for child in running:
                if child.exited.is_set():
                    assert child.proc is not None
                    self.say(f"{child.name} stopped ({_how(child.proc.returncode)})")
                else:
                    assert child.proc is not None
                    self.say(f"{child.name} (pid {child.proc.pid}) still running {timeout:g} s "
                             f"after {signum.name}")
            running = [c for c in running if not c.exited.is_set()]
        for child in children:
            if child.reader is not None:
                child.reader.join(_KILL_WAIT_S)

    @staticmethod
    def _signal(child: _Child, signum: signal.Signals) -> None:
        """Signal the child's whole process group (what a terminal would reach)."""
        if child.proc is None or child.exited.is_set():
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(child.proc.pid, signum)

    # --- threads and output ---------------------------------------------------------------

    def _pump(self, child: _Child, proc: subprocess.Popen[bytes],
              marker_seen: threading.Event) -> None:
        assert proc.stdout is not None
        with proc.stdout as stream:
            for raw in stream:
                line = raw.decode("utf-8", "replace").rstrip("\r\n")
                child.tail.append(line)
                if child.marker is not None and line.startswith(child.marker):
                    marker_seen.set()
                self._emit(child.name, line)

    def _reap(self, child: _Child, proc: subprocess.Popen[bytes], generation: int,
              exited: threading.Event) -> None:
        returncode = proc.wait()
        exited.set()
        self._events.put((child, generation, returncode))

    def _emit(self, name: str, line: str) -> None:
        with self._out_lock, contextlib.suppress(ValueError, OSError):  # output closed
            self._out.write(f"[{name}] {line}\n")
            self._out.flush()

    # --- messages -------------------------------------------------------------------------

    @staticmethod
    def _token_key(child: _Child) -> str:
        return keys.ALIVE.key(service=child.token)

    @staticmethod
    def _exit_text(child: _Child) -> str:
        code = child.proc.returncode if child.proc is not None else None
        return "exited" if code is None else _how(code)

    @staticmethod
    def _failure(child: _Child, why: str) -> str:
        return f"{why}\n{child.last_output()}"


def _process_state(pid: int) -> str | None:
    """The kernel's one-letter state of ``pid`` (``R`` running, ``S`` sleeping, ``T``
    stopped...), None when it is gone or this is not Linux."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as stat:
            text = stat.read()
    except OSError:
        return None
    rest = text[text.rfind(")") + 1:].split()  # the name, in parentheses, may hold spaces
    return rest[0] if rest else None
