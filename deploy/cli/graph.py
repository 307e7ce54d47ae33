"""``eaog graph check|render``: validate graph files, draw them for review."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from eaog.deploy.cli.args import param, print_problems, verb

if TYPE_CHECKING:
    from eaog.graphs.spec import Diagnostic


def add_parser(verbs: Any) -> None:
    graph = verb(verbs, "graph", "check and draw graph files")
    actions = graph.add_subparsers(dest="graph_verb", required=True, metavar="ACTION")
    check = verb(actions, "check", "validate graph files; FILE:LINE: on errors")
    check.add_argument("paths", nargs="+", metavar="PATH",
                       help="graph files, or folders searched for *.toml")
    check.set_defaults(func=run_check)
    render = verb(actions, "render", "draw a graph file for review")
    render.add_argument("path", metavar="FILE")
    render.add_argument("-o", "--output", required=True, type=Path,
                        help="picture to write: .svg, .png, .pdf (Graphviz), .dot or .mmd")
    render.add_argument("--format", choices=("svg", "png", "pdf", "dot", "mmd"),
                        help="override the format the suffix implies")
    render.add_argument("--param", action="append", type=param, default=[],
                        metavar="NAME=INT", help="set a graph parameter (repeatable)")
    render.set_defaults(func=run_render)
    approve = verb(actions, "approve", "record an expert's approval of a graph and its scene "
                   "as they are (after `eaog graph check` passes); the Task Planner runs only "
                   "approved graphs")
    approve.add_argument("path", metavar="FILE", type=Path, help="the graph file")
    approve.add_argument("--scene", type=Path, metavar="FILE",
                         help="its scene (default: NAME.scene.toml beside it, if any), in "
                         "the same folder: approvals are kept beside the files they approve; "
                         "`eaog run GRAPH --scene FILE` runs that pair")
    approve.add_argument("--by", required=True, metavar="NAME", help="who approves")
    approve.set_defaults(func=run_approve)


def run_check(args: argparse.Namespace) -> int:
    from eaog.graphs.approval import APPROVALS_FILE, read_approvals, scene_of
    from eaog.graphs.check import is_robot_file

    files: list[Path] = []
    for raw in args.paths:
        path = Path(raw)
        if path.is_dir():
            files.extend(sorted(path.rglob("*.toml")))
        else:
            files.append(path)
            # A graph named alone is checked with the scene it runs in (NAME.scene.toml
            # beside it): a scene's mistake would otherwise surface once the stack ran it.
            scene = None if path.name.endswith(".scene.toml") or not path.is_file() or \
                is_robot_file(path) else scene_of(path)
            if scene is not None and scene not in files:
                files.append(scene)
    if not files:
        print("eaog graph check: no graph files (*.toml) found in "
              + ", ".join(args.paths), file=sys.stderr)
        return 2
    failed = 0
    for path in files:
        if path.name == APPROVALS_FILE:  # not a graph: its graphs' approvals
            try:
                count = len(read_approvals(path).approvals)
            except ValueError as error:
                print(error, file=sys.stderr)
                failed += 1
            else:
                print(f"{path}: ok ({count} approvals)")
            continue
        if print_problems(_problems(path)):
            failed += 1
        else:
            print(f"{path}: ok{_approval_status(path)}")
    if failed:
        print(f"{failed} of {len(files)} graph file(s) invalid", file=sys.stderr)
    return 1 if failed else 0


def _problems(path: Path) -> list[Diagnostic]:
    """A graph or scene file's problems; a scene's also what the skills cannot do there."""
    from eaog.graphs.check import check_file
    from eaog.services.tmp_interface.preflight import unfit

    problems = check_file(path)
    if not problems and path.name.endswith(".scene.toml"):
        problems = unfit(path)
    return problems


def _approval_status(path: Path) -> str:
    """How a graph that checks stands with its folder's approvals (scenes go with theirs)."""
    from eaog.graphs.approval import NotApproved, scene_of, verify
    from eaog.graphs.check import is_robot_file

    if path.name.endswith(".scene.toml"):
        return ""
    if is_robot_file(path):
        return " (robot file)"
    try:
        return f" ({verify(path, scene_of(path)).describe()})"
    except (NotApproved, ValueError) as error:
        return f" (NOT APPROVED: {error})"


def run_approve(args: argparse.Namespace) -> int:
    from eaog.graphs.approval import approve, scene_of

    graph: Path = args.path
    if not graph.is_file():
        print(f"eaog graph approve: no graph file {graph}", file=sys.stderr)
        return 2
    scene = args.scene if args.scene is not None else scene_of(graph)
    if scene is not None and not scene.is_file():
        print(f"eaog graph approve: no scene file {scene}", file=sys.stderr)
        return 2
    files = [graph] + ([scene] if scene is not None else [])
    if args.scene is not None:  # a scene of another name: checked as this graph's
        from eaog.services.tmp_interface.preflight import check_task

        problems = check_task(graph, None, scene)
    else:
        problems = [p for file in files for p in _problems(file)]
    if print_problems(problems):
        print(f"eaog graph approve: not approved: `eaog graph check` found {len(problems)} "
              "problem(s)", file=sys.stderr)
        return 1
    try:
        approval = approve(graph, scene, args.by, "eaog graph check: no problems in "
                           + ", ".join(f.name for f in files))
    except (ValueError, OSError) as error:
        print(f"eaog graph approve: {error}", file=sys.stderr)
        return 1
    print(f"approved {graph} (sha256 {approval.graph_sha256[:12]}…)"
          + (f" with {scene} (sha256 {approval.scene_sha256[:12]}…)"
             if scene is not None and approval.scene_sha256 else "")
          + f", {approval.describe()}")
    return 0


def run_render(args: argparse.Namespace) -> int:
    from eaog.graphs.check import check_file
    from eaog.graphs.render import RenderError, render
    from eaog.graphs.spec import load

    if print_problems(check_file(args.path)):
        return 1
    try:
        out = render(load(args.path), args.output, args.format, dict(args.param))
    except (RenderError, ValueError, OSError) as error:
        print(f"eaog graph render: {error}", file=sys.stderr)
        return 1
    print(f"wrote {out}")
    return 0
