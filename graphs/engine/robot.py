"""Robot files: a robot model as data, checked against its URDF like graphs are checked.

A robot file (TOML, ``graphs/robots/<name>.toml`` or anywhere) says where the robot's URDF
comes from and what the planner may use of it: its agents (each arm a serial chain from a
root link to a tool frame, with a gripper; a holonomic base, or none), the joints held still
for a whole mission (a torso lift, a head's aim), its cameras, its payload and the steps its
controllers take. Everything a service would otherwise hard-code about one robot.

``load_robot`` parses and checks a file and gives a :class:`RobotModel`; every problem is a
:class:`Diagnostic` with the line it comes from, before any process starts.
"""

from __future__ import annotations

import tomllib
from functools import cache
from pathlib import Path

import msgspec

from eaog.graphs.robot_check import RobotCheck
from eaog.graphs.robot_model import (
    BASE_AGENT,
    ROBOTS_DIR,
    Arm,
    ArmSpec,
    Camera,
    CameraSpec,
    Gripper,
    JointSpec,
    LoadedRobot,
    RobotFile,
    RobotModel,
    model_file,
    near,
)
from eaog.graphs.spec import (
    Diagnostic,
    Locator,
    SpecError,
    read_spec,
    shipped_or_path,
    where_from_msgspec,
)

__all__ = ["BASE_AGENT", "ROBOTS_DIR", "Arm", "Camera", "Gripper", "RobotModel",
           "check_robot_file", "load_robot", "model_file", "model_reference", "robot_at",
           "robot_path", "shipped_robot", "shipped_robots"]


def robot_path(name_or_path: str | Path) -> Path:
    """A shipped robot by name (``pr2``), or a path to any robot file."""
    return shipped_or_path(name_or_path, ROBOTS_DIR, "robot", shipped_robots())


def shipped_robots() -> list[str]:
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.toml"))


def load_robot(name_or_path: str | Path) -> RobotModel:
    """Parse and check a robot file; :class:`SpecError` with every problem's line."""
    loaded = _read(robot_path(name_or_path))
    model, problems = RobotCheck(loaded).run()
    if problems or model is None:
        raise SpecError(problems)
    return model


@cache
def shipped_robot(name: str) -> RobotModel:
    """A shipped robot file, loaded once per process (they do not change while it runs)."""
    return load_robot(ROBOTS_DIR / f"{name}.toml")


def model_reference(model: str, beside: Path) -> Path:
    """Where a scene's ``model = ...`` points: a shipped robot by name (``"pr2"``), or a
    robot file's path relative to the scene file ``beside``. FileNotFoundError saying what
    is known when neither exists."""
    if model.endswith(".toml") or "/" in model or "\\" in model:
        path = Path(model)
        path = path if path.is_absolute() else beside.parent / path
        if not path.is_file():
            raise FileNotFoundError(f"no robot file {model!r} (looked for {path.name} beside "
                                    f"{beside.name})")
        return path
    shipped = ROBOTS_DIR / f"{model}.toml"
    if not shipped.is_file():
        raise FileNotFoundError(f"no robot named {model!r}{near(model, shipped_robots())} "
                                f"(shipped: {', '.join(shipped_robots())}; or a robot file's "
                                "path, relative to the scene)")
    return shipped


def robot_at(path: Path) -> tuple[RobotModel | None, list[Diagnostic]]:
    """The robot file at ``path`` loaded and checked, or its problems; loaded once per
    process while the file is unchanged (a scene is instantiated often)."""
    resolved = path.resolve()
    return _robot_at(resolved, resolved.stat().st_mtime_ns)


@cache
def _robot_at(path: Path, mtime_ns: int) -> tuple[RobotModel | None, list[Diagnostic]]:
    del mtime_ns  # part of the cache's key only
    try:
        return load_robot(path), []
    except SpecError as error:
        return None, error.diagnostics


def check_robot_file(path: str | Path) -> list[Diagnostic]:
    """Every problem of a robot file (empty when it loads)."""
    try:
        loaded = _read(path)
    except SpecError as error:
        return error.diagnostics
    return RobotCheck(loaded).run()[1]


def _read(path: str | Path) -> LoadedRobot:
    """``read_spec`` for robot files, with a schema error inside one arm, camera or joint put
    at its line: msgspec's path elides a table's key (``$.arms[...]``), so each of them is
    converted on its own to find which one it is."""
    try:
        return read_spec(path, RobotFile)
    except SpecError as error:
        if len(error.diagnostics) != 1 or "[...]" not in error.diagnostics[0].message:
            raise
        text = Path(path).read_text(encoding="utf-8")
        data = tomllib.loads(text)
        locator = Locator(text)
        kinds: tuple[tuple[str, type[msgspec.Struct]], ...] = (
            ("arms", ArmSpec), ("cameras", CameraSpec), ("joints", JointSpec))
        for table, kind in kinds:
            entries = data.get(table)
            for name, entry in (entries.items() if isinstance(entries, dict) else ()):
                try:
                    msgspec.convert(entry, kind)
                except msgspec.ValidationError as inner:
                    where = (table, name, *where_from_msgspec(str(inner)))
                    raise SpecError([Diagnostic(str(path), locator.line(where),
                                                f"{table}.{name}: {inner}")]) from None
        raise
