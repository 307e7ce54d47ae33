"""The checks of a robot file against its URDF, each problem at its line; the derived URDF
for the frames a file adds (tools, camera mounts, grippers) and the fixed joints it makes
move. ``robot.load_robot`` runs them."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
from pathlib import Path

from eaog.graphs.robot_gripper import check_add_gripper, gripper_parts, part_names
from eaog.graphs.robot_joints import check_moves
from eaog.graphs.robot_model import (
    BASE_AGENT,
    NAME,
    Arm,
    ArmSpec,
    Camera,
    CameraSpec,
    Gripper,
    LoadedRobot,
    RobotModel,
    ToolSpec,
    derived_folder,
    example_robot_data,
    model_file,
    near,
)
from eaog.graphs.spec import Diagnostic
from eaog.graphs.urdf import UNSUPPORTED, Move, Part, Urdf, UrdfJoint, derive


class RobotCheck:
    """The checks of one robot file against its URDF, each problem at its line."""

    def __init__(self, loaded: LoadedRobot) -> None:
        self.loaded = loaded
        self.spec = loaded.spec
        self.path = Path(loaded.path)
        self.problems: list[Diagnostic] = []
        #: Every arm's chain joints, once the arms are checked.
        self._arm_joints: set[str] = set()
        #: The arms whose added gripper is built (``_add_grippers``).
        self._built: set[str] = set()
        #: The fixed joints the file makes move (``[joints]``), taken into the URDF's tree.
        self._moves: list[Move] = []

    def error(self, where: tuple[str | int, ...], text: str) -> None:
        self.problems.append(self.loaded.diagnostic(where, text))

    def run(self) -> tuple[RobotModel | None, list[Diagnostic]]:
        header = self.spec.robot
        if not NAME.match(header.name):
            self.error(("robot", "name"), f"robot name {header.name!r}: lower-case letters, "
                       "digits and _ , starting with a letter")
        if not header.payload_kg > 0:
            self.error(("robot", "payload_kg"), "payload_kg must be > 0")
        handover = self._handover(header.handover)
        urdf_path = self._model_file(("robot", "urdf"), header.urdf)
        urdf = self._urdf(urdf_path)
        srdf = (self._model_file(("robot", "srdf"), header.srdf) if header.srdf is not None
                else None)
        if srdf is not None and not srdf.is_file():
            self.error(("robot", "srdf"), f"no SRDF file at {srdf}")
        if urdf is None or urdf_path is None:
            return None, self.problems
        source_urdf = urdf_path
        self._moves = check_moves(urdf, self.spec.joints, self.error)
        urdf.free(self._moves)
        self._base(urdf)
        self._hold(urdf)
        grippers = self._add_grippers(urdf)
        arms = [arm for agent, spec in self.spec.arms.items()
                if (arm := self._arm(urdf, agent, spec)) is not None]
        self._shared(arms)
        if not self.spec.arms:
            self.error(("robot",), "a robot needs at least one arm ([arms.NAME])")
        cameras = [self._camera(urdf, name, spec) for name, spec in self.spec.cameras.items()]
        if self.problems:
            return None, self.problems
        arms, kept, urdf_path = self._frames(urdf, arms, [c for c in cameras if c is not None],
                                             urdf_path, grippers)
        if self.problems:
            return None, self.problems
        base = self.spec.base
        return RobotModel(
            name=header.name, title=header.title, path=self.path, urdf=urdf_path,
            source_urdf=source_urdf, srdf=srdf,
            payload_kg=header.payload_kg, handover=handover, base_kind=base.kind,
            base_link=base.link,
            base_joints=tuple(base.joints), base_step_m=base.step_m,
            base_turn_rad=base.turn_rad, base_speed_m_s=base.speed_m_s,
            base_turn_rad_s=base.turn_rad_s, footprint=(base.footprint[0], base.footprint[1]),
            hold=tuple(self.spec.hold.items()),
            arms=tuple(arms), cameras=tuple(kept)), []

    def _handover(self, at: list[float] | None) -> tuple[float, float, float] | None:
        """The handover point: three finite numbers, for a robot with two arms or more."""
        if at is None:
            return None
        if len(at) != 3 or not all(math.isfinite(v) and abs(v) <= 5.0 for v in at):
            self.error(("robot", "handover"), f"handover = {at}: the point [x, y, z] (m) in "
                       "the base's frame where two arms pass an object, each within 5 m")
            return None
        if len(self.spec.arms) < 2:
            self.error(("robot", "handover"), "handover: a robot with one arm hands nothing "
                       "over (leave it out)")
        return (at[0], at[1], at[2])

    def _urdf(self, path: Path | None) -> Urdf | None:
        if path is None:
            return None
        if not path.is_file():
            self.error(("robot", "urdf"), f"no URDF file at {path}")
            return None
        try:
            return Urdf(path)
        except (ValueError, OSError) as error:
            self.error(("robot", "urdf"), str(error))
            return None

    def _model_file(self, where: tuple[str | int, ...], reference: str) -> Path | None:
        try:
            return model_file(reference, self.path)
        except importlib.metadata.PackageNotFoundError:
            self.error(where, f"{reference}: the example-robot-data package is not installed "
                       "(pip install example-robot-data)")
            return None

    def _link(self, urdf: Urdf, where: tuple[str | int, ...], link: str) -> bool:
        if link in urdf.links:
            return True
        self.error(where, f"the URDF has no link {link!r}{near(link, urdf.links)}")
        return False

    def _joint(self, urdf: Urdf, where: tuple[str | int, ...], name: str) -> UrdfJoint | None:
        joint = urdf.joints.get(name)
        if name in self.spec.joints and name not in {move.joint for move in self._moves}:
            return None  # a joint its [joints] table refuses, at that table's line
        if joint is None:
            self.error(where, f"the URDF has no joint {name!r}{near(name, urdf.joints)}")
        elif joint.kind in UNSUPPORTED:
            self.error(where, f"joint {name!r} is {joint.kind}: not supported in robot files "
                       "(revolute, continuous or prismatic joints only)")
            return None
        elif not joint.movable:
            self.error(where, f"joint {name!r} is {joint.kind}: it cannot move")
            return None
        return joint

    def _base(self, urdf: Urdf) -> None:
        base = self.spec.base
        if self._link(urdf, ("base", "link"), base.link) and urdf.top(base.link) != base.link:
            self.error(("base", "link"), f"link {base.link!r} hangs from "
                       f"{urdf.parent_joint[base.link].name!r}: the base is the URDF's root "
                       f"link ({urdf.top(base.link)!r})")
        if base.kind == "holonomic" and len(base.joints) != 3:
            self.error(("base", "joints"), "a holonomic base names three virtual joints "
                       "(x, y, heading), e.g. [\"base_x\", \"base_y\", \"base_yaw\"]")
        if base.kind == "fixed" and base.joints:
            self.error(("base", "joints"), "a fixed base has no joints")
        clash = set(base.joints) & set(urdf.joints)
        if clash:
            self.error(("base", "joints"), f"virtual base joints {sorted(clash)} are the "
                       "URDF's joints too")
        if len(base.footprint) != 2 or not all(0 < v <= 10 for v in base.footprint):
            self.error(("base", "footprint"), "footprint is [length, width] (m), each 0-10")
        if not (base.step_m > 0 and base.turn_rad > 0):
            self.error(("base", "step_m"), "step_m and turn_rad must be > 0")
        if not (base.speed_m_s > 0 and base.turn_rad_s > 0):
            self.error(("base", "speed_m_s"), "speed_m_s and turn_rad_s must be > 0")

    def _hold(self, urdf: Urdf) -> None:
        for name, value in self.spec.hold.items():
            joint = self._joint(urdf, ("hold", name), name)
            if joint is not None and not joint.lower <= value <= joint.upper:
                self.error(("hold", name), f"{name} = {value:g} is outside its limits "
                           f"[{joint.lower:g}, {joint.upper:g}]")

    def _arm(self, urdf: Urdf, agent: str, spec: ArmSpec) -> Arm | None:
        where = ("arms", agent)
        before = len(self.problems)
        if not NAME.match(agent) or agent == BASE_AGENT:
            self.error(where, f"arm name {agent!r}: lower-case letters, digits and _, not "
                       f"{BASE_AGENT!r}")
        joints: list[UrdfJoint] = []
        if self._link(urdf, (*where, "root"), spec.root) and \
                self._link(urdf, (*where, "tip"), spec.tip):
            chain = urdf.chain(spec.root, spec.tip)
            if chain is None:
                self.error((*where, "tip"), f"the chain does not connect: {spec.tip!r} does "
                           f"not hang from {spec.root!r} (its branch goes up to "
                           f"{urdf.top(spec.tip)!r})")
            else:
                joints = [j for j in chain if j.movable]
                if not joints:
                    self.error((*where, "tip"), f"no joint moves between {spec.root!r} and "
                               f"{spec.tip!r}")
                held = [j.name for j in joints if j.name in self.spec.hold]
                if held:
                    self.error((*where, "root"), f"the chain from {spec.root!r} to "
                               f"{spec.tip!r} passes joints [hold] keeps still: {held}; "
                               "start the arm below them")
        if joints:
            self._home(where, spec.home, joints)
        if len(spec.reach_z) != 2 or not spec.reach_z[0] < spec.reach_z[1]:
            self.error((*where, "reach_z"), "reach_z is [lowest, highest] (m), lowest first")
        if not spec.step_rad > 0:
            self.error((*where, "step_rad"), "step_rad must be > 0")
        speeds = self._speeds(where, spec.max_speed, joints)
        if spec.add_gripper is not None and agent not in self._built:
            return None  # its gripper's parts are refused (at their lines): none to check
        gripper = self._gripper(urdf, agent, spec, joints[-1].child if joints else None)
        if len(self.problems) > before or gripper is None:
            return None
        return Arm(agent=agent, doc=spec.doc, root=spec.root, tip=spec.tip,
                   joints=tuple(j.name for j in joints), home=tuple(spec.home),
                   reach_z=(spec.reach_z[0], spec.reach_z[1]), gripper=gripper,
                   step_rad=spec.step_rad, speeds=speeds)

    def _speeds(self, where: tuple[str | int, ...], cap: float | None,
                joints: list[UrdfJoint]) -> tuple[float, ...]:
        """Each joint's top speed: the URDF's velocity limit, or ``cap`` when lower; a joint
        with neither is an error (no motion could be timed)."""
        if cap is not None and not (math.isfinite(cap) and cap > 0):
            self.error((*where, "max_speed"), "max_speed must be > 0 (rad/s or m/s)")
            cap = None
        speeds = []
        for joint in joints:
            speed = min(joint.velocity or math.inf, cap or math.inf)
            if not math.isfinite(speed):
                self.error(where, f"joint {joint.name!r} has no velocity limit in the URDF: "
                           "give the arm a max_speed (rad/s or m/s)")
            speeds.append(speed)
        return tuple(speeds)

    def _add_grippers(self, urdf: Urdf) -> dict[str, list[Part]]:
        """The parts of each arm's ``add_gripper`` (``robot_gripper.py``), by arm, taken into
        ``urdf``: the arm's gripper table is then checked against them, as against a URDF's
        own fingers."""
        out: dict[str, list[Part]] = {}
        for agent, spec in self.spec.arms.items():
            add = spec.add_gripper
            if add is None:
                continue
            where = ("arms", agent, "add_gripper")

            def error(key: str, message: str, where: tuple[str, ...] = where) -> None:
                self.error((*where, key), f"add_gripper: {message}")

            ok = check_add_gripper(add, urdf.links | set(urdf.joints), agent, error)
            if spec.tool is not None:
                ok = False
                self.error(("arms", agent, "tool"), "an added gripper sets the tool frame "
                           "(between its pads): no `tool` beside `add_gripper`")
            if ok and spec.tip in urdf.links:
                out[agent] = gripper_parts(agent, spec.tip, add)
                urdf.add(out[agent])
                self._built.add(agent)
        return out

    def _frames(self, model: Urdf, arms: list[Arm], cameras: list[Camera], urdf: Path,
                grippers: dict[str, list[Part]]) -> tuple[list[Arm], list[Camera], Path]:
        """Arms with a ``tool`` get a tool link of their own, ``AGENT_tool``, and cameras with
        a ``mount`` an optical frame link, ``camera_NAME``, in a derived copy of the URDF
        (``urdf.derive``), which everything then loads: IK, collision checks, the simulator
        and the viewer see each frame as a link, as for any other robot. An added gripper's
        parts (``grippers``) are written there too, its arm's tool frame between its pads, and
        the fixed joints ``[joints]`` makes move."""
        added: list[Part] = [part for parts in grippers.values() for part in parts]

        def frame(where: tuple[str | int, ...], link: str, parent: str,
                  offset: ToolSpec) -> bool:
            if len(offset.xyz) != 3 or len(offset.rpy) != 3:
                self.error(where, f"{where[-1]}: xyz and rpy are three numbers")
                return False
            part = Part(link, parent, offset.xyz, offset.rpy)
            if link in model.links:
                self.error(where, f"the URDF has a link {link!r} already: eaog names the "
                           "frame link it adds so")
                return False
            if part.joint in model.joints:
                self.error(where, f"the URDF has a joint {part.joint!r} already: eaog names "
                           "the frame link's joint so")
                return False
            added.append(part)
            return True

        out_arms = []
        for arm in arms:
            tool = self.spec.arms[arm.agent].tool
            link = f"{arm.agent}_tool"
            if arm.agent in grippers:
                arm = dataclasses.replace(arm, tip=part_names(arm.agent)["tool"])
            elif tool is not None and frame(("arms", arm.agent, "tool"), link, arm.tip, tool):
                arm = dataclasses.replace(arm, tip=link)
            out_arms.append(arm)
        out_cameras = []
        for camera in cameras:
            mount = self.spec.cameras[camera.name].mount
            link = f"camera_{camera.name}"
            if mount is not None and frame(("cameras", camera.name, "mount"), link,
                                           camera.link, mount):
                camera = dataclasses.replace(camera, link=link)
            out_cameras.append(camera)
        if not added and not self._moves:
            return out_arms, out_cameras, urdf
        derived = derive(urdf, added, example_robot_data().parents[1], derived_folder(),
                         self._moves)
        return out_arms, out_cameras, derived

    def _shared(self, arms: list[Arm]) -> None:
        """Two arms may not move the same joint, nor share a tool frame."""
        for k, arm in enumerate(arms):
            self._arm_joints.update(arm.joints)
            for other in arms[:k]:
                common = [j for j in arm.joints if j in other.joints]
                if common or arm.tip == other.tip:
                    key = "root" if common else "tip"
                    self.error(("arms", arm.agent, key), f"arms {other.agent} and "
                               f"{arm.agent} share {common or [arm.tip]}: each arm is a chain "
                               "of its own")

    def _home(self, where: tuple[str | int, ...], home: list[float],
              joints: list[UrdfJoint]) -> None:
        if len(home) != len(joints):
            self.error((*where, "home"), f"home has {len(home)} values; the chain moves "
                       f"{len(joints)} joints: {[j.name for j in joints]}")
            return
        for joint, value in zip(joints, home, strict=True):
            if not joint.lower <= value <= joint.upper:
                self.error((*where, "home"), f"home: {joint.name} = {value:g} is outside its "
                           f"limits [{joint.lower:g}, {joint.upper:g}]")

    def _gripper(self, urdf: Urdf, agent: str, spec: ArmSpec,
                 wrist: str | None) -> Gripper | None:
        """``wrist``: the link the arm's last movable joint moves; a finger hangs below it."""
        where = ("arms", agent, "gripper")
        gripper = spec.gripper
        before = len(self.problems)
        if not gripper.joints:
            self.error((*where, "joints"), "a gripper without fingers: name its finger "
                       "joints (joint = factor)")
        for name, factor in gripper.joints.items():
            joint = self._joint(urdf, (*where, "joints"), name)
            if joint is None:
                continue
            if wrist is not None and wrist not in urdf.lineage(joint.parent):
                self.error((*where, "joints"), f"finger joint {name!r} is not on "
                           f"{agent}'s hand (it does not hang below {wrist!r}, which the "
                           "arm's last joint moves)")
            if factor == 0:
                self.error((*where, "joints"), f"{name}: a factor of 0 never moves the finger")
            lo, hi = sorted((0.0, factor * gripper.max_command))
            if not (joint.lower - 1e-9 <= lo and hi <= joint.upper + 1e-9):
                self.error((*where, "joints"), f"{name}: commands 0..{gripper.max_command:g} "
                           f"times {factor:g} leave its limits [{joint.lower:g}, "
                           f"{joint.upper:g}]")
        for link in gripper.touch_links:
            self._link(urdf, (*where, "touch_links"), link)
        for key, value in (("gap_per_unit", gripper.gap_per_unit),
                           ("max_command", gripper.max_command), ("max_gap", gripper.max_gap),
                           ("fingertip_reach", gripper.fingertip_reach)):
            if not value > 0:
                self.error((*where, key), f"{key} must be > 0")
        widest = gripper.gap_per_unit * gripper.max_command + gripper.gap_at_zero
        if len(self.problems) == before and widest < gripper.max_gap - 1e-9:
            self.error((*where, "max_gap"), f"max_gap {gripper.max_gap:g} m: the fit opens "
                       f"only {widest:g} m at max_command {gripper.max_command:g}")
        if len(self.problems) > before:
            return None
        return Gripper(joints=tuple(gripper.joints.items()),
                       touch_links=tuple(gripper.touch_links),
                       gap_per_unit=gripper.gap_per_unit, gap_at_zero=gripper.gap_at_zero,
                       max_command=gripper.max_command, max_gap=gripper.max_gap,
                       fingertip_reach=gripper.fingertip_reach)

    def _camera(self, urdf: Urdf, name: str, spec: CameraSpec) -> Camera | None:
        where = ("cameras", name)
        before = len(self.problems)
        self._link(urdf, (*where, "link"), spec.link)
        if not 0 < spec.fov_deg < 180:
            self.error((*where, "fov_deg"), "fov_deg must be between 0 and 180")
        if not (0 < spec.width <= 4096 and 0 < spec.height <= 4096):
            self.error((*where, "width"), "width and height must be 1-4096 pixels")
        if not 0 < spec.near < spec.far:
            self.error((*where, "near"), "0 < near < far (m)")
        for joint_name, value in spec.aim.items():
            joint = self._joint(urdf, (*where, "aim"), joint_name)
            if joint is not None and not joint.lower <= value <= joint.upper:
                self.error((*where, "aim"), f"{joint_name} = {value:g} is outside its limits "
                           f"[{joint.lower:g}, {joint.upper:g}]")
            if joint is not None and spec.link in urdf.links and \
                    not urdf.below(joint_name, spec.link):
                self.error((*where, "aim"), f"joint {joint_name!r} does not move the camera's "
                           f"link {spec.link!r}")
            if joint_name in self.spec.hold or joint_name in self._arm_joints:
                self.error((*where, "aim"), f"joint {joint_name!r} is held or an arm's: the "
                           "camera may not aim with it")
        if len(self.problems) > before:
            return None
        return Camera(name, spec.link, spec.fov_deg, spec.width, spec.height, spec.near,
                      spec.far, tuple(spec.aim.items()))
