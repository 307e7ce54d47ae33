"""The parallel gripper a robot file adds to an arm (``[arms.NAME.add_gripper]``): its parts
as URDF primitives, and the checks of its table, each problem at its line.

eaog's skills grasp with two fingers closing on an object; a URDF whose arm ends in a flange,
or in a hand eaog cannot drive as two fingers (TIAGo's five-finger Hey5), gets a gripper of
boxes, no meshes: a palm fixed to the arm's ``tip`` at ``mount`` and a finger either side on
a prismatic joint, whose last ``pad`` metres hold. The derived URDF carries them
(``urdf.derive``), so IK, collision checks, the simulator and the viewer all see them as any
robot's own gripper. Its names are fixed by the arm's: ``AGENT_palm``, ``AGENT_finger_left``
and ``AGENT_finger_right`` on ``AGENT_finger_left_joint`` and ``AGENT_finger_right_joint``,
and the tool frame ``AGENT_tool`` between the pads at their middle (``pad / 2`` short of the
fingertips); the arm's ``[gripper]`` table names them and its gap fit is measured on them, as
for a URDF's own gripper.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Set as AbstractSet

from eaog.graphs.robot_model import AddGripperSpec
from eaog.graphs.urdf import Part

#: The gap between the pads when closed (m): each finger stops 1 mm short of the middle, so
#: the two never touch each other (a contact the self-collision check would see).
CLOSED_GAP_M = 0.002
#: Masses (kg): the simulation moves a robot's joints kinematically, so these only keep
#: pybullet's dynamics sane for a movable link.
PALM_KG = 0.4
FINGER_KG = 0.05
#: The largest box a part may be along any side (m), and the longest stroke.
MAX_SIDE_M = 0.5


def part_names(agent: str) -> dict[str, str]:
    """The links an added gripper gives arm ``agent``, by role."""
    return {"palm": f"{agent}_palm", "left": f"{agent}_finger_left",
            "right": f"{agent}_finger_right", "tool": f"{agent}_tool"}


def gripper_parts(agent: str, tip: str, spec: AddGripperSpec) -> list[Part]:
    """The palm, the two fingers and the tool frame of ``agent``'s added gripper. Finger
    joint 0 is closed (the pads ``CLOSED_GAP_M`` apart), ``stroke`` fully open; the left
    finger opens along the palm's +y, the right along -y."""
    names = part_names(agent)
    mount = spec.mount
    xyz = mount.xyz if mount is not None else [0.0, 0.0, 0.0]
    rpy = mount.rpy if mount is not None else [0.0, 0.0, 0.0]
    depth = spec.palm[0]
    length, thickness, _ = spec.finger
    half = CLOSED_GAP_M / 2
    palm = Part(names["palm"], tip, xyz, rpy, box=spec.palm, box_at=(depth / 2, 0.0, 0.0),
                mass_kg=PALM_KG)
    left = Part(names["left"], names["palm"], (depth, half, 0.0), (0.0, 0.0, 0.0),
                kind="prismatic", axis=(0.0, 1.0, 0.0), upper=spec.stroke, box=spec.finger,
                box_at=(length / 2, thickness / 2, 0.0), mass_kg=FINGER_KG)
    right = Part(names["right"], names["palm"], (depth, -half, 0.0), (0.0, 0.0, 0.0),
                 kind="prismatic", axis=(0.0, -1.0, 0.0), upper=spec.stroke, box=spec.finger,
                 box_at=(length / 2, -thickness / 2, 0.0), mass_kg=FINGER_KG)
    tool = Part(names["tool"], names["palm"], (depth + length - spec.pad / 2, 0.0, 0.0),
                (0.0, 0.0, 0.0))
    return [palm, left, right, tool]


def check_add_gripper(spec: AddGripperSpec, names: AbstractSet[str], agent: str,
                      error: Callable[[str, str], None]) -> bool:
    """Whether ``agent``'s ``add_gripper`` table can be built on a URDF whose links and
    joints are ``names``; each problem goes to ``error(key, message)``, ``key`` the table's
    field it is about."""
    ok = True

    def wrong(key: str, message: str) -> None:
        nonlocal ok
        ok = False
        error(key, message)

    for key, box in (("palm", spec.palm), ("finger", spec.finger)):
        if len(box) != 3 or not all(0 < v <= MAX_SIDE_M for v in box):
            wrong(key, f"{key} is a box's three sides (m), each 0-{MAX_SIDE_M:g}")
    if ok and not 0 < spec.pad <= spec.finger[0]:
        wrong("pad", f"pad is the fingers' last part that holds (m), 0-{spec.finger[0]:g} (the "
              "finger's length)")
    if not 0 < spec.stroke <= MAX_SIDE_M:
        wrong("stroke", f"stroke is each finger's travel (m), 0-{MAX_SIDE_M:g}")
    elif ok and spec.palm[1] < 2 * (spec.stroke + spec.finger[1]) + CLOSED_GAP_M:
        wrong("palm", f"the palm is {spec.palm[1]:g} m wide: fingers {spec.finger[1]:g} m "
              f"thick opening {spec.stroke:g} m each stand out of it (it needs "
              f"{2 * (spec.stroke + spec.finger[1]) + CLOSED_GAP_M:g} m)")
    if spec.mount is not None and (len(spec.mount.xyz) != 3 or len(spec.mount.rpy) != 3):
        wrong("mount", "mount: xyz and rpy are three numbers")
    parts = gripper_parts(agent, "", spec) if ok else []
    clash = sorted({name for part in parts for name in (part.link, part.joint)} & names)
    if clash:
        wrong("palm", f"the URDF has {clash} already: eaog names the gripper's links and "
              "joints so")
    return ok
