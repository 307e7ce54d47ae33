"""The report of a mission (``eaog run TASK``), on the stack or in one process, one type for
every task: judged by the scene's goals on the robot's ground truth, the paper's two
benchmarks beside its Tables 1 (Hanoi) and 2 (the Habitat lab)."""

from __future__ import annotations

from typing import Any

import msgspec

from eaog.deploy.metrics import AgentMetrics, PerceptionMetrics
from eaog.deploy.time_split import MissionTime
from eaog.graphs.domains import StagedDomain
from eaog.protocol.messages import (
    AppliedDisturbance,
    Budgets,
    DecisionTaken,
    FailureReason,
    GoalCheck,
    GoalVerification,
    MissionReport,
    MissionResult,
    Outcome,
    Recovery,
    SafeStop,
)

PAPER_TABLE_1 = {  # Mastrogiovanni & Thomas, Table 1: mean figures per number of disks
    3: {"d": 16.7, "tp_s": 0.78, "right_mp_s": 105.7, "right_attempts": 76.1,
        "left_mp_s": 111.4, "left_attempts": 88.1},
    4: {"d": 31.0, "tp_s": 3.27, "right_mp_s": 245.6, "right_attempts": 200.2,
        "left_mp_s": 186.7, "left_attempts": 129.3},
    5: {"d": 61.0, "tp_s": 15.2, "right_mp_s": 458.2, "right_attempts": 442.7,
        "left_mp_s": 409.8, "left_attempts": 315.9},
    6: {"d": 140.0, "tp_s": 59.7, "right_mp_s": 1017.3, "right_attempts": 854.2,
        "left_mp_s": 678.7, "left_attempts": 475.5},
}


#: Mastrogiovanni & Thomas, Table 2 (the Habitat lab): mean [std] seconds per module; their
#: sum, 505 s, is what the targets are measured against.
PAPER_TABLE_2 = {"expansion_s": 7.8, "search_s": 0.5, "right_arm_mp_s": 318.0,
                 "left_arm_mp_s": 121.8, "base_mp_s": 56.9, "total_s": 505.0}


class ServiceProcess(msgspec.Struct):
    """One process of the stack, by its own account (its stats reply)."""

    name: str
    pid: int
    sent: int


class MessageAccount(msgspec.Struct):
    """Every message the stack's processes say they sent, against what the recorder holds
    (counted at the end of the mission, once the last ones arrived)."""

    sent: int
    recorded: int
    by_service: dict[str, int]
    #: When the two differ: the keys whose counts differ, key -> [sent, recorded] (what the
    #: services sent on each, by their own counts, against the recorder's; tools that give
    #: no count per key, and a restarted service's earlier processes, are not in it).
    differing: dict[str, list[int]] = {}


class RunReport(msgspec.Struct, kw_only=True):
    """What the report of every ``eaog run`` holds, whatever the task."""

    success: bool
    final_state_ok: bool
    seed: int
    depth: int
    actions_executed: int
    handovers: int
    task_planning_s: float
    expansion_s: float
    search_s: float
    wall_s: float  # the whole run: start-up (and, on the stack, bringing it up and down)
    agents: dict[str, AgentMetrics]
    perception_detections: int  # every detection matched to ground truth
    perception_error_mm: float  # mean over every detection
    perception_error_median_mm: float
    perception_error_max_mm: float
    perception_rejected: int  # detections the KB's gate refused
    perception_accepted_max_mm: float  # worst error that entered the world model
    expansions: list[dict[str, object]]
    alternatives: list[dict[str, object]]
    paper: dict[str, float] | None = None
    message: str = ""
    mode: str = "in-process"  # or "stack"
    mission_s: float = 0.0  # the Task Planner's run from first decision to goal
    messages: MessageAccount | None = None  # on the stack
    services: list[ServiceProcess] = []  # on the stack
    recording: str | None = None  # the stack's MCAP file, as its recorder names it
    approval: str = ""  # who approved the graph run and its scene, or why it ran unapproved
    graph_sha256: str = ""
    scene: str = ""  # the scene file run by, and its SHA-256
    scene_sha256: str = ""
    budgets: Budgets | None = None  # the limits the mission ran under
    #: Hyper-arcs the Task Planner held back while a running one named their area, place or
    #: object (the report's ``waited``; a claim's wait on space is in ``time``).
    waited: list[str] = []
    stopped: SafeStop | None = None  # why and how it stopped before its goal
    #: Where the mission's time went, as the run's client heard it (``deploy/time_split``).
    time: MissionTime | None = None
    decisions: list[DecisionTaken] = []  # the operator's (operator mode)
    #: The Task Planner's look at the goal once the graph reached it (its success needs it).
    verification: GoalVerification | None = None
    #: The recovery graphs attached for objects seen off their places, and how they ended.
    recoveries: list[Recovery] = []
    #: The disturbance plan run with (one line per disturbance) and what the simulator
    #: applied, when (``eaog run --disturb``).
    disturbance_plan: list[str] = []
    disturbances: list[AppliedDisturbance] = []
    relocated: int = 0  # objects the KB moved past its gate (two agreeing sure frames)
    looks: int = 0  # camera frames perception looked at (what ``move`` counts as looks)
    #: Why a run that did not succeed on ground truth did not (``FAILURE_KINDS``; None: it
    #: succeeded).
    failure: str | None = None


#: Why a run failed: its ``input`` was refused (unknown task, unapproved or broken files,
#: bad parameters: fix the files, exit 2), the task was ``infeasible`` (the graph network
#: ran out of feasible hyper-arcs), a ``budget`` ran out or an ``operator`` stopped it (a
#: safe stop, exit 3), a ``fault`` of the stack (a service gave up or did not answer), or
#: the graph reached its goal but the ``final_state`` on ground truth disagrees.
FAILURE_KINDS = ("input", "infeasible", "budget", "operator", "fault", "final_state")


def failure_kind(result: MissionResult, final_state_ok: bool, gave_up: str | None
                 ) -> str | None:
    """The kind of failure (``FAILURE_KINDS``) of a mission's result, or None."""
    report = result.report
    if result.outcome is Outcome.REJECTED:
        return "input"
    if gave_up is not None or report is None:
        return "fault"
    if report.stopped is not None:
        return "budget" if report.stopped.cause in Budgets.__struct_fields__ else "operator"
    if not report.success:
        return "infeasible"
    return None if final_state_ok else "final_state"


def progress_line(graph_index: int, hyperarc: str, outcome: Outcome | None,
                  reason: FailureReason, detail: str, planning_s: float, attempts: int) -> str:
    """The line ``eaog run`` prints for each hyper-arc tried (in one process or on the
    stack, where it comes from the Task Planner's status)."""
    verdict = "ok" if outcome is Outcome.SUCCEEDED else f"{outcome}: {reason.value} {detail}"
    return (f"[graph {graph_index:3d}] {hyperarc:28s} {verdict} ({planning_s:.2f} s planning, "
            f"{attempts} plans)")


def _decided(report: MissionReport | None) -> dict[str, Any]:
    """What every run's report takes from the Task Planner's as it is: the expansions and
    alternatives, the rules it ran by (graph, approval, budgets), how it stopped, the
    operator's decisions, the look at the goal and the mission's time (None: the mission
    gave no report)."""
    if report is None:
        return {"expansions": [], "alternatives": [], "approval": "", "graph_sha256": "",
                "scene": "", "scene_sha256": "",
                "budgets": None, "stopped": None, "decisions": [], "verification": None,
                "recoveries": [], "mission_s": 0.0, "waited": []}
    return {"expansions": [msgspec.to_builtins(e) for e in report.expansions],
            "alternatives": [msgspec.to_builtins(a) for a in report.alternatives],
            "approval": report.approval, "graph_sha256": report.graph_sha256,
            "scene": report.scene, "scene_sha256": report.scene_sha256,
            "budgets": report.budgets, "stopped": report.stopped,
            "decisions": list(report.decisions), "verification": report.verification,
            "recoveries": list(report.recoveries), "mission_s": report.wall_s,
            "waited": list(report.waited)}


def _common(report: MissionReport | None, seed: int, wall_s: float,
            agents: dict[str, AgentMetrics], handovers: int, perception: PerceptionMetrics,
            message: str, mode: str, messages: MessageAccount | None,
            services: list[ServiceProcess] | None, recording: str | None) -> dict[str, Any]:
    """The fields of ``RunReport`` every run's report fills alike."""
    return {
        "success": report is not None and report.success, "seed": seed,
        "depth": report.depth if report else 0,
        "actions_executed": report.actions_executed if report else 0, "handovers": handovers,
        "task_planning_s": report.task_planning_s if report else 0.0,
        "expansion_s": report.expansion_s if report else 0.0,
        "search_s": report.search_s if report else 0.0, "wall_s": wall_s, "agents": agents,
        "perception_detections": perception.detections,
        "perception_error_mm": perception.error_mean_mm,
        "perception_error_median_mm": perception.error_median_mm,
        "perception_error_max_mm": perception.error_max_mm,
        "perception_rejected": perception.rejected,
        "perception_accepted_max_mm": perception.accepted_max_mm,
        **_decided(report), "message": message, "mode": mode, "messages": messages,
        "services": services or [], "recording": recording}


class TaskRun(RunReport, kw_only=True):
    """The report of ``eaog run TASK``, whatever the task: judged by the scene's goals on the
    robot's ground truth (``checks``)."""

    task: str
    params: dict[str, int]
    checks: list[GoalCheck]
    navigations: int
    device_cycles: int
    #: Expansion, Graph Net Search and every agent's motion planning (s): what the paper's
    #: Table 2 adds up to 505 s.
    planning_total_s: float = 0.0
    #: That total per executed action (s).
    planning_per_action_s: float = 0.0
    #: A staged domain's (the graph's ``domain``): the depth of its optimal plan, and its
    #: summary of each stage executed (Hanoi: which disk from which rod to which).
    optimal_depth: int | None = None
    moves: list[dict[str, object]] = []
    #: Which disks each rod holds on ground truth, bottom first (a world with rods).
    final_stacks: dict[str, list[int]] = {}


def paper_figures(task: str, params: dict[str, int]) -> dict[str, float] | None:
    """The paper's figures for a run of one of its two benchmarks (None: another task, or a
    size it did not run)."""
    tables = {"hanoi": PAPER_TABLE_1.get(params.get("disks", 0)), "habitat": PAPER_TABLE_2}
    return tables.get(task)


def task_run(task: str, params: dict[str, int], report: MissionReport | None, seed: int,
             wall_s: float, checks: list[GoalCheck], agents: dict[str, AgentMetrics],
             counts: dict[str, int], perception: PerceptionMetrics, message: str, *,
             domain: StagedDomain | None = None, stacks: dict[str, list[int]] | None = None,
             mode: str = "in-process", messages: MessageAccount | None = None,
             services: list[ServiceProcess] | None = None,
             recording: str | None = None) -> TaskRun:
    """The report of a task's run from the Task Planner's report (None: the mission gave no
    report) and the figures measured beside it, in one process or on the stack; ``counts``:
    navigations, device_cycles, handovers."""
    common = _common(report, seed, wall_s, agents, counts.get("handovers", 0), perception,
                     message, mode, messages, services, recording)
    actions = common["actions_executed"]
    total = (common["expansion_s"] + common["search_s"]
             + sum(a.mp_time_s for a in agents.values()))
    moves = [] if domain is None or report is None else \
        [domain.summarise(s.binding, s.agents) for s in report.stages]
    return TaskRun(
        **common, task=task, params=params,
        final_state_ok=bool(checks) and all(c.ok for c in checks), checks=checks,
        navigations=counts.get("navigations", 0), device_cycles=counts.get("device_cycles", 0),
        planning_total_s=total, planning_per_action_s=total / actions if actions else 0.0,
        optimal_depth=None if domain is None else domain.optimal_depth(params), moves=moves,
        final_stacks=stacks or {}, paper=paper_figures(task, params))
