"""A Hanoi mission with geometry in the loop, every part in this one process (``--in-process``).

The parts are the services' cores and talk only through ``protocol`` messages: the Task
Planner sends ``ActionRequest``s to the TMP Interface, which reads and updates the Knowledge
Base, sends ``PlanRequest``s to one motion planner per arm and ``ExecuteRequest``s to the
robot; after each executed hyper-arc the robot's head camera frame goes through Scene
Perception into the KB. The motion planners see the world only through the KB.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import TextIO

import msgspec

from eaog.deploy.metrics import AgentMetrics, PerceptionMetrics, perception_figures
from eaog.graphs.domains import DOMAINS
from eaog.graphs.spec import load, resolve_graph
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    Fact,
    FailureReason,
    MissionReport,
    ObjectState,
    Outcome,
    PlanRequest,
    PlanResult,
    RobotState,
    Stamp,
)
from eaog.services.knowledge_base.kb import KnowledgeBase
from eaog.services.motion_planner.service import MotionPlanner, MotionPlannerConfig
from eaog.services.perception.detector import Perception
from eaog.services.pr2.model import ARM_AGENTS
from eaog.services.pr2.scene import HanoiLayout, hanoi_objects
from eaog.services.robot.sim import RobotSim
from eaog.services.task_planner.planner import TaskPlanner
from eaog.services.tmp_interface.interface import TmpConfig, TmpInterface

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


class HanoiRun(msgspec.Struct):
    """The report of ``eaog run hanoi``."""

    success: bool
    final_state_ok: bool
    disks: int
    seed: int
    depth: int
    optimal_depth: int
    actions_executed: int
    handovers: int
    task_planning_s: float
    expansion_s: float
    search_s: float
    wall_s: float  # the whole run: start-up (and, on the stack, bringing it up and down)
    agents: dict[str, AgentMetrics]
    perception_error_mm: float  # mean over every detection
    perception_error_median_mm: float
    perception_error_max_mm: float
    perception_rejected: int  # detections the KB's gate refused
    perception_accepted_max_mm: float  # worst error that entered the world model
    final_stacks: dict[str, list[int]]
    moves: list[dict[str, object]]
    expansions: list[dict[str, object]]
    alternatives: list[dict[str, object]]
    paper: dict[str, float] | None = None
    message: str = ""
    mode: str = "in-process"  # or "stack"
    mission_s: float = 0.0  # the Task Planner's run from first decision to goal
    messages: MessageAccount | None = None  # on the stack
    services: list[ServiceProcess] = []  # on the stack
    recording: str | None = None  # the stack's MCAP file, as its recorder names it


class MirroredPlanner:
    """A motion planner that refreshes its world from the KB whenever the KB has changed:
    what the motion planner service does when it receives ``eaog/kb/snapshot``."""

    def __init__(self, planner: MotionPlanner, kb: KnowledgeBase) -> None:
        self.planner = planner
        self.kb = kb
        self.revision = -1

    def plan(self, request: PlanRequest) -> PlanResult:
        if self.kb.revision != self.revision:
            self.planner.update_world(self.kb.snapshot())
            self.revision = self.kb.revision
        return self.planner.plan(request)


class RobotLink:
    """The robot as the TMP Interface sees it: execute, and report its measured joints."""

    def __init__(self, sim: RobotSim) -> None:
        self.sim = sim
        self.execute = sim.execute

    def measured_state(self) -> RobotState:
        states = self.sim.joint_states()
        return RobotState(joint_names=list(states.names), joint_positions=list(states.positions))


class _Perceiver:
    """Camera frame -> detections -> KB, measuring each detection's error against the robot's
    ground truth (which only this measurement ever looks at). A ring hidden behind an arm is
    fitted with a large error *and* a large sigma; the KB's gate keeps it out."""

    def __init__(self, sim: RobotSim, perception: Perception, kb: KnowledgeBase) -> None:
        self.sim, self.perception, self.kb = sim, perception, kb
        self.errors_mm: list[float] = []  # every detection
        self.accepted_mm: list[float] = []  # those the KB took in

    def __call__(self) -> None:
        detections = self.perception.detect(self.sim.camera_frame(),
                                            Stamp.from_ns(time.time_ns()))
        accepted = set(self.kb.apply_detections(detections))
        truth = {o.object_id: o for o in self.sim.ground_truth()}
        for d in detections.detections:
            t = truth.get(d.object_id)
            if t is None:
                continue
            dx = d.pose.position.x - t.pose.position.x
            dy = d.pose.position.y - t.pose.position.y
            dz = d.pose.position.z - t.pose.position.z
            error = 1000.0 * (dx * dx + dy * dy + dz * dz) ** 0.5
            self.errors_mm.append(error)
            if d.object_id in accepted:
                self.accepted_mm.append(error)


def _initial_facts(stacks: dict[str, list[int]]) -> list[Fact]:
    return [Fact("on", [f"disk{d}", f"rod{rod}"]) for rod, stack in stacks.items()
            for d in stack]


def run_hanoi(disks: int, seed: int = 0, gui: bool = False,
              progress: TextIO | None = sys.stderr, tmp_config: TmpConfig | None = None,
              obstacles: Sequence[ObjectState] = ()) -> HanoiRun:
    """Run one mission to the goal (or to a bounded failure) and report it. ``obstacles``
    are extra fixed bodies, known to the KB as the robot's map of the room."""
    start = time.perf_counter()
    layout = HanoiLayout(disks)
    stacks = {"A": list(range(disks, 0, -1)), "B": [], "C": []}
    sim = RobotSim(layout, stacks, gui=gui, obstacles=obstacles)
    robot = RobotLink(sim)
    catalogue = [*hanoi_objects(layout, stacks), *obstacles]
    kb = KnowledgeBase(catalogue, _initial_facts(stacks), robot.measured_state())
    perception = Perception([o for o in catalogue if o.category in ("disk", "rod")])
    perceive = _Perceiver(sim, perception, kb)
    perceive()
    config = MotionPlannerConfig()
    planners = {a: MotionPlanner(a, config) for a in ARM_AGENTS}
    mirrored = {a: MirroredPlanner(p, kb) for a, p in planners.items()}
    tmpi = TmpInterface(layout, kb, mirrored, robot,
                        tmp_config or TmpConfig(seed=seed), after_execution=perceive)
    say = _progress_printer(progress)
    planner = TaskPlanner(load(resolve_graph("hanoi")), tmpi, {"disks": disks},
                          mission=f"hanoi{disks}-s{seed}", progress=say)
    try:
        report = planner.run()
        final = sim.stacks()
    finally:
        tmpi.close()
        for p in planners.values():
            p.close()
        sim.close()
    agents = {agent: AgentMetrics(mp.stats.planning_s, mp.stats.attempts, mp.stats.failures)
              for agent, mp in planners.items()}
    seen = perception_figures(perceive.errors_mm, perceive.accepted_mm,
                              kb.perception_rejected)
    return hanoi_run(report, disks, seed, time.perf_counter() - start, final, agents,
                     tmpi.handovers, seen, report.message)


def progress_line(graph_index: int, hyperarc: str, outcome: Outcome | None,
                  reason: FailureReason, detail: str, planning_s: float, attempts: int) -> str:
    """The line ``eaog run`` prints for each hyper-arc tried (in one process or on the
    stack, where it comes from the Task Planner's status)."""
    verdict = "ok" if outcome is Outcome.SUCCEEDED else f"{outcome}: {reason.value} {detail}"
    return (f"[graph {graph_index:3d}] {hyperarc:28s} {verdict} ({planning_s:.2f} s planning, "
            f"{attempts} plans)")


def _progress_printer(stream: TextIO | None
                      ) -> Callable[[ActionRequest, ActionResult], None]:
    def say(request: ActionRequest, result: ActionResult) -> None:
        if stream is not None:
            print(progress_line(request.graph_index, request.hyperarc, result.outcome,
                                result.reason, result.detail, result.motion_planning_s,
                                result.attempts), file=stream, flush=True)
    return say


def hanoi_run(report: MissionReport | None, disks: int, seed: int, wall_s: float,
              final_stacks: dict[str, list[int]], agents: dict[str, AgentMetrics],
              handovers: int, perception: PerceptionMetrics, message: str, *,
              mode: str = "in-process", messages: MessageAccount | None = None,
              services: list[ServiceProcess] | None = None,
              recording: str | None = None) -> HanoiRun:
    """The report of a Hanoi run from the Task Planner's report (None: the mission gave no
    report) and the figures measured beside it, in one process or on the stack."""
    domain = DOMAINS["hanoi"]
    target = {"A": [], "B": [], "C": list(range(disks, 0, -1))}
    return HanoiRun(
        success=report is not None and report.success, final_state_ok=final_stacks == target,
        disks=disks, seed=seed, depth=report.depth if report else 0,
        optimal_depth=domain.optimal_depth({"disks": disks}),
        actions_executed=report.actions_executed if report else 0, handovers=handovers,
        task_planning_s=report.task_planning_s if report else 0.0,
        expansion_s=report.expansion_s if report else 0.0,
        search_s=report.search_s if report else 0.0, wall_s=wall_s, agents=agents,
        perception_error_mm=perception.error_mean_mm,
        perception_error_median_mm=perception.error_median_mm,
        perception_error_max_mm=perception.error_max_mm,
        perception_rejected=perception.rejected,
        perception_accepted_max_mm=perception.accepted_max_mm, final_stacks=final_stacks,
        moves=[domain.summarise(s.binding, s.agents) for s in report.stages] if report else [],
        expansions=[msgspec.to_builtins(e) for e in report.expansions] if report else [],
        alternatives=[msgspec.to_builtins(a) for a in report.alternatives] if report else [],
        paper=PAPER_TABLE_1.get(disks), message=message,
        mission_s=report.wall_s if report else 0.0, mode=mode, messages=messages,
        services=services or [], recording=recording)
