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

This module orchestrates (start, watch, reset, stop); its parts are in
:mod:`eaog.deploy.supervision`: a child across its restarts (``child``), the waits for
readiness (``readiness``), the access and state folders (``access``).
"""

from __future__ import annotations

import contextlib
import queue
import shlex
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
    expand,
    for_task,
    free_loopback_port,
    placeholder_values,
    service_commands,
    with_delays,
)
from eaog.deploy.supervision import readiness
from eaog.deploy.supervision.access import RESETS, StackAccess
from eaog.deploy.supervision.child import Exits, SupervisedChild, stop_children
from eaog.deploy.supervision.errors import ServiceGaveUp, StackFailed
from eaog.protocol import keys
from eaog.services.program import UsageError, program, program_of_command
from eaog.services.transport import Node, TransportConfig

__all__ = ["ServiceGaveUp", "StackFailed", "Supervisor"]

#: The recorder's token: a reset leaves it running (the recording goes on).
_RECORDER: Final = "recorder"
#: The line ``eaog.services.transport.router`` prints once it listens.
_ROUTER_READY: Final = "eaog router ready"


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
        self._events: Exits = queue.Queue()
        self._node: Node | None = None
        self._started = False
        self._stopping = False
        self._stopped = False
        #: Set from signal handlers: plain flags, because taking a lock there can deadlock.
        self._stop_requested = False
        self._reset_requested = False
        #: The access and state folders, and what the children get from them.
        self._stack_access = StackAccess(profile, self._values)
        #: The stack's credentials and the router's ACL: made at every start by a
        #: supervisor that runs the router; an external router's folder is copied here.
        self.access = self._stack_access.folder
        #: What the services keep for their restarts (the world, the KB, ...): one folder per
        #: stack, made empty at the start, removed at the stop.
        self.state_dir = self._stack_access.state_dir
        #: None with an external router: nothing of ours to start, restart or stop.
        self._router = None if profile.router.external else self._router_child()
        #: A loopback delay proxy in front of the router for each service with a delay.
        self._proxies = {s.name: self._delay_proxy(s.delay_s)
                         for s in profile.services if s.delay_s > 0}
        self._services = [
            SupervisedChild(s.name, argv, self._stack_access.env(s.name, s.env, s.token),
                            s.token, s.restart, s.ready_timeout_s or profile.ready_timeout_s,
                            self._stack_access.heartbeat_file(s.name), cpus=s.cpus,
                            optional=s.optional)
            for s, argv in zip(profile.services, self._commands(profile), strict=True)]
        self._waves = self._start_waves()
        self._by_token = {c.token: c for c in self._services}
        #: Whether the router's token is present: without the router every token is gone,
        #: and that says nothing about the services.
        self._router_present = True

    def _router_child(self) -> SupervisedChild:
        """The router, with the users, ACL and (on tls/ endpoints) certificate of the
        access folder."""
        router = self.profile.router
        argv = [sys.executable, "-m", "eaog.services.transport.router",
                "--users", str(self.access.users)]
        if router.access_control:
            argv += ["--acl", str(self.access.acl)]
        if self._stack_access.tls_hosts:
            argv += ["--tls-certificate", str(self.access.router_certificate),
                     "--tls-key", str(self.access.router_key)]
        for listen in router.listen:
            argv += ["--listen", listen]
        args = [expand(arg, self._values) for arg in router.args]
        return SupervisedChild(ROUTER, argv + args,
                               self._stack_access.env(ROUTER, router.env, None), ROUTER,
                               router.restart, self.profile.ready_timeout_s,
                               self._stack_access.heartbeat_file(ROUTER), _ROUTER_READY)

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
            self._stack_access.prepare_access(self.say)
            self._stack_access.prepare_state()
            self._connect()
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
        self._stack_access.clear_state(keep=("sent.", _RECORDER, RESETS))
        try:
            for wave in again:
                for child in wave:
                    child.restarts = 0
                    self._launch(child)
                self._await_required(wave)
        except StackFailed as exc:
            raise ServiceGaveUp(f"reset: {exc}", exc.failed[0] if exc.failed else "", 0,
                                None) from exc
        self._stack_access.count_reset()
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
            self._kill_unanswering(now)
            try:
                child, generation, returncode = self._events.get(timeout=readiness.SLICE_S)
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
        self._stack_access.remove()

    def say(self, text: str) -> None:
        """One ``[supervisor]`` line on the output."""
        self._emit(SUPERVISOR, text)

    def client_config(self, identity: str = keys.OPERATOR, **settings: Any) -> TransportConfig:
        """A session config for ``identity`` on this stack (its credentials and, over TLS,
        the stack's CA): what the operator's tools and the supervisor itself connect with."""
        return self._stack_access.client_config(identity, **settings)

    def credentials(self, identity: str = keys.OPERATOR) -> Path:
        """The file of an identity's credentials for this stack (the operator's tools use
        :data:`~eaog.protocol.keys.OPERATOR`'s)."""
        return self._stack_access.credentials(identity)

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

    def _children(self) -> list[SupervisedChild]:
        """In start order: the router (unless external), then the services."""
        return ([] if self._router is None else [self._router]) + self._services

    def _start_waves(self) -> list[list[SupervisedChild]]:
        """Services started together, wave after wave: a wave ends after a service that
        must be ready before the next ones (``ready_before_next``)."""
        waves: list[list[SupervisedChild]] = [[]]
        for spec, child in zip(self.profile.services, self._services, strict=True):
            waves[-1].append(child)
            if spec.ready_before_next:
                waves.append([])
        return [w for w in waves if w]

    def _connect(self) -> None:
        """The supervisor's session: with the router it starts once the router listens
        (then the router's token), or with the external router."""
        if self._router is None:
            self._node = readiness.open_external_node(
                self._stack_access, self.profile.ready_timeout_s, self._check_interrupted,
                self.say)
            return
        self._launch(self._router)
        readiness.await_router_line(self._router, self._check_interrupted)
        self._node = readiness.open_node(self._stack_access, self._router)
        self._await_tokens([self._router])

    def _launch(self, child: SupervisedChild) -> None:
        """Spawn one generation of ``child`` with a reader (prefixing) and a reaper thread."""
        pid = child.launch(self._emit, self._events)
        self.say(f"started {child.name} (pid {pid}): {shlex.join(child.argv)}")

    def _await_tokens(self, children: Sequence[SupervisedChild]) -> None:
        """Every child's token, in slices so an exit or a stop request ends the wait early."""
        assert self._node is not None
        readiness.await_tokens(self._node, children, self._check_interrupted, self.say)

    def _await_required(self, wave: Sequence[SupervisedChild]) -> None:
        """The wave's tokens; an optional child's readiness is only reported, when it comes
        (a console that cannot start must not keep the stack down)."""
        self._await_tokens([c for c in wave if not c.optional])
        for child in wave:
            if child.optional:
                self._confirm_later(child, again=False)

    def _check_interrupted(self) -> None:
        if self._stop_requested:
            raise StackFailed("start interrupted by a stop request", [], interrupted=True)

    # --- watching -------------------------------------------------------------------------

    def _on_exit(self, child: SupervisedChild, generation: int, returncode: int) -> None:
        if self._stopping:
            return  # an exit we caused
        child.on_exit(generation, returncode, self.say)

    def _on_token(self, token: str, present: bool) -> None:
        """A service's token came or went (on the bus thread: notes only)."""
        if token == ROUTER:
            self._router_present = present
            if not present:
                for service in self._services:
                    service.silent_since = None
            return
        child = self._by_token.get(token)
        if child is not None:
            child.note_token(present, self._router_present)

    def _kill_unanswering(self, now: float) -> None:
        """SIGKILL every child that no longer answers (its exit is then a crash like any
        other, and it is restarted): a service that runs on without its token, a child the
        kernel holds stopped, a ready child whose heartbeat is still."""
        for service in self._services:
            service.kill_if_hung(now, self._router_present, self.say)
        for child in self._children():
            child.kill_if_stopped(now, self.say)
        wall = time.time()
        for child in self._children():
            child.kill_if_silent(wall, self.say)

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
            self._confirm_later(child)

    def _confirm_later(self, child: SupervisedChild, again: bool = True) -> None:
        """:meth:`_confirm_ready` of the generation just launched, on a thread of its own."""
        threading.Thread(target=self._confirm_ready, args=(child, child.generation, again),
                         name=f"supervisor:{child.name}:ready", daemon=True).start()

    def _confirm_ready(self, child: SupervisedChild, generation: int, again: bool) -> None:
        """After a (re)start: report the token, or kill a child that never declares it."""
        node = self._node
        if node is None:
            return
        readiness.confirm_ready(node, child, generation, again, lambda: self._stopping,
                                self.say)

    # --- stopping and output --------------------------------------------------------------

    def _stop_children(self, children: Sequence[SupervisedChild]) -> None:
        """SIGINT -> SIGTERM -> SIGKILL to all of ``children`` at once, each stage with its
        timeout for all of them together."""
        stop_children(children, self.profile.sigint_timeout_s, self.profile.sigterm_timeout_s,
                      self.say)

    def _emit(self, name: str, line: str) -> None:
        with self._out_lock, contextlib.suppress(ValueError, OSError):  # output closed
            self._out.write(f"[{name}] {line}\n")
            self._out.flush()
