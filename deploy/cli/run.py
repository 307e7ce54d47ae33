"""``eaog run``: a mission with geometry in the loop, on the service stack or in process."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, get_args

import msgspec

from eaog.deploy.cli.args import budget, delay, disks, motion_scale, param, port, verb
from eaog.deploy.time_split import MissionTime
from eaog.protocol.messages import GoalVerification, Outcome
from eaog.services.tmp_interface import PlanAhead


def add_parser(verbs: Any) -> None:
    """``eaog run TASK``, its arguments in four groups (--help lists them so)."""
    run = verb(verbs, "run", "run a mission with geometry in the loop")
    _task_arguments(run.add_argument_group("the task"))
    _where_arguments(run.add_argument_group("where it runs"))
    _rule_arguments(run.add_argument_group("the mission's rules"))
    _shown_arguments(run.add_argument_group("what it shows"))
    run.set_defaults(func=execute, check=lambda args: check(run, args))


def _task_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("task", help="a task: a shipped graph (hanoi, habitat) or a graph file, "
                       "its scene (TASK.scene.toml) beside it or --scene")
    group.add_argument("--scene", type=Path, metavar="FILE",
                       help="the task's scene, any file whose [scene].task is the graph's task "
                       "(default TASK.scene.toml beside the graph); approved with the graph "
                       "when both are in one folder (`eaog graph approve GRAPH --scene FILE`)")
    group.add_argument("--param", action="append", type=param, default=[], metavar="NAME=INT",
                       help="set a graph parameter (repeatable; the graph's defaults otherwise)")
    group.add_argument("--disks", type=disks, help="Hanoi: shorthand for --param disks=N (1-12; "
                       "default 3)")
    group.add_argument("--seed", type=int, help="seed of IK restarts and planners (default 0; "
                       "with --connect, the running stack's)")


def _where_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--in-process", action="store_true",
                       help="the profile's services composed in this process over an "
                       "in-process network (default: the service stack, one process per "
                       "service over Zenoh)")
    group.add_argument("--connect", metavar="ENDPOINT",
                       help="run on the stack whose router is at ENDPOINT (default: bring one "
                       "up from --profile for this run and take it down after)")
    group.add_argument("--credentials", type=Path, metavar="FILE",
                       help="with --connect: the operator's USER:PASSWORD file (default "
                       "$EAOG_CREDENTIALS, else the one `eaog up` made for that endpoint)")
    group.add_argument("--tls-root-ca", type=Path, metavar="FILE",
                       help="with --connect to a tls/ endpoint: the stack's CA (default "
                       "$EAOG_TLS_ROOT_CA, else the one beside the credentials `eaog up` made)")
    group.add_argument("--port", type=port,
                       help="loopback port of the router of the stack brought up (default: "
                       "the --profile's; without --profile a free one, printed at start, so "
                       "that two runs on one machine do not collide)")
    group.add_argument("--profile", type=Path, metavar="FILE",
                       help="the stack's services: brought up, composed with --in-process, or "
                       "expected with --connect (default deploy/profiles/local.toml)")
    group.add_argument("--record", type=Path, metavar="FILE.mcap",
                       help="where the stack brought up records (default "
                       "recordings/TASK-PARAMS-sSEED-TIME.mcap; never overwritten); --in-process "
                       "records only when given")
    group.add_argument("--delay", action="append", type=delay, default=[],
                       metavar="SERVICE=SECONDS", help="in the stack brought up, put SERVICE "
                       "behind a loopback link that delays each direction this long, e.g. "
                       "--delay robot=1.0 (repeatable)")
    group.add_argument("--plan-ahead", choices=get_args(PlanAhead),
                       help="how far ahead of deciding the TMP Interface plans: next (the "
                       "stack's default) sends a hyper-arc's first choices to the planners "
                       "before deciding and plans the hyper-arcs named next while the robot "
                       "executes; hyperarc (the default in process) only the first; off asks "
                       "each motion when reached. The decisions are the same (for comparing)")
    group.add_argument("--motion-time-scale", type=motion_scale, metavar="S",
                       help="each motion takes S times its time at the robot's speed limits "
                       "(default 0: at once; 1: as the robot would, so that planning ahead "
                       "hides behind execution as it would on the robot)")


def _rule_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--unapproved", action="store_true",
                       help="run the graph though no approval in graphs/approvals.json matches "
                       "it as it is (development only: the report says so; `eaog graph "
                       "approve` records an approval)")
    group.add_argument("--budget", action="append", type=budget, default=[],
                       metavar="NAME=NUMBER",
                       help="a limit of the mission, over the graph's [task.budgets] "
                       "(repeatable): expansions, attempts_per_action, attempts, actions, "
                       "motion_planning_s, wall_s. One that runs out stops the mission safely "
                       f"between hyper-arcs (exit status {STOPPED_EXIT})")
    group.add_argument("--operator", nargs="?", const="expansion", metavar="KINDS",
                       help="operator mode: each expansion (KINDS: expansion, alternative, or "
                       "expansion,alternative) waits for a decision by `eaog approve` or the "
                       "console")
    group.add_argument("--decision-timeout", type=float, default=120.0, metavar="SECONDS",
                       help="with --operator: how long a decision waits for an operator")
    group.add_argument("--on-timeout", choices=("stop", "continue"), default="stop",
                       help="with --operator: what a decision nobody took in time becomes: "
                       "stop the mission safely, or continue within the budgets")
    group.add_argument("--console", nargs="?", type=port, const=0, metavar="PORT",
                       help="also bring up the operator console, a web page on 127.0.0.1:PORT "
                       "(default a free port; the run prints its URL): the live graph network, "
                       "the budgets, and the pending decisions of --operator with "
                       "approve/veto/stop buttons")
    group.add_argument("--disturb", type=Path, metavar="FILE",
                       help="a disturbance plan (TOML or JSON): objects moved after the K-th "
                       "look, misplaced at the start, grasps that slip, perception noise "
                       "(docs/disturbances.md); checked against the scene before anything runs")


def _shown_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--view", action="store_true",
                       help="serve the viewer's live Foxglove WebSocket on 127.0.0.1 (printed): "
                       "every user of this machine can connect to it, as Foxglove's protocol "
                       "has no authentication; without it the view is in the recording only")
    group.add_argument("--gui", action="store_true",
                       help="show the robot (needs --in-process and a display)")
    group.add_argument("--snapshots", type=Path, metavar="FILE.png",
                       help="a contact sheet of the head camera's view after each executed "
                       "hyper-arc (like the paper's Figure 3)")
    group.add_argument("--json", metavar="FILE", help="write the report as JSON to FILE ('-': "
                       "stdout, and nothing else there)")
    group.add_argument("--quiet", action="store_true", help="no progress lines")


#: ``eaog run``'s exit status for a mission that stopped safely before its goal (a budget
#: ran out, an operator said stop); 1 is a failed mission (infeasible, a fault, a final state
#: that disagrees), 2 an input refused (the task's files, its parameters or approval, a bad
#: profile), before anything started or by the stack's Task Planner.
STOPPED_EXIT = 3


def check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    from eaog.graphs.approval import NotApproved, verify
    from eaog.graphs.spec import resolve_graph
    from eaog.graphs.task import load_task
    from eaog.protocol.messages import Budgets, DecisionKind, OperatorMode, TimeoutPolicy
    from eaog.services.tmp_interface.preflight import check_task

    try:
        args.budgets = Budgets(**{name: int(v) if name not in ("motion_planning_s", "wall_s")
                                  else v for name, v in args.budget}) if args.budget else None
        args.operator_mode = None
        if args.operator is not None:
            kinds = [k.strip() for k in args.operator.split(",")]
            known = [k.value for k in DecisionKind]
            unknown = [k for k in kinds if k not in known]
            if unknown:
                parser.error(f"--operator {args.operator}: {', '.join(unknown)} is not a kind "
                             f"of decision (known: {', '.join(known)})")
            args.operator_mode = OperatorMode(kinds=[DecisionKind(k) for k in kinds],
                                              timeout_s=args.decision_timeout,
                                              on_timeout=TimeoutPolicy(args.on_timeout))
        elif args.decision_timeout != 120.0 or args.on_timeout != "stop":
            parser.error("--decision-timeout and --on-timeout need --operator")
    except ValueError as error:
        parser.error(str(error))

    params = dict(args.param)
    if args.disks is not None:
        params["disks"] = args.disks
    try:
        problems = check_task(resolve_graph(args.task), params, args.scene)
    except (FileNotFoundError, ValueError) as error:
        parser.error(str(error))
    if problems:  # the files' errors, and what the robot cannot do there: nothing started
        parser.exit(2, "".join(f"{p}\n" for p in problems) + f"eaog run: {args.task}: "
                    f"{len(problems)} problem(s) in the task's files; nothing was started\n")
    try:
        args.loaded = load_task(args.task, params, args.scene)
    except (FileNotFoundError, ValueError) as error:
        parser.error(str(error))
    if not (args.unapproved or args.connect):  # a running stack's planner has its own
        try:
            verify(args.loaded.graph, args.loaded.scene_file)
        except (NotApproved, ValueError) as error:
            parser.exit(2, f"eaog run: {error}; or run it unapproved (development) with "
                        "--unapproved; nothing was started\n")
    if args.in_process and args.connect:
        parser.error("--connect runs on a running stack; --in-process composes the profile's "
                     "services in this process: choose one")
    if args.delay and (args.connect or args.in_process):
        parser.error("--delay applies to a stack brought up for the run (the running "
                     "stack's links are its own; in one process there are none)")
    if args.connect and args.record:
        parser.error("with --connect the running stack records where it was told; --record "
                     "applies to a stack brought up for the run")
    if (args.credentials or args.tls_root_ca) and not args.connect:
        parser.error("--credentials and --tls-root-ca are for --connect (a stack brought up "
                     "for the run makes its own)")
    if args.port is not None and (args.connect or args.in_process):
        parser.error("--port is the router of a stack brought up for the run (not with "
                     "--connect or --in-process)")
    if args.console is not None and args.connect:
        parser.error("--console brings a console up with the stack of the run; a running "
                     "stack has its own (eaog up --set console=PORT)")
    if args.gui and not args.in_process:
        parser.error("--gui needs --in-process (the stack's robot has no display)")
    args.plan = None
    if args.disturb is not None:
        from eaog.services.disturb import load_plan

        if args.connect:
            parser.error("--disturb applies to a stack brought up for the run, or "
                         "--in-process (a running stack's robot was started as it was)")
        try:
            args.plan = load_plan(args.disturb)
            if args.plan is not None:
                args.plan.check(args.loaded.scene.objects, args.loaded.scene.fixtures)
        except ValueError as error:
            parser.error(str(error))


def execute(args: argparse.Namespace) -> int:
    from eaog.deploy.mission import StackError, StackFailed, run_task
    from eaog.deploy.profile import DEFAULT_PROFILE, ProfileError, load_profile, on_port
    from eaog.services.transport import TransportConfig

    progress = None if args.quiet or args.json == "-" else sys.stderr
    try:
        profile = load_profile(args.profile or DEFAULT_PROFILE)
        brought_up = not (args.connect or args.in_process or profile.router.external)
        if brought_up and (args.port is not None or args.profile is None):
            profile = on_port(profile, args.port)
            if progress is not None:
                print(f"eaog run: the stack's router listens on {profile.router.endpoint}",
                      file=progress, flush=True)
        transport = None
        if args.credentials or args.tls_root_ca:
            transport = TransportConfig(
                credentials=None if args.credentials is None else str(args.credentials),
                tls_root_ca=None if args.tls_root_ca is None else str(args.tls_root_ca))
        result = run_task(args.task, dict(args.loaded.params), args.seed,
                          in_process=args.in_process, connect=args.connect, profile=profile,
                          record=args.record, progress=progress, gui=args.gui,
                          snapshots=args.snapshots, transport=transport,
                          delays=dict(args.delay), plan_ahead=args.plan_ahead,
                          unapproved=args.unapproved, budgets=args.budgets,
                          console=args.console, operator=args.operator_mode,
                          disturb=args.plan, scene=args.scene, view=args.view,
                          motion_time_scale=args.motion_time_scale)
        if args.plan is not None:
            result = msgspec.structs.replace(result, disturbance_plan=args.plan.describe())
    except (StackError, StackFailed, ConnectionError) as error:
        print(f"eaog run: {error}", file=sys.stderr)
        return 1
    except ProfileError as error:
        print(f"eaog run: {error}", file=sys.stderr)
        return 2
    data = msgspec.to_builtins(result)
    if result.failure == "input":  # the cause first, not under the final state's checks
        print(f"eaog run: the stack refused the mission: {result.message}", file=sys.stderr)
    if args.json == "-":
        print(json.dumps(data))
    elif args.json:
        Path(args.json).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    if args.json != "-":
        print_summary(data)
    if result.success and result.final_state_ok:
        return 0
    if result.failure == "input":
        return 2
    return STOPPED_EXIT if result.stopped is not None else 1


def print_summary(r: dict[str, Any]) -> None:
    """The summary of a run, whatever the task: its verdict on ground truth, then how."""
    verdict = ("SUCCESS" if r["success"] and r["final_state_ok"]
               else "STOPPED" if r.get("stopped") else "FAILED")
    params = " ".join(f"{k}={v}" for k, v in r["params"].items())
    failed = [c for c in r["checks"] if not c["ok"]]
    rods = " ".join(f"{k}:{v}" for k, v in r.get("final_stacks", {}).items())
    print(f"{r['task']} {params} seed={r['seed']}: {verdict} ({len(r['checks'])} final checks "
          f"on ground truth, {len(failed)} failed" + (f"; rods {rods}" if rods else "") + ")")
    for c in r["checks"]:
        error = "" if c["error_mm"] is None else f" {c['error_mm']:.1f} mm"
        turn = "" if c["error_deg"] is None else f" {c['error_deg']:.1f} deg"
        if not c["ok"] or c["check"] == "restored":
            print(f"    {'ok  ' if c['ok'] else 'FAIL'} {c['object']} {c['check']}{error}{turn}"
                  + (f" ({c['detail']})" if c["detail"] else ""))
    optimum = "" if r.get("optimal_depth") is None else f" (optimum {r['optimal_depth']})"
    counts = [f"{len(r['moves'])} moves" if r.get("moves") else "",
              f"{r['actions_executed']} actions",
              f"{r['navigations']} navigations" if r["navigations"] else "",
              f"{r['device_cycles']} device cycles" if r["device_cycles"] else "",
              f"{r['handovers']} handovers", f"{len(r['alternatives'])} alternatives",
              f"{len(r['expansions'])} expansions"]
    print(f"  network depth {r['depth']}{optimum}, " + ", ".join(filter(None, counts)))
    _print_approval(r)
    _print_verification(r)
    _print_agents(r)
    print(f"  expansion {r['expansion_s']:.3f} s, search {r['search_s']:.3f} s, task planning "
          f"{r['task_planning_s']:.3f} s; planning in all {r['planning_total_s']:.2f} s "
          f"({r['planning_per_action_s']:.3f} s per action), wall {r['wall_s']:.1f} s")
    if r.get("time"):
        for line in msgspec.convert(r["time"], MissionTime).describe_all():
            print(f"  {line}")
    if r.get("waited"):
        print(f"  conflicts between robots: {len(r['waited'])} hyper-arc(s) held back while a "
              f"running one named their area, place or object "
              f"({', '.join(r['waited'][:6])}); claims on space: each robot's waiting above")
    _print_paper(r)
    if r["perception_detections"]:
        print(f"  perception: {r['perception_detections']} detections, error median "
              f"{r['perception_error_median_mm']:.1f} mm (max "
              f"{r['perception_error_max_mm']:.1f} mm); the KB's gate refused "
              f"{r['perception_rejected']}, {_taken_in(r)}")
    else:
        print("  perception: no detections of this task's objects")
    for a in r["alternatives"]:
        print(f"  alternative: graph {a['graph']} {a['hyperarc']} was {a['reason']}"
              + (f" ({a['detail'][:120]})" if a['detail'] else ""))
    for line in expansion_lines(r["expansions"]):
        print(f"  {line}")
    _print_recoveries(r)
    _print_stack(r)
    _print_disturbances(r)
    if r["message"]:
        print(f"  {r['message']}")


def expansion_lines(expansions: list[dict[str, Any]]) -> list[str]:
    """One line per run of expansions for the same reason: a network that keeps expanding
    for one cause (a pick that always leads into a dead end) says so once, with how often
    and after which graphs, instead of burying the first, different causes under it."""
    lines: list[str] = []
    k = 0
    while k < len(expansions):
        end = k
        while end + 1 < len(expansions) and \
                expansions[end + 1]["reason"] == expansions[k]["reason"]:
            end += 1
        first, last = expansions[k]["failed_graph"], expansions[end]["failed_graph"]
        if end == k:
            lines.append(f"expansion after graph {first}: {expansions[k]['reason']}")
        else:
            lines.append(f"expansions after graphs {first}-{last} ({end - k + 1}, all for "
                         f"one reason): {expansions[k]['reason']}")
        k = end + 1
    return lines


def _print_paper(r: dict[str, Any]) -> None:
    """The paper's figures for its benchmark, beside the run's (Table 1: Hanoi's mean
    figures at this size; Table 2: the Habitat lab's seconds per module)."""
    p = r.get("paper")
    if not p:
        return
    if "total_s" in p:
        print(f"  paper (Table 2): expansion {p['expansion_s']} s, search {p['search_s']} s, "
              f"right arm {p['right_arm_mp_s']} s, left arm {p['left_arm_mp_s']} s, base "
              f"{p['base_mp_s']} s: {p['total_s']} s in all")
    else:
        print(f"  paper (Table 1): depth {p['d']}, task planning {p['tp_s']} s, right arm "
              f"{p['right_mp_s']} s ({p['right_attempts']} attempts), left arm "
              f"{p['left_mp_s']} s ({p['left_attempts']} attempts)")


def _print_recoveries(r: dict[str, Any]) -> None:
    """The recovery graphs the graph file's [[recovery]] made for what was seen off its
    place, and how they ended."""
    for k in r.get("recoveries", []):
        seen = k["seen"]
        where = f" (at {seen['seen_at']})" if seen["seen_at"] not in ("", seen["place"]) else ""
        print(f"  recovery in graph {k['graph']} ({k['at']}): {seen['object']} seen "
              f"{seen['off_m'] * 1000:.0f} mm off {seen['place']}{where}: "
              + ("mended" if k["succeeded"] else "FAILED"))


def _taken_in(r: dict[str, Any]) -> str:
    """What perception changed in the world model (within 0.5 mm it only confirms it)."""
    worst = r["perception_accepted_max_mm"]
    if worst is None or worst != worst:  # NaN (None once through JSON)
        return "every other detection confirmed the belief (within the KB's 0.5 mm deadband)"
    return f"the worst it took in was {worst:.1f} mm off"


def _print_approval(r: dict[str, Any]) -> None:
    """The rules the mission ran by: the approved graph, its limits and the decisions."""
    if r["approval"]:
        print(f"  graph sha256 {r['graph_sha256'][:12]}…"
              + (f", scene {r['scene']} (sha256 {r['scene_sha256'][:12]}…)"
                 if r.get("scene") else "") + f", {r['approval']}")
    budgets = {k: v for k, v in (r.get("budgets") or {}).items() if v is not None}
    if budgets:
        print("  budgets: " + ", ".join(f"{k}={v:g}" for k, v in budgets.items()))
    for d in r.get("decisions", []):
        print(f"  decision {d['decision_id']} ({d['kind']}: {d['proposal']}): {d['verdict']} "
              f"by {d['by']}" + (f" ({d['note']})" if d["note"] else ""))
    stop = r.get("stopped")
    if stop:
        print(f"  STOPPED SAFELY ({stop['cause']}): {stop['detail']}")
        held = ", ".join(f"{o} in the {a}" for a, o in stop["held"].items()) or "nothing"
        print(f"    holding {held}; arms at their safe pose: "
              f"{', '.join(stop['retreated']) or 'none'}"
              + "".join(f"; {a} stayed: {why}" for a, why in stop["stayed"].items()))
        if stop["holds"]:
            print(f"    the active graph's states that held: {', '.join(stop['holds'])}")


def _print_verification(r: dict[str, Any]) -> None:
    """The Task Planner's look at the goal: what its success rests on, beside the
    ground truth's checks."""
    if r.get("verification") is not None:
        look = msgspec.convert(r["verification"], GoalVerification)
        print(f"  {'' if look.outcome is Outcome.SUCCEEDED else 'NOT VERIFIED: '}"
              f"{look.describe()} ({look.wall_s:.1f} s, KB revision {look.kb_revision})")


def _print_agents(r: dict[str, Any]) -> None:
    for agent, m in r["agents"].items():
        motions = m.get("motions_executed", 0)
        per = f" ({m['mp_attempts'] / motions:.2f} a motion)" if motions else ""
        unasked = m.get("mp_unasked", 0)
        ahead = (f"; {unasked} planned ahead for hyper-arcs not asked after all "
                 f"({m.get('mp_unasked_s', 0.0):.2f} s)") if unasked else ""
        moving = f", {m['motion_s']:.1f} s of motion at its speed limits" if motions else ""
        print(f"  {agent}: motion planning {m['mp_time_s']:.2f} s, {m['mp_attempts']} attempts, "
              f"{m['mp_failures']} failures, {motions} motions executed{per}{moving}{ahead}")


def _print_stack(r: dict[str, Any]) -> None:
    """Where the run's services ran, and the message account of a recorded run."""
    if r["mode"] == "stack":
        print(f"  stack: {len(r['services'])} service processes ("
              + ", ".join(f"{s['name']} {s['pid']}" for s in r["services"]) + ")")
    else:
        print(f"  in process: {len(r['services'])} services composed")
    if r["messages"] is not None:
        m = r["messages"]
        verdict = "all recorded" if m["sent"] == m["recorded"] else "MISMATCH"
        print(f"  messages: {m['sent']} sent, {m['recorded']} recorded ({verdict}) -> "
              f"{r['recording']}")
        for key, (sent, recorded) in list(m.get("differing", {}).items())[:8]:
            print(f"    {key}: {sent} sent, {recorded} recorded")


def _print_disturbances(r: dict[str, Any]) -> None:
    """What the run was disturbed with, what the simulator applied, and what noticed it."""
    for line in r.get("disturbance_plan", []):
        print(f"  disturbance planned: {line}")
    for d in r.get("disturbances", []):
        print(f"  disturbance applied {d['when']}: {d['detail']}")
    if r.get("disturbance_plan") or r.get("relocated"):
        print(f"  the KB moved {r.get('relocated', 0)} objects past its gate (two agreeing "
              "frames)")
