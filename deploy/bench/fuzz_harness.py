"""The shipped stack as the fuzz benches run it, and what both measure of it.

``eaog bench fuzz`` (hostile payloads, ``fuzz``) and ``eaog bench fuzz --semantic``
(well-formed extremes, ``fuzz_semantic``) fuzz the same stack the same way: every concrete
request key (:func:`endpoints`) from a session of one of its callers (:func:`caller_of`,
:meth:`FuzzedStack.session`), the stack's output kept to count tracebacks, each service's
memory and restarts taken around the fuzz (:class:`ServiceWatch`). That harness is here, so
each bench keeps only what it sends and how it judges the replies.
"""

from __future__ import annotations

import contextlib
import io
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, TextIO, cast

import msgspec

from eaog.protocol import keys
from eaog.protocol.keys import Rpc
from eaog.services.transport.access import template_fields

#: The counters of a service's stats reply that its row in a bench's services table keeps.
COUNTED: Final = ("sent", "received", "decode_errors", "rejected_requests",
                   "unanswerable_requests", "backlog_drops", "handler_errors")



def endpoints(tokens: Sequence[str]) -> list[tuple[Rpc[Any, Any], dict[str, str]]]:
    """Every concrete request key of a stack whose services are ``tokens``: each key whose
    owner is one of them (each planner's, device's, robot's, each service's stats key), an
    execute key per agent of each robot that has a planner (the driver's and the world's),
    and the world's other keys per robot that has a driver."""
    planners = [f for t in tokens if (f := template_fields(t, keys.PLAN.owner)) is not None]
    robots = [f["robot"] for t in tokens
              if (f := template_fields(t, keys.EXECUTE.owner)) is not None]
    found: list[tuple[Rpc[Any, Any], dict[str, str]]] = []
    for rpc in keys.RPCS:
        for token in tokens:
            fields = template_fields(token, rpc.owner)
            if fields is None:
                continue
            if "agent" in rpc.fields and "agent" not in fields:  # execute: per moving agent
                found += [(rpc, p) for p in planners
                          if fields.get("robot", p["robot"]) == p["robot"]]
            elif "robot" in rpc.fields and "robot" not in fields:  # the world's, per robot
                found += [(rpc, {"robot": robot}) for robot in robots]
            else:
                found.append((rpc, fields))
    return found


def caller_of(rpc: Rpc[Any, Any], tokens: Sequence[str]) -> str:
    """The identity a fuzzer borrows for ``rpc``: a service of the stack that calls it (the
    operator when no service does)."""
    for caller in rpc.callers:
        for token in tokens:
            if template_fields(token, caller) is not None:
                return token
    return keys.OPERATOR



def rss_mb(pid: int) -> float | None:
    """Resident memory of a process (Linux ``/proc``), None once it is gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None



class _Output(io.TextIOBase):
    """The stack's output, kept to count its lines and tracebacks per phase."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.lines: list[str] = []
        self._partial = ""

    def write(self, text: str) -> int:
        with self._lock:
            parts = (self._partial + text).split("\n")
            self._partial = parts.pop()
            self.lines.extend(parts)
        return len(text)

    def since(self, start: int) -> list[str]:
        with self._lock:
            return self.lines[start:]


@dataclass
class FuzzedStack:
    """The shipped stack brought up for a fuzz bench: its supervisor, router, output (kept
    to count tracebacks), task and recording."""

    supervisor: Any
    endpoint: str
    output: _Output
    task: Any
    record: Path
    stem: str
    #: A session per identity the bench borrows, opened on first use.
    sessions: dict[str, Any] = field(default_factory=dict)

    def tokens(self) -> list[str]:
        return [s.token for s in self.supervisor.profile.services]

    def session(self, caller: str) -> Any:
        """A session with ``caller``'s credentials (what that caller, broken or
        compromised, could send)."""
        from eaog.services.transport import Node, TransportConfig

        if caller not in self.sessions:
            self.sessions[caller] = Node(TransportConfig(
                connect=(self.endpoint,), credentials=str(self.supervisor.credentials(caller))),
                name=f"{self.stem}-{caller}")
        return self.sessions[caller]

    def close_sessions(self) -> int:
        """Close the sessions; the messages they sent (the account counts them apart)."""
        sent = sum(sum(n.counters().sent.values()) for n in self.sessions.values())
        for node in self.sessions.values():
            node.close()
        self.sessions.clear()
        return sent


@contextlib.contextmanager
def fuzzed_stack(out: Path, stem: str, seed: int, task: str,
                 params: dict[str, int] | None) -> Iterator[FuzzedStack]:
    """The shipped stack for ``task`` (a graph of graphs/ with ``params``) on a free
    loopback port, recording to ``out/STEM-TIME.mcap``, watched (a crashed service is
    restarted and counted) until the block ends; then stopped."""
    from eaog.deploy.profile import DEFAULT_PROFILE, free_loopback_port, load_profile
    from eaog.deploy.supervisor import Supervisor
    from eaog.graphs.task import format_params, load_task

    base = load_profile(DEFAULT_PROFILE)
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    spec = msgspec.structs.replace(base, router=msgspec.structs.replace(base.router,
                                                                         listen=(endpoint,)))
    out.mkdir(parents=True, exist_ok=True)
    record = out / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
    output = _Output()
    loaded = load_task(task, params or {})
    variables = {"task": task, "params": format_params(loaded.params), "seed": str(seed),
                 "record": str(record)}
    if "disks" in loaded.params:
        variables["disks"] = str(loaded.params["disks"])
    supervisor = Supervisor(spec, output=cast(TextIO, output), variables=variables)
    supervisor.start()
    done = threading.Event()
    watcher = threading.Thread(target=lambda: supervisor.watch(until=done.is_set),
                               name=f"{stem}:watch", daemon=True)
    watcher.start()
    try:
        stack = FuzzedStack(supervisor, endpoint, output, loaded, record, stem)
        try:
            yield stack
        finally:
            stack.close_sessions()
    finally:
        done.set()
        watcher.join(10.0)
        supervisor.stop()



@dataclass
class ServiceWatch:
    """Each service's process, launches and memory, taken before the fuzz and after it:
    what a bench's restarts and memory growth are counted from."""

    pids: dict[str, int]
    launches: dict[str, int]
    before: dict[str, float | None]
    after: dict[str, float | None] = field(default_factory=dict)

    @classmethod
    def start(cls, supervisor: Any) -> ServiceWatch:
        """The services' pids, launches and memory now, before the fuzz."""
        pids = supervisor.pids()
        launches = supervisor.launches()
        return cls(pids, launches, {name: rss_mb(pid) for name, pid in pids.items()})

    def measure_after(self) -> None:
        """The services' memory after the fuzz, once the last replies' buffers went (1 s)."""
        time.sleep(1.0)
        self.after = {name: rss_mb(pid) for name, pid in self.pids.items()}

    def restarts(self, supervisor: Any) -> dict[str, int]:
        """The launches of each service since the watch started (a crash is one)."""
        return {name: supervisor.launches().get(name, 0) - n for name, n in self.launches.items()}

    def services(self, restarts: dict[str, int], stats: dict[str, dict[str, Any]]
                 ) -> list[dict[str, Any]]:
        """A row per service: its pid, restarts, memory before, after and grown, and the
        ``COUNTED`` counters of its stats reply."""
        rows = []
        for name, pid in self.pids.items():
            was, now = self.before[name], self.after[name]
            rows.append({"service": name, "pid": pid, "restarts": restarts.get(name, 0),
                         "rss_before_mb": was, "rss_after_mb": now,
                         "rss_growth_mb": None if was is None or now is None else now - was,
                         **{k: v for k, v in stats.get(name, {}).items() if k in COUNTED}})
        return rows
