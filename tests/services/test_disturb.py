"""Disturbance plans: strict to read, checked against the scene, applied by the simulator
to the ground truth (the KB is never told)."""

from __future__ import annotations

from pathlib import Path

import pytest

from eaog.graphs.robot import shipped_robot
from eaog.graphs.scene_model import STANDARD_FIXTURES
from eaog.services.disturb import (
    DisturbancePlan,
    Disturber,
    Misplaced,
    Move,
    NoiseSource,
    load_plan,
    parse_plan,
)
from eaog.services.pr2.scene import HanoiLayout, hanoi_objects
from eaog.services.world.sim import RobotSim

PR2_MODEL = shipped_robot("pr2")

LAYOUT = HanoiLayout(3)
OBJECTS = hanoi_objects(LAYOUT)

PLAN = """
seed = 3
[[disturbance]]
kind = "move"
object = "disk1"
after = 2
dx = 0.015
dy = -0.005

[[disturbance]]
kind = "slip"
p = 0.25

[[disturbance]]
kind = "noise"
sigma_mm = 2.0

[[disturbance]]
kind = "misplaced"
object = "disk3"
dx = 0.01
dy = 0.0
"""


def test_a_plan_reads_from_toml_and_json_alike(tmp_path: Path) -> None:
    plan = parse_plan(PLAN)
    assert [type(d).__name__ for d in plan.disturbance] == ["Move", "Slip", "Noise",
                                                            "Misplaced"]
    assert plan.disturbance[0] == Move(object="disk1", dx=0.015, dy=-0.005, after=2)
    as_json = tmp_path / "plan.json"
    as_json.write_text('{"seed": 3, "disturbance": [{"kind": "misplaced", "object": "disk3",'
                       ' "dx": 0.01, "dy": 0.0}]}')
    assert load_plan(as_json) == DisturbancePlan(3, [Misplaced("disk3", 0.01, 0.0)])
    assert load_plan("none") is None
    plan.check(OBJECTS, STANDARD_FIXTURES)
    assert plan.describe()[0] == "move disk1 by (+15.0, -5.0) mm after 2 looks"


@pytest.mark.parametrize(("text", "says"), [
    ('[[disturbance]]\nkind = "shove"\nobject = "disk1"', "'shove'"),
    ('[[disturbance]]\nkind = "move"\nobject = "disk1"\ndx = 0.01\ndy = 0\nwhen = 3',
     "unknown field `when`"),
    ('[[disturbance]]\nkind = "slip"\np = 1.5', "p = 1.5 is not a probability"),
    ('[[disturbance]]\nkind = "noise"\nsigma_mm = nan', "must be finite"),
    ('[[disturbance]]\nkind = "move"\nobject = "disk1"\ndx = 3.0\ndy = 0', "over 1 m"),
    ("seed = 'x'", "Expected `int`"),
])
def test_a_plan_that_cannot_be_read_says_what_is_wrong(text: str, says: str) -> None:
    with pytest.raises(ValueError, match="the disturbance plan") as error:
        parse_plan(text)
    assert says in str(error.value)


def test_a_plan_naming_an_unknown_object_or_a_fixture_is_refused_with_the_known_ones() -> None:
    with pytest.raises(ValueError) as error:
        parse_plan('[[disturbance]]\nkind = "move"\nobject = "disk9"\ndx = 0.01\ndy = 0'
                   ).check(OBJECTS, STANDARD_FIXTURES)
    assert str(error.value) == ("disturbance 1 (move): object 'disk9' is not in the scene; the "
                                "scene's movable objects are disk1, disk2, disk3")
    with pytest.raises(ValueError, match="'rodA' is a fixture"):
        parse_plan('[[disturbance]]\nkind = "misplaced"\nobject = "rodA"\ndx = 0.01\ndy = 0'
                   ).check(OBJECTS, STANDARD_FIXTURES)
    with pytest.raises(ValueError, match="'disk9' is not in the scene"):
        RobotSim(LAYOUT, OBJECTS, disturb=DisturbancePlan(0, [Misplaced("disk9", 0.01, 0)]),
                 model=PR2_MODEL)


def _where(sim: RobotSim, oid: str) -> tuple[float, float, float]:
    at = next(o for o in sim.ground_truth() if o.object_id == oid).pose.position
    return at.x, at.y, at.z


def test_the_simulator_misplaces_at_start_and_moves_after_the_kth_look() -> None:
    plan = DisturbancePlan(0, [Misplaced("disk3", 0.01, 0.0),
                               Move("disk1", 0.015, -0.005, after=2)])
    with RobotSim(LAYOUT, OBJECTS, model=PR2_MODEL) as plain, \
            RobotSim(LAYOUT, OBJECTS, disturb=plan, model=PR2_MODEL) as sim:
        x3, y3, z3 = _where(plain, "disk3")
        assert _where(sim, "disk3") == pytest.approx((x3 + 0.01, y3, z3))
        assert [a.when for a in sim.disturber.applied] == ["at the start"]
        x1, y1, z1 = _where(sim, "disk1")
        sim.looked()
        assert _where(sim, "disk1") == pytest.approx((x1, y1, z1))
        sim.looked()
        assert _where(sim, "disk1") == pytest.approx((x1 + 0.015, y1 - 0.005, z1))
        assert sim.stacks() == {"A": [3, 2, 1], "B": [], "C": []}  # still on rod A (< 2 cm)
        assert sim.disturber.applied[-1].when == "after look 2"
        sim.looked()
        assert len(sim.disturber.applied) == 2  # once
        # A restarted robot resumes the counts and the record: nothing applied twice.
        with RobotSim(LAYOUT, OBJECTS, disturb=plan, model=PR2_MODEL) as again:
            again.restore(sim.state())
            again.looked()
            assert _where(again, "disk1") == pytest.approx((x1 + 0.015, y1 - 0.005, z1))
            assert again.disturber.applied == sim.disturber.applied


def test_a_push_stops_at_what_it_meets() -> None:
    """Rings are threaded on rods: pushed 8 cm, a ring stops where its hole meets the rod
    (6.5 cm, and the 1 mm contact tolerance), and says so."""
    plan = DisturbancePlan(0, [Move("disk1", 0.08, 0.0, after=1)])
    with RobotSim(LAYOUT, OBJECTS, disturb=plan, model=PR2_MODEL) as sim:
        x, y, z = _where(sim, "disk1")
        sim.looked()
        moved = _where(sim, "disk1")
        assert 0.060 <= moved[0] - x <= 0.068 and moved[1:] == pytest.approx((y, z))
        assert "against rodA" in sim.disturber.applied[0].detail


def test_noise_is_seeded_and_only_there_when_planned() -> None:
    assert not NoiseSource(None) and not NoiseSource(parse_plan("seed = 1"))
    one, two = NoiseSource(parse_plan(PLAN)), NoiseSource(parse_plan(PLAN))
    draws = [one.offset() for _ in range(200)]
    assert draws == [two.offset() for _ in range(200)]
    spread = (sum(dx * dx + dy * dy for dx, dy in draws) / (2 * len(draws))) ** 0.5
    assert 0.0016 < spread < 0.0024  # sigma 2 mm


def test_a_move_counts_its_own_events_and_waits_for_the_object_to_be_let_go() -> None:
    disturber = Disturber(DisturbancePlan(0, [Move("disk1", 0.01, 0.0, after=2,
                                                   count="trajectories")]))
    shifted: list[tuple[str, float, float]] = []

    def shift(oid: str, dx: float, dy: float) -> None:
        shifted.append((oid, dx, dy))

    disturber.event("looks", shift, lambda oid: False)
    disturber.event("trajectories", shift, lambda oid: False)
    assert shifted == []  # one trajectory: not yet, and looks are not its count
    disturber.event("trajectories", shift, lambda oid: True)
    assert shifted == []  # due, but held
    disturber.event("trajectories", shift, lambda oid: False)
    disturber.event("trajectories", shift, lambda oid: False)
    assert shifted == [("disk1", 0.01, 0.0)]
    assert [a.when for a in disturber.applied] == ["after trajectory 3"]
