"""What the run's client hears and counts beside the mission itself.

While the mission runs: the messages the report's metrics are built from, and the ground
truth asked for each detection frame (on threads of its own), and the Task Planner's
progress printed as it comes. After it: the stack's account, every process's count of what
it sent against what the recorder holds. Apart from ``mission`` because none of it steers
the mission: it watches and counts.
"""

from __future__ import annotations

import itertools
import os
import threading
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Final, TextIO

import msgspec

from eaog.deploy.metrics import MissionMetrics
from eaog.deploy.mission_stack import PROBE_S
from eaog.deploy.report import MessageAccount, ServiceProcess, progress_line
from eaog.protocol import keys
from eaog.protocol.keys import OPERATOR, CallPolicy
from eaog.protocol.messages import (
    Detections,
    ExecuteRequest,
    PlannerStatus,
    PlanResult,
    StatsRequest,
    TruthRequest,
)
from eaog.services.persist import read_tally
from eaog.services.transport import (
    INPROC,
    DeadlineExceeded,
    Node,
    NodeClosed,
    ServicesMissing,
    TransportConfig,
)
from eaog.services.transport.access import default_folder

#: The recorder's liveliness name; it is accounted apart from the other services.
RECORDER: Final = "recorder"
#: How long the recorder may take to receive the mission's last messages.
FENCE_WAIT_S: Final = 10.0


def keep_operator_count(node: Node, config: TransportConfig) -> Callable[[], int]:
    """On a stack of this host, keep this operator tool's count of sends in the stack's
    state folder (``sent.operator.PID``), and return how to read what the other operator
    tools sent (earlier runs, ``eaog approve``): a stack that takes missions one after
    another, and operators' verdicts, still accounts for every message it recorded."""
    endpoints = config.connect_endpoints
    if not endpoints or endpoints[0].startswith(INPROC):
        return lambda: 0
    folder = default_folder(endpoints[0], "state")
    if not folder.is_dir():
        return lambda: 0
    own = folder / f"sent.{OPERATOR}.{os.getpid()}"
    node.keep_sent(own)
    return lambda: sum(read_tally(path) for path in folder.glob(f"sent.{OPERATOR}.*")
                       if path != own)


class TruthCalls:
    """Asks the simulator where objects really were at each detection frame, on threads of
    its own: on the subscriber's thread the frames would queue behind each other's round
    trips (on a 1 s link, 2 s each), and the account would be taken while they still
    wait. Knows when all asked have been answered."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._pending = 0
        self._closed = False
        self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="eaog-run:truth")

    def ask(self, call: Callable[[], None]) -> None:
        with self._cond:
            if self._closed:  # a frame heard after the account was taken stays unmatched
                return
            self._pending += 1
            self._pool.submit(self._run, call)

    def _run(self, call: Callable[[], None]) -> None:
        try:
            call()
        except (DeadlineExceeded, NodeClosed):
            pass  # the frame stays unmatched and is counted as such
        finally:
            with self._cond:
                self._pending -= 1
                self._cond.notify_all()

    def drain(self, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self._pending == 0, timeout=timeout_s)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._pool.shutdown(wait=False, cancel_futures=True)


def listen(node: Node, metrics: MissionMetrics, progress: TextIO | None,
           ids: str, robot: str, movers: Sequence[tuple[str, str]]) -> TruthCalls:
    """Subscribe ``metrics`` to what the report is built from (the plans and executions of
    ``movers``, each a robot's id and its agent; ``robot``'s frames' truth), and print the
    Task Planner's progress to ``progress``; the truth calls are for the caller to drain
    before it takes the account. Of several robots, each agent is reported as
    ``ROBOT:AGENT``."""
    truth = TruthCalls()
    frames = itertools.count(1)

    def on_frame(detections: Detections) -> None:
        metrics.add(detections)
        request = TruthRequest(f"{ids}/frame{next(frames)}", detections.stamp)
        truth.ask(lambda: metrics.add(node.call(keys.TRUTH, request, robot=robot)))

    node.subscribe(keys.KB_DETECT.requests, on_frame)
    node.subscribe(keys.KB_DETECT.replies, metrics.add)
    node.subscribe(keys.PERCEIVE.requests, metrics.add)  # for the mission's time split
    node.subscribe(keys.PERCEIVE.replies, metrics.add)
    node.subscribe(keys.ACTION.requests, metrics.add)
    node.subscribe(keys.ACTION.replies, metrics.add)
    several = len({r for r, _ in movers}) > 1
    for rid, agent in movers:
        label = _labeller(metrics, f"{rid}:{agent}") if several else metrics.add
        node.subscribe(keys.PLAN.replies, label, robot=rid, agent=agent)
        node.subscribe(keys.EXECUTE.requests, label, robot=rid, agent=agent)
        node.subscribe(keys.EXECUTE.replies, metrics.add, robot=rid, agent=agent)
    if progress is not None:
        node.subscribe(keys.PLANNER_STATUS, _status_printer(progress))
    return truth


def _labeller(metrics: MissionMetrics, label: str) -> Callable[[PlanResult | ExecuteRequest],
                                                                 None]:
    """Add a plan or an execution to ``metrics`` as ``label``'s (one robot's agent among
    several robots' agents of the same name)."""
    def add(message: PlanResult | ExecuteRequest) -> None:
        metrics.add(msgspec.structs.replace(message, agent=label))
    return add


def _status_printer(stream: TextIO) -> Callable[[PlannerStatus], None]:
    def say(status: PlannerStatus) -> None:
        print(progress_line(status.graph_index, status.hyperarc or "", status.outcome,
                            status.reason, status.detail, status.motion_planning_s,
                            status.attempts), file=stream, flush=True)
    return say


def message_account(node: Node, names: Sequence[str], ids: str, foreign: int = 0,
                    other_tools: int = 0, optional: Sequence[str] = ()
                    ) -> tuple[MessageAccount | None, list[ServiceProcess], str | None]:
    """Every service's count of what it sent (its reply included; across its restarts), what
    the other operator tools on the stack sent (``other_tools``: earlier runs, ``eaog
    approve``), then the recorder's count once it
    holds at least that many besides its own replies: ``sent == recorded`` unless a message
    was lost, or the recorder started after the others (a stack not brought up by this
    run), or earlier runs were on another host. No account without a recorder (an
    in-process run that records nothing)."""
    by_service: dict[str, int] = {}
    by_key: Counter[str] = Counter()
    services: list[ServiceProcess] = []
    for name in names:
        if name == RECORDER or (name in optional and not _alive(node, name)):
            continue
        try:
            stats = node.call(keys.STATS, StatsRequest(f"{ids}/stats-{name}"), service=name)
        except DeadlineExceeded:
            continue  # gone: not in the list, its messages not in ``sent``
        by_service[name] = stats.sent
        by_key.update(stats.sent_by_key)
        services.append(ServiceProcess(name, stats.pid, stats.sent))
    if RECORDER not in names:
        return None, services, None
    by_service["eaog-run"] = sum(node.counters().sent.values()) + 1  # + the fence request
    by_key.update(node.counters().sent)
    by_key[keys.STATS.requests.key(service="recorder")] += 1
    if other_tools:
        by_service["other operator tools"] = other_tools
    fence = StatsRequest(f"{ids}/stats-recorder",
                         expect_recorded=sum(by_service.values()) + foreign,
                         wait_s=FENCE_WAIT_S)
    try:
        recorder = node.call(keys.STATS, fence, service="recorder",
                             policy=CallPolicy(deadline_s=2 * FENCE_WAIT_S, retries=0))
    except DeadlineExceeded:
        return MessageAccount(sent=sum(by_service.values()), recorded=0,
                              by_service=by_service), services, None
    by_service["recorder"] = recorder.sent
    by_key.update(recorder.sent_by_key)
    services.insert(0, ServiceProcess("recorder", recorder.pid, recorder.sent))
    account = MessageAccount(sent=sum(by_service.values()), recorded=recorder.recorded or 0,
                             by_service=by_service)
    if account.sent != account.recorded:
        recorded = recorder.recorded_by_key
        account.differing = {key: [by_key[key], recorded.get(key, 0)]
                             for key in sorted(set(by_key) | set(recorded))
                             if by_key[key] != recorded.get(key, 0)}
    return account, services, recorder.detail or None


def _alive(node: Node, name: str) -> bool:
    """Whether an optional service is up now (one that is not was never asked)."""
    try:
        return node.wait_for([name], PROBE_S)
    except ServicesMissing:
        return False
