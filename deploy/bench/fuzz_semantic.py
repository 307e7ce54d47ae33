"""``eaog bench fuzz --semantic``: well-formed and hostile requests on every request key of a
running stack, from the rightful caller, and what each service made of them.

``eaog bench fuzz`` sends what the codec refuses; this sends what it may accept. Each probe
is a plausible request of the running task (the robot's home configuration, an object of
the scene, the graph's first hyper-arc, a mission with a budget of no action) with one value
set to an extreme the schema's bounds name (``protocol/messages/core.py``): a bound, the number
just past it, 1e308, -0.0, the smallest float, an empty list and the longest one allowed
and one longer, the longest id and one longer, a NUL, an escape sequence, an id no world
holds. The codec decides which probes are in bounds (they decode); the others must come
back ``Rejected``. A probe in bounds may be refused by its service (with a reason), or
accepted: a request that really runs (the robot moves, a planner plans), which is what the
rightful caller may ask. What must never happen: a traceback, an out-of-bounds value
accepted, memory growing past 50 MB a service, the world or the KB left outside the room.
Then the stack is reset to its task's start and a mission must succeed on ground truth,
with the KB at its start and every message recorded. The probes are made in
``semantic_probes``; the stack, its keys and callers and what is measured of its services are
``fuzz_harness``'s, shared with ``eaog bench fuzz``.
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import msgspec

from eaog.deploy.bench.semantic_probes import World, probes, task_world
from eaog.protocol import codec, keys
from eaog.protocol.keys import Rpc
from eaog.protocol.messages import Outcome, Rejected

if TYPE_CHECKING:
    from eaog.deploy.bench.fuzz_harness import FuzzedStack

#: How long the probes of one key may wait for their replies (a planner's answer included).
WAIT_S: Final = 60.0
#: Probes in flight per key.
WINDOW: Final = 16

# --- sending and counting ----------------------------------------------------------------


@dataclass
class SemanticResult:
    """What one request key made of its probes."""

    key: str
    caller: str
    probes: int = 0
    in_bounds: int = 0
    rejected: int = 0  # the codec's Rejected
    refused: int = 0  # a reply that says no (its outcome), with the reason
    accepted: int = 0  # a reply that did it (succeeded, or an answer)
    accepted_out_of_bounds: int = 0
    unanswered: int = 0
    seconds: float = 0.0
    reasons: dict[str, int] = field(default_factory=dict)
    #: Probes of values the schema refuses that a service accepted (path = value).
    breaches: list[str] = field(default_factory=list)


class _Answers:
    def __init__(self, prefix: str, reply_type: type[Any]) -> None:
        self._prefix, self._type = prefix, reply_type
        self._cond = threading.Condition()
        self.replies: dict[str, Any] = {}

    def on_sample(self, sample: Any) -> None:
        attachment = bytes(sample.attachment or b"").decode("utf-8", "replace")
        if not attachment.startswith(self._prefix):
            return
        try:
            reply: Any = codec.decode_reply(sample.payload, self._type)
        except msgspec.DecodeError as error:
            reply = error
        with self._cond:
            self.replies.setdefault(attachment, reply)
            self._cond.notify_all()

    def wait(self, ids: Sequence[str], timeout_s: float) -> None:
        with self._cond:
            self._cond.wait_for(lambda: all(i in self.replies for i in ids), timeout_s)


def semantic_key(node: Any, rpc: Rpc[Any, Any], fields: dict[str, str], world: World,
                 count: int, rng: random.Random, caller: str) -> SemanticResult:
    """Send one key's probes from ``node`` (a session of a rightful caller) a window at a
    time and sort the replies."""
    req_key, rep_key = rpc.requests.key(**fields), rpc.replies.key(**fields)
    prefix = f"sem-{req_key.replace('/', '.')}"
    result = SemanticResult(req_key, caller)
    answers = _Answers(prefix, rpc.reply)
    node.subscribe_raw(rep_key, answers.on_sample)
    node.wait_subscribers([req_key], 30.0)
    start = time.perf_counter()
    sent = probes(rpc, world, prefix, count, rng)
    size = 1 if rpc is keys.MISSION else WINDOW  # missions run one after another
    for k in range(0, len(sent), size):
        window = sent[k:k + size]
        for probe in window:
            node.publish_raw(req_key, probe.payload, probe.request_id.encode())
        answers.wait([p.request_id for p in window], WAIT_S)
    result.seconds = time.perf_counter() - start
    for probe in sent:
        result.probes += 1
        result.in_bounds += probe.in_bounds
        reply = answers.replies.get(probe.request_id)
        if reply is None:
            result.unanswered += 1
        elif isinstance(reply, Rejected | msgspec.DecodeError):
            result.rejected += 1
        elif _refusal(reply) is not None:
            result.refused += 1
            why = _refusal(reply) or ""
            result.reasons[why] = result.reasons.get(why, 0) + 1
        else:
            result.accepted += 1
            if not probe.in_bounds:
                result.accepted_out_of_bounds += 1
                result.breaches.append(f"{probe.path} = {probe.label}")
    return result


def _refusal(reply: Any) -> str | None:
    """Why a typed reply says no, or None when it did what was asked."""
    outcome = getattr(reply, "outcome", None)
    accepted = getattr(reply, "accepted", None)
    gated = getattr(reply, "why", None)  # the KB's gate on detections
    if isinstance(gated, dict) and gated:
        first: str = str(next(iter(gated.values())))
        return "gate: " + first.split(":")[0]
    if outcome is not None and outcome is not Outcome.SUCCEEDED:
        reason = getattr(reply, "reason", None)
        return f"{outcome.value}: {getattr(reason, 'value', reason) or '-'}"
    if accepted is False:
        return "not accepted"
    return None


# --- the bench --------------------------------------------------------------------------------


def _outside(objects: Sequence[Any], room: Sequence[float] | None) -> list[str]:
    """The objects whose centre is outside the room's floor or its heights."""
    out = []
    for o in objects:
        p = o.pose.position
        inside = room is None or (room[0] - 0.01 <= p.x <= room[1] + 0.01
                                  and room[2] - 0.01 <= p.y <= room[3] + 0.01)
        if not inside or not -0.1 <= p.z <= 5.0:
            out.append(f"{o.object_id} at ({p.x:.3g}, {p.y:.3g}, {p.z:.3g})")
    return out


def semantic_stack(per_endpoint: int, out: Path, *, seed: int = 0, task: str = "hanoi",
                   params: dict[str, int] | None = None) -> int:
    """Bring up the shipped stack for ``task``, send every request key up to
    ``per_endpoint`` probes from a rightful caller, check the world and the KB are still
    inside the room, reset the stack to its task's start and run a mission there; write
    ``fuzz-semantic.json`` and ``.md`` to ``out``. 0 when there was no traceback, no crash,
    no out-of-bounds value accepted, memory grew under 50 MB a service, the world stayed in
    the room, and the mission succeeded on ground truth with every message recorded."""
    from eaog.deploy.bench.fuzz_harness import ServiceWatch, fuzzed_stack

    rng = random.Random(seed)
    table = ["| key | as | probes | in bounds | Rejected | refused | accepted | accepted out "
             "of bounds | unanswered | s |", "|---|---|---|---|---|---|---|---|---|---|"]
    print("\n".join(table), flush=True)
    with fuzzed_stack(out, "fuzz-semantic", seed, task, params) as stack:
        watch = ServiceWatch.start(stack.supervisor)
        fuzz_from = len(stack.output.lines)
        results = _probe_every_key(stack, per_endpoint, rng, table)
        fuzz_sent = stack.close_sessions()
        lines = stack.output.since(fuzz_from)
        watch.measure_after()
        restarts = watch.restarts(stack.supervisor)
        outside, stats, check_sent = _check_world(stack)
        fuzz_sent += check_sent
        _reset(stack.supervisor)
        mission, mission_error = _mission(stack, task, seed, fuzz_sent)
    services = watch.services(restarts, stats)
    summary = _summary(per_endpoint, results, services, restarts, lines, outside, mission,
                       mission_error, fuzz_sent, stack.record)
    verdict = _verdict(summary)
    print("\n" + verdict, flush=True)
    _write(out, per_endpoint, seed, task, stack, results, services, summary, table, lines,
           verdict)
    return 0 if summary["ok"] else 1


def _probe_every_key(stack: FuzzedStack, per_endpoint: int, rng: random.Random,
                     table: list[str]) -> list[SemanticResult]:
    """Probe each request key of the stack as one of its rightful callers, with the task's
    values for that key's agent; a row of ``table`` per key, printed as it is done."""
    from eaog.deploy.bench.fuzz_harness import caller_of, endpoints

    tokens = stack.tokens()
    results = []
    for rpc, fields in endpoints(tokens):
        caller = caller_of(rpc, tokens)
        world = task_world(stack.task, fields.get("agent"))
        result = semantic_key(stack.session(caller), rpc, fields, world, per_endpoint,
                              rng, caller)
        results.append(result)
        row = (f"| `{result.key}` | {caller} | {result.probes} | {result.in_bounds} | "
               f"{result.rejected} | {result.refused} | {result.accepted} | "
               f"{result.accepted_out_of_bounds} | {result.unanswered} | "
               f"{result.seconds:.1f} |")
        table.append(row)
        print(row, flush=True)
    return results


def _check_world(stack: FuzzedStack) -> tuple[dict[str, list[str]], dict[str, Any], int]:
    """What the probes left: the objects the KB believes and the true ones outside the room,
    each service's stats, and the messages this check sent (counted apart)."""
    from eaog.protocol.messages import KbQuery, StatsRequest, TruthRequest
    from eaog.services.transport import Node, TransportConfig

    room = stack.task.scene.room
    with Node(TransportConfig(connect=(stack.endpoint,),
                              credentials=str(stack.supervisor.credentials())),
              name="semantic-check") as check:
        believed = check.call(keys.KB_QUERY, KbQuery("semantic-check/kb"))
        truth = check.call(keys.TRUTH, TruthRequest("semantic-check/truth"),
                           robot=stack.task.robot.id)
        stats = {t: msgspec.to_builtins(check.call(
            keys.STATS, StatsRequest(f"semantic-check/{t}"), service=t)) for t in stack.tokens()}
        sent = sum(check.counters().sent.values())
    outside = {"kb": _outside(believed.objects, room),
               "truth": _outside(truth.objects, room)}
    return outside, stats, sent


def _reset(supervisor: Any) -> None:
    """Undo what the fuzz's accepted requests did: reset the stack to its task's start and
    wait (180 s at most) until the supervisor's tally says the reset is done."""
    from eaog.deploy.supervision.access import RESETS
    from eaog.services.persist import read_tally

    resets = read_tally(supervisor.state_dir / RESETS)
    supervisor.request_reset()
    deadline = time.monotonic() + 180.0
    while read_tally(supervisor.state_dir / RESETS) <= resets:
        if time.monotonic() > deadline:
            raise TimeoutError("the stack's reset did not finish within 180 s")
        time.sleep(0.2)


def _mission(stack: FuzzedStack, task: str, seed: int, fuzz_sent: int) -> tuple[Any, str]:
    """A mission on the reset stack, and why it was refused ("" when it ran)."""
    from eaog.deploy.mission import StackError, run_task

    try:  # refused (StackError) when the reset left the world or the KB off its start
        mission: Any = run_task(task, dict(stack.task.params), seed, connect=stack.endpoint,
                                progress=None, foreign=fuzz_sent)
        mission_error = ""
    except StackError as error:
        mission, mission_error = None, str(error)
    return mission, mission_error


def _summary(per_endpoint: int, results: Sequence[SemanticResult],
             services: Sequence[dict[str, Any]], restarts: dict[str, int],
             lines: Sequence[str], outside: dict[str, list[str]], mission: Any,
             mission_error: str, fuzz_sent: int, record: Path) -> dict[str, Any]:
    """The bench's figures, and ``ok``: see ``semantic_stack``."""
    messages = None if mission is None else mission.messages
    summary: dict[str, Any] = {
        "per_endpoint": per_endpoint, "endpoints": len(results),
        "probes": sum(r.probes for r in results),
        "in_bounds": sum(r.in_bounds for r in results),
        "rejected": sum(r.rejected for r in results),
        "refused": sum(r.refused for r in results),
        "accepted": sum(r.accepted for r in results),
        "accepted_out_of_bounds": sum(r.accepted_out_of_bounds for r in results),
        "unanswered": sum(r.unanswered for r in results),
        "tracebacks": sum("Traceback" in line for line in lines),
        "log_lines_during_fuzz": len(lines),
        "crashes_or_restarts": sum(restarts.values()),
        "max_rss_growth_mb": max((s["rss_growth_mb"] or 0.0) for s in services),
        "outside_the_room": outside,
        "mission_success": mission is not None and mission.success and mission.final_state_ok,
        "mission_error": mission_error,
        "all_recorded": messages is not None
        and messages.recorded == messages.sent + fuzz_sent,
        "recording": str(record)}
    summary["ok"] = (summary["tracebacks"] == 0 and summary["crashes_or_restarts"] == 0
                     and summary["accepted_out_of_bounds"] == 0
                     and summary["max_rss_growth_mb"] <= 50 and not outside["kb"]
                     and not outside["truth"] and summary["mission_success"]
                     and summary["all_recorded"])
    return summary


def _verdict(summary: dict[str, Any]) -> str:
    """The summary in a sentence, for the terminal and the results' preamble."""
    outside, mission_error = summary["outside_the_room"], summary["mission_error"]
    return (f"{summary['probes']} well-formed probes to {summary['endpoints']} request "
            f"keys ({summary['in_bounds']} in bounds): {summary['rejected']} Rejected by "
            f"the codec, {summary['refused']} refused by their service, "
            f"{summary['accepted']} accepted ({summary['accepted_out_of_bounds']} of them "
            f"out of bounds), {summary['unanswered']} unanswered; "
            f"{summary['tracebacks']} tracebacks, {summary['crashes_or_restarts']} crashes "
            f"or restarts; memory growth at most {summary['max_rss_growth_mb']:.1f} MB; "
            f"outside the room: {len(outside['kb'])} believed, {len(outside['truth'])} "
            f"true; after a reset the mission "
            f"{'SUCCEEDED' if summary['mission_success'] else 'FAILED'} on ground truth"
            f"{f' ({mission_error})' if mission_error else ''}, "
            f"every message recorded: {'yes' if summary['all_recorded'] else 'NO'}.")


def _write(out: Path, per_endpoint: int, seed: int, task: str, stack: FuzzedStack,
           results: Sequence[SemanticResult], services: list[dict[str, Any]],
           summary: dict[str, Any], table: list[str], lines: Sequence[str],
           verdict: str) -> None:
    """``fuzz-semantic.json``, ``.md`` (what was sent, the table, the reasons given, the
    verdict) and ``.log`` (the stack's output during the fuzz)."""
    from eaog.deploy.bench import write_results
    from eaog.graphs.task import format_params

    reasons = sorted({(why, r.key) for r in results for why in r.reasons})
    write_results(out, "fuzz-semantic", [msgspec.to_builtins(r) for r in results],
                  f"`eaog bench fuzz --semantic --per-endpoint {per_endpoint}` (seed {seed}): "
                  f"the shipped stack ({task} {format_params(stack.task.params)}, "
                  "authentication and ACL on); each request key gets well-formed probes, a "
                  "plausible request of the task with one value at an extreme of its "
                  "schema, from a session with a rightful caller's credentials; then the "
                  "world is checked, the stack reset, and a mission run on it.\n\n" + verdict,
                  [*table, "", "Reasons given: " + "; ".join(f"{k} ({w})" for w, k in reasons)],
                  extra={"summary": summary, "services": services})
    (out / "fuzz-semantic.log").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {out / 'fuzz-semantic.json'}, .md and .log (the stack's output meanwhile)")


__all__ = ["SemanticResult", "semantic_key", "semantic_stack"]
