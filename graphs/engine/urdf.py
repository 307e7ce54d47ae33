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
    parent, child = element.find("parent"), element.find("child")
    return UrdfJoint(element.get("name", ""), kind,
                     parent.get("link", "") if parent is not None else "",
                     child.get("link", "") if child is not None else "", lower, upper)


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


def derive(source: Path, parts: Sequence[Part], package_root: Path, folder: Path) -> Path:
    """A copy of the URDF ``source`` with ``parts`` added, written once into ``folder``
    (named by its content, so each version is written once and never changes under a
    reader). Mesh paths become absolute: a ``package://`` one under ``package_root`` when the
    file is there, a relative one beside ``source``; pybullet then finds them wherever the
    copy is."""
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
