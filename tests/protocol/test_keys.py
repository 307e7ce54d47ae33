"""The key-expression table: canonical templates, no accidental overlaps, one owner per
channel, strict building, and a valid default policy per request kind."""

from __future__ import annotations

import itertools
import math
import string
from typing import Any

import msgspec
import pytest
import zenoh

from eaog.protocol import keys
from eaog.protocol.keys import CallPolicy, Channel, Pattern, Rpc
from eaog.protocol.messages import WIRE_TYPES
from eaog.services.transport import TransportConfig

#: Every key expression the table produces: each channel, and the liveliness tokens.
TEMPLATES: list[tuple[str, str]] = [
    *((c.name, c.wildcard()) for c in keys.CHANNELS), (keys.ALIVE.name, keys.ALIVE.wildcard())]


def filled(channel: Channel[Any], value: str = "x", robot: str = "r2-b") -> dict[str, str]:
    """Every field of ``channel`` set to ``value``, but a robot id to ``robot``."""
    return {f: robot if f == "robot" else value for f in channel.fields}


@pytest.mark.parametrize(("name", "wildcard"), TEMPLATES, ids=[n for n, _ in TEMPLATES])
def test_templates_are_canonical_key_expressions(name: str, wildcard: str) -> None:
    assert str(zenoh.KeyExpr.autocanonize(wildcard)) == wildcard
    assert wildcard.startswith(keys.ROOT + "/")
    assert zenoh.KeyExpr(keys.EVERYTHING).includes(zenoh.KeyExpr(wildcard)), name


def test_unrelated_channels_do_not_intersect() -> None:
    for (a, wa), (b, wb) in itertools.combinations(TEMPLATES, 2):
        assert not zenoh.KeyExpr(wa).intersects(zenoh.KeyExpr(wb)), (
            f"{a} ({wa}) overlaps {b} ({wb})")


def test_channel_and_request_names_are_unique_and_complete() -> None:
    names = [c.name for c in keys.CHANNELS] + [keys.ALIVE.name]
    assert len(names) == len(set(names))
    assert len(keys.CHANNELS) == len(keys.TOPICS) + 2 * len(keys.RPCS)
    assert len({id(c) for c in keys.CHANNELS}) == len(keys.CHANNELS)
    assert len(keys.RPC_BY_NAME) == len(keys.RPCS)
    for rpc in keys.RPCS:
        assert keys.RPC_BY_NAME[rpc.name] is rpc
    assert {t.pattern for t in keys.TOPICS} == {Pattern.PUBSUB}
    assert all(isinstance(t, keys.Topic) for t in keys.TOPICS)


@pytest.mark.parametrize("rpc", keys.RPCS, ids=lambda r: r.name)
def test_every_rpc_pairs_its_request_and_reply_channels(rpc: Rpc[Any, Any]) -> None:
    requests, replies = rpc.requests, rpc.replies
    assert (requests.name, replies.name) == (f"{rpc.name}_req", f"{rpc.name}_rep")
    assert (requests.template, replies.template) == (f"{rpc.template}/req",
                                                     f"{rpc.template}/rep")
    assert (requests.pattern, replies.pattern) == (Pattern.REQUEST, Pattern.REPLY)
    assert (requests.message, replies.message) == (rpc.request, rpc.reply)
    assert requests.fields == replies.fields == rpc.fields
    # Who serves a request answers it.
    assert requests.owner == replies.owner == rpc.owner
    fields = filled(requests)
    assert requests.owner_of(**fields) == replies.owner_of(**fields) == rpc.owner_of(**fields)
    # Requests and replies are counted (sent == recorded) and retried by id: never dropped.
    assert not requests.droppable and not replies.droppable
    for caller in rpc.callers:
        assert caller in (keys.OPERATOR, keys.CONSOLE) or keys.is_service_name(
            caller.format(agent="right_arm", robot="pr2")), (
            rpc.name, caller)


def test_every_wire_type_travels_on_some_channel() -> None:
    carried = {c.message for c in keys.CHANNELS}
    # ServiceHealth was never published and is leaving the protocol.
    expected = {t for t in WIRE_TYPES if t.__name__ != "ServiceHealth"}
    assert expected <= carried
    assert carried <= set(WIRE_TYPES)  # nothing travels that the protocol does not list
    assert "ServiceHealth" not in {t.__name__ for t in carried}


def test_no_channel_may_drop_what_the_recorder_counts() -> None:
    # Joint states come once per executed trajectory: each counts, none supersedes another.
    assert not keys.JOINT_STATES.droppable
    assert [c for c in keys.CHANNELS if c.droppable] == []


def test_key_builds_and_validates() -> None:
    assert keys.PLAN.requests.key(robot="pr2", agent="right_arm") == \
        "eaog/mp/pr2/right_arm/plan/req"
    assert keys.PLAN.replies.key(robot="pr2", agent="left_arm") == "eaog/mp/pr2/left_arm/plan/rep"
    assert keys.EXECUTE.requests.key(robot="tiago-2", agent="arm") == \
        "eaog/robot/tiago-2/arm/execute/req"
    assert keys.KB_SNAPSHOT.key() == "eaog/kb/snapshot"
    assert keys.STATS.requests.key(service="robot") == "eaog/stats/robot/req"
    assert keys.ALIVE.key(service="kb") == "eaog/alive/kb"
    assert keys.ALIVE.wildcard() == "eaog/alive/*"
    with pytest.raises(ValueError, match="takes"):
        keys.PLAN.requests.key()  # missing field
    with pytest.raises(ValueError, match="takes"):
        keys.KB_SNAPSHOT.key(agent="right_arm")  # extra field
    with pytest.raises(ValueError, match="takes"):
        keys.PLAN.requests.key(robot="pr2", agent="right_arm", service="robot")
    with pytest.raises(ValueError, match="takes"):
        keys.ALIVE.key()
    for bad in ("a/**", "**", "*", "", "a b", "right/arm"):
        with pytest.raises(ValueError, match="plain key segment"):
            keys.PLAN.requests.key(robot="pr2", agent=bad)
        with pytest.raises(ValueError, match="plain key segment"):
            keys.ALIVE.key(service=bad)
    # A robot id has no '_' nor '.': identities join it to an agent's name and split again.
    for bad in ("pr2_a", "pr2.a"):
        with pytest.raises(ValueError, match="not a robot id"):
            keys.ROBOT_STATE.requests.key(robot=bad)


def test_channel_of_finds_the_channel_of_every_key_it_builds() -> None:
    for channel in keys.CHANNELS:
        assert keys.channel_of(channel.key(**filled(channel))) is channel, channel
        assert keys.channel_of(channel.key(**filled(channel, "motion_planner_2.a-b"))) \
            is channel
    assert keys.channel_of("eaog/mp/pr2/right_arm/plan/req") is keys.PLAN.requests
    assert keys.channel_of("eaog/robot/pr2/camera/image") is keys.CAMERA_IMAGE
    assert keys.channel_of("eaog/stats/kb/rep") is keys.STATS.replies
    assert keys.channel_of("eaog/tp/status") is keys.PLANNER_STATUS
    # A placeholder is exactly one segment; nothing outside the table matches.
    assert keys.channel_of("eaog/mp/pr2/right/arm/plan/req") is None
    assert keys.channel_of("eaog/mp/pr2//plan/req") is None
    assert keys.channel_of("eaog/mp/right_arm/plan/req") is None  # no robot: not a key
    assert keys.channel_of("eaog/kb/snapshot/extra") is None
    assert keys.channel_of("eaog/kb/query") is None
    assert keys.channel_of("eaog/alive/kb") is None  # a token, never a sample
    assert keys.channel_of("eaog/health/kb") is None  # gone from the table
    assert keys.channel_of("other/kb/snapshot") is None


def test_every_channel_has_one_owning_service() -> None:
    assert keys.PLAN.owner_of(robot="pr2", agent="left_arm") == "motion_planner_pr2_left_arm"
    assert keys.PLAN.requests.owner_of(robot="a-1", agent="arm") == "motion_planner_a-1_arm"
    assert keys.STATS.owner_of(service="robot_pr2") == "robot_pr2"
    assert keys.EXECUTE.owner_of(robot="pr2", agent="left_arm") == "robot_pr2"
    assert keys.TRUTH.owner_of(robot="panda") == "world"  # one world, every robot in it
    assert keys.WORLD_EXECUTE.owner_of(robot="pr2", agent="base") == "world"
    assert keys.KB_SNAPSHOT.owner_of() == "knowledge_base"
    assert keys.KB_QUERY.owner_of() == "knowledge_base"
    assert keys.MISSION.owner_of() == "task_planner"
    for channel in keys.CHANNELS:
        # The owner is named by the key alone: its placeholders are the key's fields.
        owner_fields = {f for _, f, _, _ in string.Formatter().parse(channel.owner) if f}
        assert owner_fields <= set(channel.fields), channel
        owner = channel.owner_of(**filled(channel, "right_arm", "pr2"))
        assert channel.owner == "{service}" or keys.is_service_name(owner), (channel, owner)


def test_service_names() -> None:
    for name in ("world", "robot_pr2", "robot_tiago-2", "perception", "knowledge_base",
                 "tmp_interface", "task_planner", "motion_planner_pr2_right_arm",
                 "motion_planner_a_b_c"):
        assert keys.is_service_name(name), name
    for name in ("kb", "robot", "robot2", "eaog-run", "motion_planner_", "motion_planner_arm",
                 "client", "recorder", ""):
        assert not keys.is_service_name(name), name


@pytest.mark.parametrize("rpc", keys.RPCS, ids=lambda r: r.name)
def test_every_rpc_has_a_valid_default_policy(rpc: Rpc[Any, Any]) -> None:
    policy = rpc.deadline
    assert isinstance(policy, CallPolicy)
    assert math.isfinite(policy.deadline_s) and policy.deadline_s > 0
    assert isinstance(policy.retries, int) and policy.retries >= 0
    # It survives the config file's validation too (a TOML override has the same shape).
    assert msgspec.convert(msgspec.to_builtins(policy), CallPolicy) == policy
    assert TransportConfig().policy(rpc) is policy


def test_call_policy_refuses_impossible_values() -> None:
    assert CallPolicy(deadline_s=5).retries == 2
    for deadline_s, retries in ((0.0, 2), (-1.0, 2), (math.nan, 2), (1.0, -1)):
        with pytest.raises(ValueError, match="deadline_s > 0"):
            CallPolicy(deadline_s=deadline_s, retries=retries)


def test_config_deadlines_are_checked_against_the_table() -> None:
    override = CallPolicy(deadline_s=5)
    config = TransportConfig(deadlines={"plan": override})
    assert config.policy(keys.PLAN) == CallPolicy(deadline_s=5, retries=2)
    assert config.policy(keys.KB_QUERY) is keys.KB_QUERY.deadline
    with pytest.raises(ValueError, match="unknown requests"):
        TransportConfig(deadlines={"nope": override})
    with pytest.raises(ValueError, match="unknown requests"):
        TransportConfig(deadlines={"plan_req": override})  # a channel's name, not the Rpc's


def test_what_the_console_hears_covers_the_planners_keys_and_the_hyper_arcs() -> None:
    """Every Task Planner key and both of the action RPC's are in what the console hears;
    nothing of the motion planners' or the robot's."""
    heard = keys.CONSOLE_HEARS
    for entry in (keys.PLANNER_STATUS, keys.PENDING_DECISION, keys.DECISION_TAKEN,
                  keys.MISSION_GRAPH):
        assert any(keys.includes(h, entry.template) for h in heard), entry.template
    for key in (keys.ACTION.requests.template, keys.ACTION.replies.template,
                keys.MISSION.requests.template):
        assert any(keys.includes(h, key) for h in heard), key
    assert not any(keys.includes(h, keys.PLAN.requests.key(robot="pr2", agent="base"))
                   for h in heard)
