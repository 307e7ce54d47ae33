"""Missions: their requests, budgets, reports, the look at the goal, safe stops, the
operator's decisions, and the status every service publishes."""

from __future__ import annotations

import enum
from typing import Annotated

import msgspec
from msgspec import Meta

from eaog.protocol.messages.acting import Displaced
from eaog.protocol.messages.core import FailureReason, Id, Outcome, RootId, Stamp

# --- status -------------------------------------------------------------------------------


class MissionGraph(msgspec.Struct, frozen=True, tag="mission_graph"):
    """The rules a mission runs by, published by the Task Planner as it starts one: the
    graph and scene files as they are, their SHA-256, and who approved them (or why they
    run unapproved), so a recording shows afterwards exactly what the robot followed."""

    stamp: Stamp
    mission: str
    task: str
    graph_file: str
    graph_sha256: str
    graph_text: str
    approval: str
    approved: bool
    scene_file: str | None = None
    scene_sha256: str | None = None
    scene_text: str | None = None
    #: The graph's agents the scene's binding gives no body: their hyper-arcs were left out.
    absent: list[str] = []
    #: The robots the graph's agents move, in the scene's order, and the robot each arm and
    #: base agent is (a devices' hyper-arc is the first robot's): hyper-arcs of different
    #: robots may run at the same time. Empty: one robot, one hyper-arc at a time.
    robots: list[str] = []
    lanes: dict[str, str] = {}
    #: The places and objects near each (the space locked around what a hyper-arc names).
    near: dict[str, list[str]] = {}


class PlannerStatus(msgspec.Struct, frozen=True, tag="planner_status"):
    """Progress of the mission, published by the Task Planner after every decision."""

    stamp: Stamp
    mission: str
    depth: int
    graph_index: int
    hyperarc: str | None = None
    outcome: Outcome | None = None
    actions_executed: int = 0
    goal_reached: bool = False
    reason: FailureReason = FailureReason.NONE
    detail: str = ""
    motion_planning_s: float = 0.0
    attempts: int = 0
    #: The hyper-arcs that ran at the same time as this one (other robots'), by name.
    alongside: list[str] = []


# --- missions -------------------------------------------------------------------------------


class Budgets(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A mission's limits (bounded flexibility): when one is reached the mission stops
    safely between hyper-arcs, never inside one. None: no limit of that kind. The graph's
    ``[task.budgets]`` gives them, the command line overrides each (``Budgets.over``)."""

    #: Graphs attached at a failure node (the network's expansions).
    expansions: int | None = None
    #: Times one hyper-arc (by name, across the network's graphs) may be asked.
    attempts_per_action: int | None = None
    #: Hyper-arc requests of the mission (every attempt, done or not).
    attempts: int | None = None
    #: Actions executed.
    actions: int | None = None
    #: Motion planning time the TMP Interface reports, summed.
    motion_planning_s: float | None = None
    #: The mission's wall time (across restarts of the planner).
    wall_s: float | None = None

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            value = getattr(self, name)
            if value is not None and not value >= 0:
                raise ValueError(f"budget {name} must be >= 0, got {value!r}")

    def over(self, base: Budgets | None) -> Budgets:
        """These limits where set, ``base``'s elsewhere (the command line over the graph)."""
        if base is None:
            return self
        return Budgets(**{n: getattr(self, n) if getattr(self, n) is not None
                          else getattr(base, n) for n in self.__struct_fields__})

    def describe(self) -> str:
        set_ = [f"{n}={getattr(self, n):g}" for n in self.__struct_fields__
                if getattr(self, n) is not None]
        return ", ".join(set_) or "none"


class SafeStopRequest(msgspec.Struct, frozen=True, tag="safe_stop_request"):
    """Stop safely now, between hyper-arcs: keep what is held (the graph says where it may
    go, and no hyper-arc may run any more) and bring every arm to its tucked pose."""

    request_id: str
    reason: str


class SafeStopResult(msgspec.Struct, frozen=True, tag="safe_stop_result"):
    request_id: str
    outcome: Outcome
    #: What each agent holds after the stop (agent -> object).
    held: dict[str, str] = {}
    #: The agents brought to their safe pose, and those that stayed (with why).
    retreated: list[str] = []
    stayed: dict[str, str] = {}
    detail: str = ""


class GoalCheck(msgspec.Struct, frozen=True):
    """One goal of the scene checked against a model of the world: the KB's belief (the
    TMP Interface's verification at the goal) or the robot's ground truth (a run's report).
    ``at`` and ``restored`` carry the error measured in that model."""

    object: str
    check: str  # "at PLACE", "restored", or a predicate such as "sterilised"
    ok: bool
    error_mm: float | None = None
    error_deg: float | None = None
    detail: str = ""


def _described(check: GoalCheck) -> str:
    """``container2 restored (19.9 mm, 7.0 deg): detail``."""
    errors = [f"{v:.1f} {unit}" for v, unit in ((check.error_mm, "mm"), (check.error_deg, "deg"))
              if v is not None and (unit == "mm" or v >= 0.05)]
    return (f"{check.object} {check.check}" + (f" ({', '.join(errors)})" if errors else "")
            + (f": {check.detail}" if check.detail else ""))


class VerifyRequest(msgspec.Struct, frozen=True, tag="verify_request"):
    """The graph reached its goal, symbolically: look at every goal of the scene once more
    and check it on what perception then makes of the world."""

    request_id: str
    graph_sha256: str = ""


class GoalVerification(msgspec.Struct, frozen=True, tag="goal_verification"):
    """The answer to a ``VerifyRequest``. SUCCEEDED: every goal holds on the belief after
    the looks; FAILED: one does not (``checks`` say which) or a look could not be taken
    (``detail`` says why)."""

    request_id: str
    outcome: Outcome
    checks: list[GoalCheck] = []
    #: Where the looks were taken from: the areas the base drove to ("" for where it
    #: stood), in order.
    looked_from: list[str] = []
    kb_revision: int = 0
    motion_planning_s: float = 0.0
    detail: str = ""
    wall_s: float = 0.0  # the drives and looks, as the TMP Interface timed them
    #: What the looks found off its place: a failed goal the graph's recoveries may mend.
    displaced: list[Displaced] = []

    def failed(self) -> list[GoalCheck]:
        return [c for c in self.checks if not c.ok]

    def describe(self) -> str:
        """One line: what was seen from where, or what does not hold."""
        where = ", ".join(a or "where it stood" for a in self.looked_from) or "nowhere"
        if self.outcome is Outcome.SUCCEEDED:
            return f"goal verified: {len(self.checks)} checks hold, looked from {where}"
        wrong = "; ".join(_described(c) for c in self.failed())
        return (f"goal not verified: {wrong or self.detail}"
                + (f" (looked from {where})" if self.looked_from else ""))


class SafeStop(msgspec.Struct, frozen=True):
    """Why and where a mission stopped before its goal, and how it left the world."""

    #: What ran out (a Budgets field name), or ``operator`` (a stop decision) or
    #: ``decision_timeout`` (a pending decision whose timeout policy is stop).
    cause: str
    detail: str
    #: The graph and hyper-arc the mission would have asked next (None: between graphs).
    graph: int | None = None
    hyperarc: str | None = None
    limit: float | None = None
    used: float | None = None
    #: The states that held in the active graph when it stopped (its world, symbolically).
    holds: list[str] = []
    held: dict[str, str] = {}
    retreated: list[str] = []
    stayed: dict[str, str] = {}


class DecisionKind(enum.StrEnum):
    """What an operator can be asked to decide (``OperatorMode.kinds``)."""

    #: The network is about to expand with a new graph (the proposal names it).
    EXPANSION = "expansion"
    #: Search turns to another hyper-arc after one was found infeasible.
    ALTERNATIVE = "alternative"


class Verdict(enum.StrEnum):
    APPROVE = "approve"
    #: Not this one: an expansion's next candidate is proposed (none left: the mission
    #: stops), an alternative hyper-arc is struck out and search turns to the next.
    VETO = "veto"
    #: Stop the mission safely now.
    STOP = "stop"


class TimeoutPolicy(enum.StrEnum):
    """What a pending decision becomes when no operator answers in time (the link is
    down, nobody watches): go on within the budgets, or stop safely."""

    CONTINUE = "continue"
    STOP = "stop"


class OperatorMode(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A mission whose decisions of these kinds wait for a human."""

    kinds: list[DecisionKind] = msgspec.field(
        default_factory=lambda: [DecisionKind.EXPANSION])
    #: At most an hour: a decision nobody takes within it is the timeout policy's.
    timeout_s: Annotated[float, Meta(le=3600.0)] = 120.0
    on_timeout: TimeoutPolicy = TimeoutPolicy.STOP

    def __post_init__(self) -> None:
        if not self.timeout_s > 0:
            raise ValueError(f"operator timeout_s must be > 0, got {self.timeout_s!r}")


class PendingDecision(msgspec.Struct, frozen=True, tag="pending_decision"):
    """A decision the Task Planner waits for, published when it starts waiting (and again
    every few seconds while it waits, for a console that connects late)."""

    stamp: Stamp
    mission: str
    decision_id: str
    kind: DecisionKind
    #: The graph it concerns (the failed graph of an expansion, the active one otherwise).
    graph_index: int
    #: What the planner would do: the new graph's stage (``move disk 2 A->C``) or the
    #: hyper-arc it turns to.
    proposal: str
    #: Why it is asked: the failure that led here.
    reason: str
    #: What a veto turns to next, in order (empty: a veto stops the mission).
    alternatives: list[str] = []
    timeout_s: float = 0.0
    on_timeout: TimeoutPolicy = TimeoutPolicy.STOP


class OperatorDecision(msgspec.Struct, frozen=True, tag="operator_decision"):
    """An operator's answer to a pending decision (``eaog approve``, the console)."""

    request_id: str
    mission: str
    decision_id: str
    verdict: Verdict
    by: str
    note: str = ""


class DecisionAck(msgspec.Struct, frozen=True, tag="decision_ack"):
    """Whether the planner took the decision (it names a pending one of the running
    mission), or why not."""

    request_id: str
    accepted: bool
    detail: str = ""


class DecisionTaken(msgspec.Struct, frozen=True, tag="decision_taken"):
    """How a pending decision ended: the operator's verdict, or the timeout policy's (the
    record ``--redecide`` replays)."""

    stamp: Stamp
    mission: str
    decision_id: str
    kind: DecisionKind
    proposal: str
    verdict: Verdict
    #: ``operator NAME`` or ``timeout (POLICY)``.
    by: str
    note: str = ""


class ExecutedAction(msgspec.Struct, frozen=True):
    graph: int
    hyperarc: str
    action: str
    agent: str


class StageRecord(msgspec.Struct, frozen=True):
    """A stage whose graph reached its root, e.g. one Hanoi move, and who carried it out."""

    graph: int
    binding: dict[str, str]
    agents: list[str]


class Alternative(msgspec.Struct, frozen=True):
    """A hyper-arc found infeasible, after which search turned to another one."""

    graph: int
    hyperarc: str
    reason: str
    detail: str = ""


class Expansion(msgspec.Struct, frozen=True):
    """A failure node reached, and the new graph attached for it."""

    failed_graph: int
    new_graph: int
    reason: str
    binding: dict[str, str] = {}


class Recovery(msgspec.Struct, frozen=True):
    """A recovery graph attached for an object seen off its place, and how it ended."""

    graph: int
    seen: Displaced
    succeeded: bool
    #: When: ``mission`` (seen after a hyper-arc) or ``goal`` (by the look at the goal).
    at: str = "mission"


class MissionReport(msgspec.Struct):
    """What the Task Planner did in one mission (Algorithm 1's outcome and its costs)."""

    task: str
    parameters: dict[str, int]
    success: bool
    depth: int
    actions_executed: int
    attempts: int
    task_planning_s: float
    expansion_s: float
    search_s: float
    wall_s: float
    stages: list[StageRecord] = []
    actions: list[ExecutedAction] = []
    alternatives: list[Alternative] = []
    expansions: list[Expansion] = []
    message: str = ""
    #: The graph file run (SHA-256 of its bytes) and who approved it with its scene, or
    #: why it ran unapproved (development); the scene file run by (its name, SHA-256).
    graph_sha256: str = ""
    approval: str = ""
    scene: str = ""
    scene_sha256: str = ""
    #: The limits it ran under, and why and how it stopped before its goal (None: it did
    #: not stop early).
    budgets: Budgets | None = None
    stopped: SafeStop | None = None
    decisions: list[DecisionTaken] = []
    #: The look at the goal after the graph reached it (None: not reached, or the Task
    #: Planner ran without a verifier); success needs it to hold.
    verification: GoalVerification | None = None
    #: Recovery graphs attached for objects seen off their places, in order.
    recoveries: list[Recovery] = []
    #: Hyper-arcs an idle robot could have started, and nothing else, but that waited for
    #: a running one's space (an object, place or area it named, or one near it): conflicts
    #: between robots, each resolved by waiting. Each named once, in the order held back.
    waited: list[str] = []


class MissionRequest(msgspec.Struct, frozen=True, tag="mission_request"):
    """Run a task (a shipped graph name) to its goal with these graph parameters."""

    request_id: RootId
    task: Id
    parameters: Annotated[dict[Id, Annotated[int, Meta(ge=-10**6, le=10**6)]],
                          Meta(max_length=64)] = {}
    mission: RootId = "mission"
    max_depth: Annotated[int, Meta(ge=0, le=10_000)] | None = None
    #: Over the graph's own ``[task.budgets]``, field by field.
    budgets: Budgets | None = None
    #: None: the planner decides alone.
    operator: OperatorMode | None = None


class MissionResult(msgspec.Struct, frozen=True, tag="mission_result"):
    request_id: str
    outcome: Outcome
    report: MissionReport | None = None
    detail: str = ""


class StatsRequest(msgspec.Struct, frozen=True, tag="stats_request"):
    """Ask a service what it has sent. The recorder first waits (at most ``wait_s``) until it
    has recorded ``expect_recorded`` messages besides its own replies, so a mission's last
    messages are counted once they arrive."""

    request_id: str
    expect_recorded: int = 0
    wait_s: float = 0.0


class NodeStats(msgspec.Struct, frozen=True, tag="node_stats"):
    """A service's own account. ``sent`` counts every message it put on Zenoh, this reply
    included, except for the recorder, whose ``sent`` counts its earlier replies only (this
    one is not yet recorded when it answers). ``recorded`` is the recorder's."""

    request_id: str
    service: str
    pid: int
    sent: int
    received: int
    recorded: int | None = None
    detail: str = ""
    #: What the service was started with that a client must match (``disks``, ``seed``).
    parameters: dict[str, int] = {}
    #: Payloads that did not decode; unreadable requests answered ``Rejected``, and those
    #: without a readable id (counted only); samples dropped from a full queue; handlers
    #: that raised. What a fuzzed service says it did.
    decode_errors: int = 0
    rejected_requests: int = 0
    unanswerable_requests: int = 0
    backlog_drops: int = 0
    handler_errors: int = 0
    #: ``sent`` per key, this process's alone (and the recorder's ``recorded`` per key): so
    #: that a run whose account does not balance can say on which key a message went
    #: missing.
    sent_by_key: dict[str, int] = {}
    recorded_by_key: dict[str, int] = {}
