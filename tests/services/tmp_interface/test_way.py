"""A drive out of another robot's way: back to the start, else to the nearest area the
waiting request does not drive to."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, cast

from eaog.protocol.messages import ActionRequest, ActionResult, FailureReason, Outcome
from eaog.services.tmp_interface import way
from eaog.services.tmp_interface.interface import TmpInterface
from eaog.services.tmp_interface.skills.navigate import START


@dataclass
class _Area:
    region: tuple[float, float, float, float]


@dataclass
class _Robot:
    """A robot at (0, 0) in a room of three areas, whose drives to ``blocked`` find no
    path (the other robot in the way) and to ``here`` go nowhere (it stands there)."""

    blocked: set[str]
    here: str = ""
    navigations: int = 0
    made_way: int = 0
    asked: list[tuple[str, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.scene = type("Scene", (), {"areas": {
            "near": _Area((0.5, 1.5, -0.5, 0.5)), "far": _Area((3.0, 4.0, -0.5, 0.5)),
            "target": _Area((0.2, 0.4, -0.2, 0.2))}})()
        self.kb = type("Kb", (), {"snapshot": lambda _self: None})()
        start = type("State", (), {"base": [0.0, 0.0, 0.0]})()
        self.world_model = type("World", (), {"start": lambda _self, _snap: start})()
        self.reach = type("Reach", (), {"robot_id": "pr2-b"})()

    def attempt(self, request: ActionRequest) -> ActionResult:
        goal = request.actions[0].params["to"]
        self.asked.append((request.request_id, goal))
        if goal in self.blocked:
            return ActionResult(request.request_id, Outcome.INFEASIBLE, FailureReason.NO_PATH)
        self.navigations += goal != self.here
        return ActionResult(request.request_id, Outcome.SUCCEEDED)


def _tmpi(robot: _Robot) -> TmpInterface:
    return cast(TmpInterface, cast(Any, robot))


def test_a_robot_makes_way_to_its_start_first() -> None:
    robot = _Robot(blocked=set())
    assert way.make_way(_tmpi(robot), "r-1", ["target"]).outcome is Outcome.SUCCEEDED
    assert robot.asked == [("r-1/way", START)] and robot.made_way == 1


def test_a_robot_whose_way_back_is_blocked_drives_to_the_nearest_area_kept_clear_of() -> None:
    """The way back to the start blocked, the robot goes to the nearest area but the one
    the waiting request drives to; standing at its start already, likewise."""
    robot = _Robot(blocked={START})
    assert way.make_way(_tmpi(robot), "r-1", ["target"]).outcome is Outcome.SUCCEEDED
    assert robot.asked == [("r-1/way", START), ("r-1/way/1", "near")]
    robot = _Robot(blocked=set(), here=START)
    way.make_way(_tmpi(robot), "r-2", ["target"])
    assert robot.asked == [("r-2/way", START), ("r-2/way/1", "near")]


def test_a_robot_with_no_way_out_answers_no_room_after_a_bounded_number_of_goals() -> None:
    robot = _Robot(blocked={START, "near", "far", "target"})
    result = way.make_way(_tmpi(robot), "r-1", [])
    assert result.reason is FailureReason.NO_ROOM and "no way out of the way" in result.detail
    assert len(robot.asked) == way.MAKE_WAY_TRIES and robot.made_way == 0
