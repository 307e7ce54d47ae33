"""``eaog graph check|render``: validate graph files, draw them for review."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from eaog.deploy.cli.args import param, print_problems, verb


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


def run_check(args: argparse.Namespace) -> int:
    from eaog.graphs.check import check_file

    files: list[Path] = []
    for raw in args.paths:
        path = Path(raw)
        if path.is_dir():
            files.extend(sorted(path.rglob("*.toml")))
        else:
            files.append(path)
    if not files:
        print("eaog graph check: no graph files (*.toml) found in "
              + ", ".join(args.paths), file=sys.stderr)
        return 2
    failed = 0
    for path in files:
        if print_problems(check_file(path)):
            failed += 1
        else:
            print(f"{path}: ok")
    if failed:
        print(f"{failed} of {len(files)} graph file(s) invalid", file=sys.stderr)
    return 1 if failed else 0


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
