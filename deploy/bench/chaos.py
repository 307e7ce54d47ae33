"""``eaog bench chaos``: missions on the stack under random faults at random moments.

Each mission (Hanoi and Habitat in turn, each on a stack of its own) gets one fault of a kind
taken in turn — a process SIGKILLed, a service SIGSTOPped for 1-60 s, the router SIGKILLed,
a service behind a link of 0-1 s one way — and, on top, one or two SIGKILLs of the recorder,
in one mission of three grasps that slip (p = 0.1), and with ``--move M`` in another of three
an object pushed M metres after a look (the robustness bench's draw): the world moving and the
processes failing in one mission. Process and moment are drawn from the bench's seed; the
moments fall within the mission as long as its undisturbed control took.

Every mission is judged against its control (the same task, seed and disturbances, no
fault) on what a fault must never cost: success on the robot's ground truth, a *wrong*
final state (success claimed on a ground truth that is not the goal), a command executed
twice (a request id answered twice differently), a message lost (``sent - recorded``
plus what is missing from the publishers' sequences in the recording), a decision changed
(depth, actions or expansions other than the control's), and the time it added.
"""

from __future__ import annotations

import random
import statistics
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Final

from eaog.deploy.bench import pictures, write_results
from eaog.deploy.bench.faults import FaultStep, MissionFigures, mission, targets_of
from eaog.deploy.bench.robustness import movable_objects, plan_for
from eaog.deploy.profile import ROUTER
from eaog.services.disturb import DisturbancePlan, Slip, encode_plan

#: The tasks missions take in turn: small enough that 30 missions fit a bench run.
TASKS: Final = (("hanoi", {"disks": 4}), ("habitat", {"samples": 2, "glassware": 1}))
KINDS: Final = ("kill", "stop", "router", "delay")
RECORDER: Final = "recorder"
#: The longest a SIGSTOP holds (the issue's 1-60 s) and link delay one way.
_HOLD_S: Final = (1.0, 60.0)
_DELAY_S: Final = 1.0
SLIP_P: Final = 0.1
#: The push of ``--move`` comes after one of the first looks of this many (every task's
#: control looks more often).
MOVE_LOOKS: Final = 10


@dataclass
class ChaosRow:
    """One mission under chaos, with its control's figures beside."""

    mission: int
    task: str
    kind: str
    faults: str
    #: The world's own disturbance besides the faults: "", "slips" or "move 5 cm".
    disturbance: str
    figures: MissionFigures
    control_mission_s: float
    lost: int
    wrong: bool
    decision_changed: bool
    extra_s: float


def _plan(index: int, rng: random.Random, task: str, params: dict[str, int],
          span_s: float) -> tuple[str, list[FaultStep], tuple[str, float] | None]:
    """Mission ``index``'s fault kind, steps (moments within ``span_s`` of its first
    decision) and link delay."""
    kind = KINDS[index % len(KINDS)]
    processes = [p for p in targets_of(task, params) if p not in (ROUTER, RECORDER)]

    def moment() -> float:
        return rng.uniform(0.05, 0.9) * span_s

    steps = [FaultStep("kill", RECORDER, after=1, at_s=moment())
             for _ in range(rng.randint(1, 2))]
    delay = None
    if kind == "kill":
        steps.append(FaultStep("kill", rng.choice(processes), after=1, at_s=moment()))
    elif kind == "stop":
        steps.append(FaultStep("stop", rng.choice(processes), after=1, at_s=moment(),
                               hold_s=rng.uniform(*_HOLD_S)))
    elif kind == "router":
        steps.append(FaultStep("kill", ROUTER, after=1, at_s=moment()))
    else:
        delay = (rng.choice(processes), round(rng.uniform(0.0, _DELAY_S), 2))
    return kind, steps, delay


def _disturbances(folder: Path, seed: int, move_m: float) -> dict[tuple[str, str], Path]:
    """The plan files of the world's disturbances, by (task, name): slips for every task,
    and with ``move_m`` a push of one of its objects."""
    files: dict[tuple[str, str], Path] = {}
    for task, params in TASKS:
        slip = folder / f"slip-{task}.json"
        slip.write_bytes(encode_plan(DisturbancePlan(seed=seed,
                                                     disturbance=[Slip(p=SLIP_P)])))
        files[(task, "slips")] = slip
        if move_m > 0:
            move = folder / f"move-{task}.json"
            move.write_bytes(encode_plan(plan_for("move", move_m, seed,
                                                  movable_objects(task, params), MOVE_LOOKS)))
            files[(task, f"move {move_m * 100:g} cm")] = move
    return files


def chaos(missions: int, seed: int, out: Path, move_m: float = 0.0) -> int:
    """``missions`` missions under random faults; ``chaos.{json,md,png}`` in ``out``. Exit
    code 0 when nothing was lost, duplicated or wrong."""
    rng = random.Random(f"chaos/{seed}")
    folder = out / "chaos"
    folder.mkdir(parents=True, exist_ok=True)
    plans = _disturbances(folder, seed, move_m)
    controls: dict[tuple[str, str], MissionFigures] = {}
    rows: list[ChaosRow] = []
    for index in range(missions):
        task, params = TASKS[index % len(TASKS)]
        name = {2: "slips", 1: f"move {move_m * 100:g} cm" if move_m > 0 else ""}.get(
            index % 3, "")
        disturb = plans.get((task, name))
        if (task, name) not in controls:
            controls[(task, name)] = control = mission(
                folder, f"control-{task}{'-' + name.replace(' ', '') if name else ''}", task,
                params, seed, disturb=disturb)
            print(f"control {task}{' with ' + name if name else ''}: "
                  f"{'success' if control.success else 'FAILED'}, mission "
                  f"{control.mission_s:.1f} s, depth {control.depth}, {control.actions} "
                  "actions", flush=True)
        control = controls[(task, name)]
        kind, steps, delay = _plan(index, rng, task, params, control.mission_s)
        figures = mission(folder, f"mission-{index:02d}", task, params, seed, steps, delay,
                          disturb)
        lost = max(figures.sent - figures.recorded, 0) + figures.gaps
        rows.append(ChaosRow(
            index, task, kind, ", ".join(_step_text(s) for s in steps)
            + (f", delay {delay[0]}={delay[1]:g} s" if delay else ""), name, figures,
            control.mission_s, lost, figures.success and not figures.final_state_ok,
            (figures.depth, figures.actions, figures.expansions)
            != (control.depth, control.actions, control.expansions),
            figures.mission_s - control.mission_s))
        print(_line(rows[-1]), flush=True)
        _write(rows, missions, seed, move_m, out)
    return 0 if all(_clean(r) for r in rows) else 1


def _worst_hang(rows: list[ChaosRow]) -> str:
    hangs = [h for r in rows for h in r.figures.hangs_s]
    if not hangs:
        return "-"
    return "not back" if min(hangs) < 0 else f"{max(hangs):.1f}"


def _step_text(step: FaultStep) -> str:
    hold = f" {step.hold_s:.0f} s" if step.kind == "stop" else ""
    return f"{step.kind}{hold} {step.target} at +{step.at_s:.1f} s"


def _clean(row: ChaosRow) -> bool:
    return (row.figures.final_state_ok and row.figures.success and not row.lost
            and not row.wrong and row.figures.differing_answers == 0
            and row.figures.unclean_ends == 0)


def _line(row: ChaosRow) -> str:
    f = row.figures
    return (f"mission {row.mission} {row.task} [{row.faults}"
            f"{', ' + row.disturbance if row.disturbance else ''}]: "
            f"{'success' if f.success else 'FAILED'}"
            f"{'' if f.final_state_ok else ' (ground truth WRONG)'}, {row.extra_s:+.1f} s, "
            f"{f.restarts} restarts, lost {row.lost}, differing {f.differing_answers}"
            f"{', decision changed' if row.decision_changed else ''}"
            + (f"; {f.detail}" if f.detail else ""))


def _write(rows: list[ChaosRow], missions: int, seed: int, move_m: float, out: Path) -> None:
    moved = (f", and an object pushed {move_m * 100:g} cm after one of its first "
             f"{MOVE_LOOKS} looks in another of three (the same push in its control)"
             if move_m > 0 else "")
    preamble = (
        f"`eaog bench chaos --missions {missions} --seed {seed}"
        f"{f' --move {move_m:g}' if move_m > 0 else ''}`: {len(rows)} missions on "
        "the service stack, Hanoi (4 disks) and Habitat (2 samples, 1 glassware) in turn, "
        "each on a stack of its own with one fault of the kind in turn (SIGKILL of a random "
        "process; SIGSTOP of one for 1-60 s, then SIGCONT; SIGKILL of the router; one "
        "service behind a 0-1 s link), one or two SIGKILLs of the recorder on top, and "
        f"grasps that slip (p = {SLIP_P:g}) in one mission of three{moved}; moments at random "
        "within the undisturbed mission's span. *Lost*: sent - recorded plus the messages "
        "missing from their publishers' sequences in the recording. *Wrong*: success "
        "claimed on a wrong ground truth. *Decision changed*: depth, actions or expansions "
        "other than the control's. *Unclean ends*: processes that did not exit 0 when the "
        "stack stopped, or were left running. *Extra*: mission time beyond the control's "
        "(same run; single missions spread by a few seconds). *Hung to ready again*: from "
        "the SIGSTOP to the supervisor's line that the restarted process is ready.")
    table = ["| kind | missions | success on ground truth | wrong | duplicated | lost "
             "| decisions changed | unclean ends | extra [s], median | extra [s], max "
             "| hung to ready again [s], max |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind in (*KINDS, "all"):
        chosen = [r for r in rows if kind in ("all", r.kind)]
        if not chosen:
            continue
        extra = [r.extra_s for r in chosen]
        table.append(
            f"| {kind} | {len(chosen)} | "
            f"{sum(r.figures.success and r.figures.final_state_ok for r in chosen)} | "
            f"{sum(r.wrong for r in chosen)} | "
            f"{sum(r.figures.differing_answers for r in chosen)} | "
            f"{sum(r.lost for r in chosen)} | {sum(r.decision_changed for r in chosen)} | "
            f"{sum(r.figures.unclean_ends for r in chosen)} | "
            f"{statistics.median(extra):+.1f} | {max(extra):+.1f} | "
            f"{_worst_hang(chosen)} |")
    kills = sum(r.figures.faults_done.count(RECORDER) for r in rows)
    table += ["", f"Recorder kills: {kills}; messages lost over them: "
              f"{sum(r.lost for r in rows)}.", "",
              "| # | task | faults | mission | extra [s] | restarts | lost | detail |",
              "|---|---|---|---|---|---|---|---|"]
    table += [f"| {r.mission} | {r.task} | {r.faults}"
              f"{', ' + r.disturbance if r.disturbance else ''} | "
              f"{'success' if r.figures.success else 'FAILED'}"
              f"{'' if r.figures.final_state_ok else ' (WRONG)'} | {r.extra_s:+.1f} | "
              f"{r.figures.restarts} | {r.lost} | {r.figures.detail[:120]} |" for r in rows]
    write_results(out, "chaos", [asdict(r) for r in rows], preamble, table)
    _plot(out / "chaos.png", rows)


def _plot(path: Path, rows: list[ChaosRow]) -> None:
    """Extra mission time per mission, by fault kind; a mission that was not clean in red."""
    plt = pictures.pyplot()
    if plt is None:
        return
    figure, axes = plt.subplots(figsize=(8.5, 4.2))
    for position, kind in enumerate(KINDS):
        chosen = [r for r in rows if r.kind == kind]
        axes.scatter([position + 0.1 * (i % 5 - 2) for i in range(len(chosen))],
                     [r.extra_s for r in chosen],
                     c=["tab:blue" if _clean(r) else "tab:red" for r in chosen], s=18)
    axes.axhline(0.0, color="tab:grey", linewidth=0.8)
    axes.set_xticks(range(len(KINDS)), list(KINDS))
    axes.set_ylabel("extra mission time [s]")
    axes.set_title(f"{len(rows)} missions under chaos, each with recorder kills on top "
                   "(red: failed, wrong, lost or duplicated)", fontsize="small")
    axes.grid(axis="y", alpha=0.3)
    pictures.save(plt, figure, path)
