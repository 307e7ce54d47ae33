"""``eaog bench multi``: the same task with one robot and with two, on the stack, in one run.

Each seed runs the task in the one-robot scene and in the two-robot scene, in turn, with
motions taking their time at the robots' speed limits (``--motion-time-scale``, default 1,
or nothing hides and no two motions overlap): success on the ground truth, the makespan (the
mission's time), how long two robots were executing at once, each robot's share of the
mission spent executing, and collisions between robots (an execution the driver stopped at
another robot's link, ``ROBOT:LINK`` in its answer, read from the recording: a drive out of
the other's way counts too). Conflicts and how they were resolved: hyper-arcs the Task
Planner held back for the space a running one named, hyper-arcs whose robot waited for
another robot's space (a claim's wait, or another robot getting out of its way: how many, how
long), hyper-arcs put off for room (``no_room``: tried again later) and drives out of another
robot's way (``make_way``), the last three read from the recording.
The ratio of the median makespans is the
figure the two-robot issue sets a goal for (two robots in at most 0.6 of one's time). Writes
``multi.json`` and ``multi.md``.
"""

from __future__ import annotations

import json
import statistics
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from eaog.deploy.report import TaskRun
from eaog.protocol.messages import FailureReason
from eaog.services.pr2.others import names_a_robot


def inter_robot_collisions(acks: Iterable[Any], robots: list[str]) -> int:
    """Executions a driver stopped at another robot's link (``ROBOT:LINK`` in its answer):
    every one, of a hyper-arc or of a drive out of the other's way, each id once."""
    stopped = {a.request_id for a in acks if a.reason is FailureReason.EXECUTION_COLLISION
               and names_a_robot(a.detail, robots)}
    return len(stopped)


def resolutions(messages: Iterable[Any]) -> dict[str, float]:
    """How a mission's conflicts between robots were resolved, from its recorded hyper-arc
    answers and execute requests (each id once): hyper-arcs whose robot waited for another
    robot's space and their seconds,
    hyper-arcs put off for room, drives out of another robot's way (``ID/way/xK``)."""
    from eaog.protocol.messages import ActionResult, ExecuteRequest

    messages = list(messages)  # read twice: a recording's messages come as a generator
    answers = {m.request_id: m for m in messages if isinstance(m, ActionResult)}
    ways = {m.request_id.rpartition("/way/")[0] for m in messages
            if isinstance(m, ExecuteRequest) and "/way/" in m.request_id}
    return {"waited_for_space": sum(1 for a in answers.values() if a.waited_s > 0),
            "waited_for_space_s": sum(a.waited_s for a in answers.values()),
            "put_off_for_room": sum(1 for a in answers.values()
                                    if a.reason is FailureReason.NO_ROOM),
            "made_way": len(ways)}


def recorded_resolutions(record: Path) -> dict[str, float]:
    from eaog.protocol import keys
    from eaog.services.recorder import open_recording

    return resolutions(m.message for m in open_recording(record).decoded(
        (keys.ACTION.replies, keys.EXECUTE.requests)))


def recorded_acks(record: Path) -> list[Any]:
    """Every driver's answer to an execution, as recorded."""
    from eaog.protocol import keys
    from eaog.services.recorder import open_recording
    return [m.message for m in open_recording(record).decoded((keys.EXECUTE.replies,))]


def _row(label: str, seed: int, run: TaskRun, robots: list[str], record: Path
         ) -> dict[str, Any]:
    time = run.time
    return {"robots": label, "seed": seed, "ok": run.success and run.final_state_ok,
            "makespan_s": run.mission_s, "wall_s": run.wall_s,
            "actions": run.actions_executed,
            "moving_together_s": time.moving_together_s if time is not None else 0.0,
            "executing_share": {rid: parts.executing_s / parts.mission_s
                                for rid, parts in (time.by_robot.items() if time else ())
                                if parts.mission_s > 0},
            "inter_robot_collisions": inter_robot_collisions(recorded_acks(record), robots),
            "waited": len(run.waited), **recorded_resolutions(record)}


def multi(task: str, one: Path | None, two: Path | None, seeds: list[int], scale: float,
          out: Path, params: dict[str, int] | None = None) -> int:
    """Run the bench (see the module docstring); 0 when every mission succeeded with no
    collision between robots, 1 otherwise. ``one``/``two``: None for the graph's own
    scene and the ``.two.scene.toml`` beside it."""
    from eaog.deploy.mission import run_task
    from eaog.graphs.task import load_task

    own = load_task(task, params).scene_file
    scenes = {"one": one or own,
              "two": two or own.with_name(own.name.replace(".scene.toml", ".two.scene.toml"))}
    robots = {label: [r.id for r in load_task(task, params, scene).scene.robots]
              for label, scene in scenes.items()}
    rows: list[dict[str, Any]] = []
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as folder:
        for seed in seeds:
            for label, scene in scenes.items():
                record = Path(folder) / f"{task}-{label}-{seed}.mcap"
                run = run_task(task, params, seed=seed, scene=scene, progress=None,
                               motion_time_scale=scale, record=record)
                rows.append(_row(label, seed, run, robots[label], record))
    median = {label: statistics.median(r["makespan_s"] for r in rows if r["robots"] == label)
              for label in scenes}
    shown = ", ".join(f"{k}={v}" for k, v in load_task(task, params).params.items())
    summary = {"task": task, "parameters": dict(load_task(task, params).params),
               "scenes": {k: str(v) for k, v in scenes.items()},
               "seeds": seeds, "motion_time_scale": scale, "median_makespan_s": median,
               "makespan_ratio": median["two"] / median["one"] if median["one"] else None,
               "all_ok": all(r["ok"] for r in rows),
               "inter_robot_collisions": sum(r["inter_robot_collisions"] for r in rows)}
    (out / "multi.json").write_text(json.dumps({"summary": summary, "runs": rows}, indent=1),
                                    encoding="utf-8")
    lines = [f"# {task} ({shown}): one robot and two, motion time scale {scale:g}, seeds "
             f"{', '.join(map(str, seeds))}", "",
             "| robots | seed | ok | makespan [s] | executing at once [s] | executing share per "
             "robot | held back | waited for space | put off for room | made way | collisions "
             "between robots |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        share = ", ".join(f"{k} {v:.0%}" for k, v in r["executing_share"].items()) or "—"
        lines.append(f"| {r['robots']} | {r['seed']} | {'yes' if r['ok'] else 'NO'} | "
                     f"{r['makespan_s']:.1f} | {r['moving_together_s']:.1f} | {share} | "
                     f"{r['waited']} | {r['waited_for_space']} ({r['waited_for_space_s']:.0f} s) | "
                     f"{r['put_off_for_room']} | {r['made_way']} | "
                     f"{r['inter_robot_collisions']} |")
    ratio = summary["makespan_ratio"]
    lines += ["", f"Median makespan: one robot {median['one']:.1f} s, two {median['two']:.1f} s"
              + (f" (ratio {ratio:.2f}; the goal: at most 0.6)" if ratio is not None else "")]
    (out / "multi.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    print(f"wrote {out / 'multi.json'} and {out / 'multi.md'}")
    return 0 if summary["all_ok"] and summary["inter_robot_collisions"] == 0 else 1
