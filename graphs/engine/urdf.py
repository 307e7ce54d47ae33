"""A URDF's kinematic tree, read without a physics engine: links, joints, limits, chains.

Enough to check a robot file against its model before any process starts (does this link
exist, does the chain from root to tool connect, is a finger joint movable) and to name an
arm's joints in order. The simulator and IK read the same file themselves (pybullet,
``services/pr2/chain.py``); this is the check, not a second model of the dynamics.
"""

from __future__ import annotations

import hashlib
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

#: Joint types that move. URDF's ``floating`` and ``planar`` are not supported in robot files.
MOVABLE = frozenset({"revolute", "continuous", "prismatic"})
UNSUPPORTED = frozenset({"floating", "planar"})


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    kind: str
    parent: str
    child: str
    lower: float
    upper: float
    #: The ``<axis>`` the URDF declares (none: it declares none, or a zero one).
    axis: tuple[float, ...] | None = None
    #: Its ``<limit velocity>`` (rad/s or m/s; None: the URDF gives none, or 0).
    velocity: float | None = None

    @property
    def movable(self) -> bool:
        return self.kind in MOVABLE


class Urdf:
    """The tree of one URDF file. ValueError for a file that is not one."""

    def __init__(self, path: Path) -> None:
        try:
            root = ET.parse(path).getroot()
        except ET.ParseError as error:
            raise ValueError(f"{path.name} is not XML: {error}") from None
        if root.tag != "robot":
            raise ValueError(f"{path.name} is not a URDF (its root element is <{root.tag}>)")
        self.name = root.get("name", path.stem)
        self.links = frozenset(link.get("name", "") for link in root.findall("link"))
        self.joints: dict[str, UrdfJoint] = {}
        for element in root.findall("joint"):
            self.joints[element.get("name", "")] = _joint(element)
        #: The joint each link hangs from (the tree's root link hangs from none).
        self.parent_joint: dict[str, UrdfJoint] = {}
        for joint in self.joints.values():
            if joint.child in self.parent_joint:
                raise ValueError(f"{path.name}: link {joint.child!r} hangs from two joints "
                                 f"({self.parent_joint[joint.child].name!r} and "
                                 f"{joint.name!r}): a URDF is a tree")
            self.parent_joint[joint.child] = joint
        for link in self.parent_joint:
            self.lineage(link)  # a cycle is refused here, once, not met later in a walk

    def add(self, parts: Sequence[Part]) -> None:
        """Take in the links a robot file adds (see :class:`Part`), as ``derive`` writes
        them, so the file's other tables are checked against the model every service loads."""
        for part in parts:
            joint = UrdfJoint(part.joint, part.kind, part.parent, part.link,
                              0.0 if part.kind != "fixed" else -math.inf,
                              part.upper if part.kind != "fixed" else math.inf)
            self.links = self.links | {part.link}
            self.joints[joint.name] = joint
            self.parent_joint[part.link] = joint

    def free(self, moves: Sequence[Move]) -> None:
        """Take in the fixed joints a robot file makes move (see :class:`Move`), as
        ``derive`` writes them, so its gripper table is checked against the joints that move."""
        for move in moves:
            old = self.joints[move.joint]
            joint = UrdfJoint(old.name, move.kind, old.parent, old.child, move.lower,
                              move.upper, tuple(move.axis), old.velocity)
            self.joints[joint.name] = joint
            self.parent_joint[joint.child] = joint

    def lineage(self, link: str) -> list[str]:
        """``link`` and every link above it, up to the root. ValueError on a cycle."""
        seen = [link]
        while link in self.parent_joint:
            link = self.parent_joint[link].parent
            if link in seen:
                raise ValueError(f"the URDF's joints form a cycle through link {link!r}")
            seen.append(link)
        return seen

    def chain(self, root: str, tip: str) -> list[UrdfJoint] | None:
        """The joints from ``root`` down to ``tip``, in order; None if ``tip`` does not hang
        from ``root``."""
        above = self.lineage(tip)
        if root not in above:
            return None
        return [self.parent_joint[link] for link in reversed(above[:above.index(root)])]

    def top(self, link: str) -> str:
        """The link at the top of ``link``'s branch (the tree's root, for a connected URDF)."""
        return self.lineage(link)[-1]

    def below(self, joint: str, link: str) -> bool:
        """Whether ``joint`` moves ``link``: ``link`` is the joint's child or hangs below it."""
        return self.joints[joint].child in self.lineage(link)


def _joint(element: ET.Element) -> UrdfJoint:
    kind = element.get("type", "")
    limit = element.find("limit")
    lower, upper = -math.inf, math.inf
    if kind != "continuous" and limit is not None:
        lower = float(limit.get("lower", "0"))
        upper = float(limit.get("upper", "0"))
    velocity = float(limit.get("velocity", "0")) if limit is not None else 0.0
    parent, child = element.find("parent"), element.find("child")
    return UrdfJoint(element.get("name", ""), kind,
                     parent.get("link", "") if parent is not None else "",
                     child.get("link", "") if child is not None else "", lower, upper,
                     _axis(element), velocity if velocity > 0 else None)


def _axis(element: ET.Element) -> tuple[float, ...] | None:
    """A joint's declared ``<axis>``, if it has a usable one (three numbers, not all 0)."""
    axis = element.find("axis")
    try:
        values = tuple(float(v) for v in (axis.get("xyz", "") if axis is not None
                                          else "").split())
    except ValueError:
        return None
    return values if len(values) == 3 and any(values) else None


@dataclass(frozen=True)
class Move:
    """A joint the URDF declares ``fixed`` that moves on the real robot, made ``kind``
    (revolute or prismatic) between ``lower`` and ``upper`` about or along ``axis`` in the
    derived URDF: example-robot-data's Kinova Jaco2 declares its fingers fixed, and a hand
    whose fingers cannot move cannot grasp."""

    joint: str
    kind: str
    lower: float
    upper: float
    axis: Sequence[float]
    #: The joint's value where the URDF fixes it: the derived joint's origin is turned (or
    #: shifted) back by it, so that its 0 may be a closed hand when the URDF's pose is open.
    fixed_at: float = 0.0


@dataclass(frozen=True)
class Part:
    """A link eaog adds to a URDF and the joint it hangs from: a tool or camera frame (fixed,
    no shape), or a part of a gripper a robot file adds (a box, maybe on a prismatic joint
    from 0 to ``upper`` along ``axis``)."""

    link: str
    parent: str
    xyz: Sequence[float]
    rpy: Sequence[float]
    kind: str = "fixed"
    axis: Sequence[float] = (1.0, 0.0, 0.0)
    upper: float = 0.0
    #: A box's size and its centre in the link's frame (none: a frame without a shape).
    box: Sequence[float] | None = None
    box_at: Sequence[float] = (0.0, 0.0, 0.0)
    mass_kg: float = 0.0

    @property
    def joint(self) -> str:
        """``LINK_joint`` for a finger a file names in its gripper table, ``LINK_mount`` for a
        fixed frame (so a tool link ``arm_tool`` does not take TIAGo's ``arm_tool_joint``)."""
        return f"{self.link}_mount" if self.kind == "fixed" else f"{self.link}_joint"


def _numbers(values: Sequence[float]) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def _write_part(root: ET.Element, part: Part) -> None:
    link = ET.SubElement(root, "link", name=part.link)
    if part.box is not None:
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "origin", xyz=_numbers(part.box_at))
        ET.SubElement(inertial, "mass", value=f"{part.mass_kg:.9g}")
        a, b, c = (float(v) for v in part.box)
        k = part.mass_kg / 12
        ET.SubElement(inertial, "inertia", ixx=f"{k * (b * b + c * c):.9g}", ixy="0",
                      ixz="0", iyy=f"{k * (a * a + c * c):.9g}", iyz="0",
                      izz=f"{k * (a * a + b * b):.9g}")
        for tag in ("visual", "collision"):
            shape = ET.SubElement(link, tag)
            ET.SubElement(shape, "origin", xyz=_numbers(part.box_at))
            ET.SubElement(ET.SubElement(shape, "geometry"), "box", size=_numbers(part.box))
    joint = ET.SubElement(root, "joint", name=part.joint, type=part.kind)
    ET.SubElement(joint, "parent", link=part.parent)
    ET.SubElement(joint, "child", link=part.link)
    ET.SubElement(joint, "origin", xyz=_numbers(part.xyz), rpy=_numbers(part.rpy))
    if part.kind != "fixed":
        ET.SubElement(joint, "axis", xyz=_numbers(part.axis))
        ET.SubElement(joint, "limit", lower="0", upper=f"{part.upper:.9g}", effort="50",
                      velocity="0.1")


def _write_move(element: ET.Element, move: Move) -> None:
    """Rewrite the fixed joint ``element`` as ``move`` says; its ``<limit>``'s effort and
    velocity are kept when it has them (pybullet reads them as the motor's)."""
    limit = element.find("limit")
    effort = limit.get("effort", "0") if limit is not None else "0"
    velocity = limit.get("velocity", "0") if limit is not None else "0"
    element.set("type", move.kind)
    for tag in ("axis", "limit"):
        for old in element.findall(tag):
            element.remove(old)
    ET.SubElement(element, "axis", xyz=_numbers(move.axis))
    if move.fixed_at:
        origin = element.find("origin")
        if origin is None:
            origin = ET.SubElement(element, "origin")
        xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
        xyz, rpy = _moved_origin(xyz, rpy, move)
        origin.set("xyz", _numbers(xyz))
        origin.set("rpy", _numbers(rpy))
    ET.SubElement(element, "limit", lower=f"{move.lower:.9g}", upper=f"{move.upper:.9g}",
                  effort=_positive(effort, "10"), velocity=_positive(velocity, "1"))


Matrix = list[list[float]]


def _moved_origin(xyz: Sequence[float], rpy: Sequence[float], move: Move
                  ) -> tuple[list[float], list[float]]:
    """A joint's origin moved by ``-move.fixed_at`` about (revolute) or along (prismatic)
    its axis: at ``fixed_at`` the child stands where the URDF's fixed joint put it."""
    norm = math.sqrt(sum(v * v for v in move.axis))
    axis = [v / norm for v in move.axis]
    frame = _matrix(rpy)
    if move.kind == "prismatic":
        shift = [-move.fixed_at * v for v in axis]
        return [xyz[i] + sum(frame[i][k] * shift[k] for k in range(3)) for i in range(3)], \
            list(rpy)
    turn = _about(axis, -move.fixed_at)
    turned = [[sum(frame[i][k] * turn[k][j] for k in range(3)) for j in range(3)]
              for i in range(3)]
    return list(xyz), _rpy(turned)


def _matrix(rpy: Sequence[float]) -> Matrix:
    """URDF's roll-pitch-yaw as a rotation matrix: Rz(yaw) Ry(pitch) Rx(roll)."""
    (cr, sr), (cp, sp), (cy, sy) = ((math.cos(a), math.sin(a)) for a in rpy)
    return [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr]]


def _about(axis: Sequence[float], angle: float) -> Matrix:
    """The rotation by ``angle`` about the unit vector ``axis`` (Rodrigues)."""
    x, y, z = axis
    c, s, t = math.cos(angle), math.sin(angle), 1 - math.cos(angle)
    return [[t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c]]


def _rpy(m: Matrix) -> list[float]:
    """A rotation matrix's roll, pitch and yaw (the inverse of ``_matrix``)."""
    pitch = math.asin(max(-1.0, min(1.0, -m[2][0])))
    if abs(m[2][0]) > 1 - 1e-12:  # gimbal lock: roll and yaw turn about one axis
        return [0.0, pitch, math.atan2(-m[0][1], m[1][1])]
    return [math.atan2(m[2][1], m[2][2]), pitch, math.atan2(m[1][0], m[0][0])]


def _positive(text: str, default: str) -> str:
    """``text`` if it is a number > 0 (a fixed joint's limit often says 0), else ``default``."""
    try:
        return text if float(text) > 0 else default
    except ValueError:
        return default


def derive(source: Path, parts: Sequence[Part], package_root: Path, folder: Path,
           moves: Sequence[Move] = ()) -> Path:
    """A copy of the URDF ``source`` with ``parts`` added and the fixed joints ``moves``
    names made to move, written once into ``folder`` (named by its content, so each version
    is written once and never changes under a reader). Mesh paths become absolute: a
    ``package://`` one under ``package_root`` when the file is there, a relative one beside
    ``source``; pybullet then finds them wherever the copy is."""
    tree = ET.parse(source)
    root = tree.getroot()
    for mesh in root.iter("mesh"):
        name = mesh.get("filename", "")
        if name.startswith("package://"):
            found = package_root / name.removeprefix("package://")
            if found.is_file():
                mesh.set("filename", str(found))
        elif name and not Path(name).is_absolute():
            mesh.set("filename", str((source.parent / name).resolve()))
    moved = {move.joint: move for move in moves}
    for element in root.findall("joint"):
        if element.get("name", "") in moved:
            _write_move(element, moved[element.get("name", "")])
    for part in parts:
        _write_part(root, part)
    text = ET.tostring(root, encoding="unicode")
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    out = folder / f"{source.stem}-{digest}.urdf"
    if not out.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        partial = out.with_suffix(f".{os.getpid()}.part")
        partial.write_text(text, encoding="utf-8")
        partial.replace(out)
    return out
