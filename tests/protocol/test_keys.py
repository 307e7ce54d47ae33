"""The key-expression table: canonical templates, no accidental overlaps, strict building."""

from __future__ import annotations

import itertools

import pytest
import zenoh

from eaog.protocol import keys
from eaog.protocol.messages import WIRE_TYPES


@pytest.mark.parametrize("spec", keys.TABLE, ids=lambda s: s.name)
def test_templates_are_canonical_key_expressions(spec: keys.KeySpec) -> None:
    wildcard = spec.wildcard()
    assert str(zenoh.KeyExpr.autocanonize(wildcard)) == wildcard
    assert wildcard.startswith(keys.ROOT + "/")


def test_unrelated_entries_do_not_intersect() -> None:
    for a, b in itertools.combinations(keys.TABLE, 2):
        ka, kb = zenoh.KeyExpr(a.wildcard()), zenoh.KeyExpr(b.wildcard())
        assert not ka.intersects(kb), f"{a.name} ({a.template}) overlaps {b.name} ({b.template})"


def test_names_are_unique_and_every_request_has_its_reply() -> None:
    names = [s.name for s in keys.TABLE]
    assert len(names) == len(set(names))
    for spec in keys.TABLE:
        if spec.pattern is keys.Pattern.REQUEST:
            reply = keys.BY_NAME[spec.name.removesuffix("_req") + "_rep"]
            assert reply.pattern is keys.Pattern.REPLY
            assert reply.fields == spec.fields


def test_every_wire_type_travels_on_some_key() -> None:
    carried = {s.message for s in keys.TABLE}
    assert set(WIRE_TYPES) <= carried


def test_key_builds_and_validates() -> None:
    assert keys.key("plan_req", agent="right_arm") == "eaog/mp/right_arm/plan/req"
    with pytest.raises(KeyError, match="no key named"):
        keys.key("nope")
    with pytest.raises(ValueError, match="takes"):
        keys.key("plan_req")
    with pytest.raises(ValueError, match="plain key segment"):
        keys.key("plan_req", agent="a/**")


def test_every_data_key_has_one_owning_service() -> None:
    for spec in keys.TABLE:
        if spec.pattern is keys.Pattern.REQUEST:
            reply = keys.BY_NAME[spec.name.removesuffix("_req") + "_rep"]
            assert reply.owner == spec.owner, spec.name  # who serves a request answers it
    assert keys.owner("plan_req", agent="left_arm") == "motion_planner_left_arm"
    assert keys.owner("stats_req", service="robot") == "robot"
    assert keys.owner("kb_snapshot") == "knowledge_base"
    for name in ("robot", "perception", "knowledge_base", "tmp_interface", "task_planner",
                 "motion_planner_right_arm"):
        assert keys.is_service_name(name), name
    for name in ("kb", "robot2", "eaog-run", "motion_planner_"):
        assert not keys.is_service_name(name), name
