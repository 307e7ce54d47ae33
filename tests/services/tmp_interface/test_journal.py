"""The TMP Interface's journal: the hyper-arc under way survives the process, its answer
too, and a damaged file is refused, not taken for no hyper-arc."""

from __future__ import annotations

from pathlib import Path

import pytest

from eaog.protocol.messages import ActionResult, Outcome, Trajectory
from eaog.services.tmp_interface.journal import ActionJournal
from eaog.services.tmp_interface.state import DeviceStep, Held, Motion, PlanState


def _world() -> PlanState:
    return PlanState(arms={"right_arm": [0.1, -0.2]}, gaps={"right_arm": 0.04},
                     held={"right_arm": Held("disk1", ((0.0, 0.0, 0.1),
                                                       (0.0, 0.0, 0.0, 1.0)))},
                     poses={"disk1": ((0.6, 0.3, 0.75), (0.0, 0.0, 0.0, 1.0))}, objects={},
                     base=[0.5, 0.0, 1.25])


def test_a_begun_hyper_arc_is_found_again_by_a_new_process_until_answered(
        tmp_path: Path) -> None:
    path = tmp_path / "journal.json"
    steps = [Motion("right_arm", [0.3, 0.4], "lift", object_id="disk1",
                    trajectory=Trajectory(["a", "b"], [[0.1, -0.2], [0.3, 0.4]])),
             DeviceStep("steriliser", "sterilise", ["sample1"], "sterilise sample1")]
    ActionJournal(path).begin("m/h3", _world(), steps)
    again = ActionJournal(path)  # a restarted process
    assert again.unfinished("m/h2") is None and again.answered("m/h3") is None
    found = again.unfinished("m/h3")
    assert found is not None and found == (_world(), steps)
    result = ActionResult("m/h3", Outcome.SUCCEEDED)
    again.finish(result)
    third = ActionJournal(path)
    assert third.unfinished("m/h3") is None and third.answered("m/h3") == result
    third.finish(ActionResult("other", Outcome.FAILED))  # not the one under way: ignored
    assert ActionJournal(path).answered("m/h3") == result


def test_a_damaged_journal_is_refused_with_its_name(tmp_path: Path) -> None:
    path = tmp_path / "journal.json"
    path.write_text('{"request_id": "x", "world": 3}', encoding="utf-8")
    with pytest.raises(ValueError, match=r"the TMP Interface's journal .*journal\.json"):
        ActionJournal(path)
