"""The stack in one process: the profile's services as threads over an in-process network.

``eaog run --in-process`` does not wire the parts by hand: it reads the same profile the
supervisor starts (``deploy/profiles/local.toml``), takes each service's command line, and
runs that service's :class:`~eaog.services.program.Program` in a thread of this process,
connected to an in-process network (``inproc/NAME``) instead of the router. The nodes, keys,
messages, request ids, retries and readiness tokens are the stack's own; only the bus under
``Node`` differs (ROS 2's component composition, in spirit). Start order and readiness
follow the profile: a service marked ``ready_before_next`` (the recorder) is alive before
the next one starts.
"""

from __future__ import annotations

import os
import threading
import uuid
from collections.abc import Mapping, Sequence
from typing import Final

from eaog.deploy.profile import (
    ProfileError,
    ProfileSpec,
    for_task,
    placeholder_values,
    service_commands,
)
from eaog.deploy.supervisor import StackFailed
from eaog.services.persist import STATE_DIR_ENV
from eaog.services.program import Body, program, program_of_command
from eaog.services.transport import INPROC, Node, ServicesMissing, TransportConfig

#: How long stopping waits for each service thread.
_JOIN_S: Final = 15.0


def program_argv(command: Sequence[str]) -> tuple[str, list[str]]:
    """The service program and its arguments in a profile command (ProfileError if it is
    not an eaog service's: only those run in process)."""
    found = program_of_command(command)
    if found is None:
        raise ProfileError(f"cannot run {' '.join(command)!r} in process: not an eaog service "
                           f"command (-m eaog.deploy.cli service NAME …)")
    return found


class Composition:
    """The services of ``profile`` (minus ``leave_out``), each in its own thread of this
    process. ``extra_args`` appends arguments to a service's command (``{"robot":
    ["--gui"]}``). ``endpoint`` is what a client node connects to."""

    def __init__(self, profile: ProfileSpec, variables: Mapping[str, str] | None = None, *,
                 leave_out: Sequence[str] = (),
                 extra_args: Mapping[str, Sequence[str]] | None = None) -> None:
        self.endpoint = f"{INPROC}{uuid.uuid4().hex[:12]}"
        # One process keeps nothing for a restart (there is none): a $EAOG_STATE_DIR in the
        # environment would have its services resume from, and write to, a stack's folder.
        self._state_dir = os.environ.pop(STATE_DIR_ENV, None)
        try:
            self._prepare(profile, variables, leave_out, extra_args)
        except BaseException:
            self._restore_state_dir()
            raise

    def _prepare(self, profile: ProfileSpec, variables: Mapping[str, str] | None,
                 leave_out: Sequence[str], extra_args: Mapping[str, Sequence[str]] | None
                 ) -> None:
        values = placeholder_values(profile, variables, self.endpoint)
        profile = for_task(profile, values)  # a service per agent of the task
        self._transport = TransportConfig(connect=(self.endpoint,))
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._errors: dict[str, BaseException] = {}
        self._lock = threading.Lock()
        #: Per wave: each service's name, token, body, and how long it may take to be ready.
        self._waves: list[list[tuple[str, str, Body, float]]] = [[]]
        for spec, argv in zip(profile.services, service_commands(profile, values),
                              strict=True):
            if spec.name in leave_out:
                continue
            name, args = program_argv(argv)
            args += list((extra_args or {}).get(spec.name, ()))
            try:
                _, body = program(name).prepare(args, self._transport, announce=False)
            except SystemExit as exc:  # argparse has said why on stderr
                raise ProfileError(f"{spec.name}: bad arguments {' '.join(args)}") from exc
            ready_s = spec.ready_timeout_s or profile.ready_timeout_s
            self._waves[-1].append((spec.name, spec.token, body, ready_s))
            if spec.ready_before_next:
                self._waves.append([])
        self.tokens = tuple(token for wave in self._waves for _, token, _, _ in wave)
        #: Services nothing waits for (the console): started, never awaited.
        self.optional = tuple(s.token for s in profile.services
                              if s.optional and s.name not in leave_out)

    def __enter__(self) -> Composition:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        """Start wave after wave; return once every service is alive, or stop them all and
        raise StackFailed naming those that did not come up (with the error that ended a
        service's thread, if one did)."""
        try:
            with Node(self._transport, name="composition") as watcher:
                for wave in self._waves:
                    for name, _, body, _ in wave:
                        thread = threading.Thread(target=self._serve, args=(name, body),
                                                  name=f"service:{name}", daemon=True)
                        thread.start()
                        self._threads.append(thread)
                    try:
                        watcher.wait_for([token for _, token, _, _ in wave
                                          if token not in self.optional],
                                         max(ready_s for *_, ready_s in wave))
                    except ServicesMissing as exc:
                        why = "; ".join(f"{n}: {e}" for n, e in self._errors.items())
                        raise StackFailed(f"in-process stack did not come up: {exc}"
                                          + (f" ({why})" if why else ""), exc.missing) from exc
        except BaseException:
            self.stop()
            raise

    def _serve(self, name: str, body: Body) -> None:
        try:
            body(self._stop)
        except BaseException as exc:  # reported by start() or stop(); the thread ends
            with self._lock:
                self._errors[name] = exc

    def stop(self) -> None:
        """Stop every service (they close their nodes) and wait for their threads."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=_JOIN_S)
        self._restore_state_dir()

    def _restore_state_dir(self) -> None:
        if self._state_dir is not None:
            os.environ[STATE_DIR_ENV] = self._state_dir
            self._state_dir = None

    def errors(self) -> dict[str, BaseException]:
        """Services whose thread ended with an error, and the error."""
        with self._lock:
            return dict(self._errors)
