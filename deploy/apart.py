"""Robots apart: each robot's driver and motion planners on a host of its own, behind a
router of its own, and the stack (Task Planner, TMP Interface, knowledge base, world,
devices, perception, recorder) on a third, all on this machine in network namespaces.

A habitat's robots are not one computer: each carries its own, reached over a link of its
own that may be slow. Here the stack's namespace is joined to each robot's by a veth pair
(a star), and a robot's link may be given a one-way delay (the delay proxy, in the robot's
namespace, between its router and the stack's):

- the **stack** namespace: ``eaog up --set robots=none`` (deploy/profiles/local.toml); its
  router listens on loopback and on each robot's veth, and admits each robot's router as
  ``link_ROBOT``, for what that robot's services may do together and nothing more;
- one namespace per **robot**: ``eaog up --profile deploy/profiles/robot.toml --set
  robots=ROBOT``, its router joined to the stack's with the link's credentials;
- the operator's ``eaog run --connect`` in the stack's namespace, and its report.

The stack's router marks a delayed robot's veth a slow link (``--slow-link``: what it
forwards there is dropped, not queued, when the link is congested). The robot's router
reaches the stack through the delay proxy on its own loopback, which it does not mark:
its own services' traffic goes over loopback too.

    sudo .venv/bin/eaog apart habitat2 --scene graphs/habitat2.two.scene.toml --delay pr2=0.5

Root is needed to make the namespaces (``twohost.unavailable`` says why not).
"""

from __future__ import annotations

import json
import random
import secrets
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Final

from eaog.deploy.children import Child
from eaog.deploy.profile import DEFAULT_PROFILE, link_identity
from eaog.deploy.twohost import delete_namespace, make_namespaces

ROBOT_PROFILE: Final = DEFAULT_PROFILE.parent / "robot.toml"
#: The delay proxy's port in a robot's namespace (nothing else listens there).
_LINK_PORT: Final = 17447
#: Longest a side may take to come up, and a mission to end.
_UP_S: Final = 300.0
_MISSION_S: Final = 3600.0


class Star:
    """The stack's namespace and one per robot, each joined to the stack's by a veth pair
    of its own; everything in them is killed and they are deleted on exit."""

    def __init__(self, robots: Sequence[str]) -> None:
        tag = secrets.token_hex(3)
        self.stack = f"eaog-s-{tag}"
        self.robots = {r: f"eaog-r{k}-{tag}" for k, r in enumerate(robots)}
        subnets = random.sample(range(256), len(robots))
        #: Each robot's link: (the stack's end, the robot's end) interfaces and addresses.
        self.links = {r: ((f"vs{k}-{tag}", f"10.78.{subnets[k]}.1"),
                          (f"vr{k}-{tag}", f"10.78.{subnets[k]}.2"))
                      for k, r in enumerate(robots)}

    def __enter__(self) -> Star:
        make_namespaces((self.stack, *self.robots.values()), [
            ((self.stack, *stack_end), (self.robots[robot], *robot_end))
            for robot, (stack_end, robot_end) in self.links.items()])
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for ns in (*self.robots.values(), self.stack):
            delete_namespace(ns)

    def argv(self, ns: str, argv: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", ns, *argv]


@dataclass
class ApartRun:
    """One mission with each robot on a host of its own."""

    task: str
    delays_s: dict[str, float]
    success: bool
    final_state_ok: bool
    wall_s: float
    mission_s: float
    sent: int
    recorded: int
    report: dict[str, object]
    detail: str = ""


def mission(task: str, scene: Path | None, params: Mapping[str, int], delays_s: Mapping[str, float],
            robots: Sequence[str], out: Path, *, seed: int = 0, motion_time_scale: float = 0.0,
            log: IO[str] | None = sys.stderr) -> ApartRun:
    """One mission of ``task`` (its ``scene``, ``params``) on the stack's host, each of
    ``robots`` on its own, robot R's link ``delays_s[R]`` slow each way."""
    out = out.resolve()
    if out.exists() and any(out.iterdir()) and not (out / "apart.json").exists():
        raise ValueError(f"{out} holds files that are not an earlier `eaog apart` run's: "
                         "give an empty or new folder")
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    cli = [sys.executable, "-m", "eaog.deploy.cli"]
    # Access and state folders are per endpoint: ports of this run's own keep them apart.
    port = random.randrange(20000, 60000, 8)
    stack_ep = f"tcp/127.0.0.1:{port}"
    access = out / "stack-access"
    report_path = out / "report.json"
    scene_arg = "" if scene is None else str(scene.resolve())
    shared = ["--set", f"task={task}", "--set", f"scene={scene_arg}",
              "--set", "params=" + ",".join(f"{k}={v}" for k, v in params.items())]
    children: list[Child] = []
    start: float | None = None
    detail = ""
    with Star(robots) as star:
        try:
            listen = [arg for r in robots
                      for arg in ("--listen", f"tcp/{star.links[r][0][1]}:{port}")]
            slow = [arg for r in robots if delays_s.get(r, 0.0) > 0
                    for arg in ("--slow-link", star.links[r][0][0])]
            stack = Child("stack", star.argv(star.stack, [
                *cli, "up", "--listen", stack_ep, *listen, *slow, "--access", str(access),
                *shared, "--set", "robots=none", "--set", f"seed={seed}",
                "--set", f"motion_time_scale={motion_time_scale:g}",
                "--set", f"record={out / 'stack.mcap'}"]), log)
            children.append(stack)
            # The TMP Interface waits for the robots' drivers: they start once the router is.
            stack.wait_for(r"\[supervisor\] router ready", _UP_S)
            sides = []
            for k, robot in enumerate(robots):
                ns = star.robots[robot]
                target = f"{star.links[robot][0][1]}:{port}"
                delay = delays_s.get(robot, 0.0)
                link = f"tcp/{target}"
                if delay > 0:
                    proxy = Child(f"link-{robot}", star.argv(ns, [
                        sys.executable, "-m", "eaog.deploy.delay_proxy", "--listen",
                        f"127.0.0.1:{_LINK_PORT}", "--target", target,
                        "--delay", f"{delay:g}"]), log)
                    children.append(proxy)
                    proxy.wait_for(r"delay proxy ready", _UP_S)
                    link = f"tcp/127.0.0.1:{_LINK_PORT}"
                side = Child(robot, star.argv(ns, [
                    *cli, "up", "--profile", str(ROBOT_PROFILE),
                    "--listen", f"tcp/127.0.0.1:{port + 2 + 2 * k}",
                    *shared,
                    "--set", f"robots={robot}", "--set", f"link={link}",
                    "--set", f"link_credentials={access / 'identities' / link_identity(robot)}"
                    ]), log)
                children.append(side)
                sides.append(side)
            for side in (*sides, stack):
                side.wait_for(r"\[supervisor\] stack up", _UP_S)
            start = time.monotonic()
            run = Child("operator", star.argv(star.stack, [
                *cli, "run", task, *(("--scene", scene_arg) if scene_arg else ()),
                *(a for k, v in params.items() for a in ("--param", f"{k}={v}")),
                "--connect", stack_ep, "--credentials",
                str(access / "identities" / "operator"), "--json", str(report_path)]), log)
            children.append(run)
            for _ in run.until(None, _MISSION_S):
                pass
        except RuntimeError as exc:
            detail = str(exc)
        finally:
            wall_s = 0.0 if start is None else time.monotonic() - start
            for child in reversed(children):
                child.stop()
    return _result(task, delays_s, out, report_path, wall_s, detail)


def _result(task: str, delays_s: Mapping[str, float], out: Path, report_path: Path,
            wall_s: float, detail: str) -> ApartRun:
    """The run's figures from the operator's report, also written to ``apart.json``."""
    report: dict[str, object] = (json.loads(report_path.read_text(encoding="utf-8"))
                                 if report_path.exists() else {})
    messages = report.get("messages") or {}
    assert isinstance(messages, dict)
    mission_s = report.get("mission_s", 0.0)
    result = ApartRun(task, dict(delays_s), bool(report.get("success")),
                      bool(report.get("final_state_ok")), wall_s,
                      float(mission_s) if isinstance(mission_s, (int, float)) else 0.0,
                      int(messages.get("sent", 0)), int(messages.get("recorded", 0)), report,
                      detail or ("" if report else "no report"))
    (out / "apart.json").write_text(json.dumps(asdict(result), indent=2) + "\n",
                                    encoding="utf-8")
    return result


def summary(run: ApartRun) -> str:
    """What ``eaog apart`` prints."""
    links = ", ".join(f"{r} {s:g} s" for r, s in run.delays_s.items() if s > 0) or "none slow"
    lines = [f"{run.task}, each robot on a host of its own (links delayed: {links}): "
             + ("SUCCESS" if run.success and run.final_state_ok else "FAILED"),
             f"  mission {run.mission_s:.1f} s, the operator's run {run.wall_s:.1f} s",
             f"  messages: {run.sent} sent, {run.recorded} recorded on the stack's host"]
    split = run.report.get("time")
    if isinstance(split, dict):
        for rid, own in (split.get("by_robot") or {}).items():
            lines.append(f"  robot {rid}: executing {own['executing_s']:.1f} s, waiting "
                         f"{own['waiting_s']:.1f} s of {own['mission_s']:.1f} s")
        lines.append(f"  robots executing at the same time: "
                     f"{split.get('moving_together_s', 0.0):.1f} s")
    if run.detail:
        lines.append(f"  {run.detail}")
    return "\n".join(lines)
