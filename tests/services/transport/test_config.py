"""TransportConfig: loopback defaults, strict decoding, and what reaches zenoh."""

from __future__ import annotations

import json

import msgspec
import pytest

from eaog.protocol import keys
from eaog.protocol.keys import CallPolicy
from eaog.services.transport import TransportConfig, to_zenoh
from eaog.services.transport.config import is_loopback_endpoint


def test_defaults_bind_and_connect_on_loopback_only() -> None:
    router, client, peer = (TransportConfig(mode=m) for m in ("router", "client", "peer"))
    assert router.listen_endpoints == ("tcp/127.0.0.1:7447",)
    assert router.connect_endpoints == ()
    assert client.connect_endpoints == ("tcp/127.0.0.1:7447",)
    assert client.listen_endpoints == ()
    for cfg in (router, client, peer):
        for endpoint in (*cfg.listen_endpoints, *cfg.connect_endpoints):
            assert is_loopback_endpoint(endpoint), endpoint


def test_zenoh_config_carries_the_slow_link_settings() -> None:
    conf = to_zenoh(TransportConfig(mode="client", connect=("tcp/127.0.0.1:9999",)))

    def get(path: str) -> object:
        return json.loads(conf.get_json(path))

    assert get("mode") == "client"
    assert get("connect/endpoints") == ["tcp/127.0.0.1:9999"]
    assert get("transport/link/tx/lease") == 20_000
    assert get("transport/link/tx/keep_alive") == 4
    assert get("transport/unicast/open_timeout") == 30_000
    assert get("transport/unicast/accept_timeout") == 30_000
    assert get("transport/link/tx/queue/congestion_control/block/wait_before_close") \
        == 30_000_000  # microseconds
    assert get("connect/timeout_ms") == 30_000
    assert get("connect/retry") == {"period_init_ms": 250, "period_max_ms": 2000,
                                    "period_increase_factor": 2.0}
    assert get("transport/shared_memory/enabled") is False
    assert get("scouting/multicast/enabled") is False
    assert get("scouting/gossip/enabled") is False


def test_router_config_listens_and_skips_client_connect_settings() -> None:
    conf = to_zenoh(TransportConfig(mode="router"))
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("mode")) == "router"


def test_config_files_refuse_unknown_fields_and_bad_values() -> None:
    with pytest.raises(msgspec.ValidationError, match="unknown field"):
        msgspec.toml.decode(b'lease = 5000\n', type=TransportConfig)
    with pytest.raises(msgspec.ValidationError, match="lease_ms must be positive"):
        msgspec.toml.decode(b'lease_ms = 0\n', type=TransportConfig)
    with pytest.raises(msgspec.ValidationError):
        msgspec.toml.decode(b'mode = "broker"\n', type=TransportConfig)
    with pytest.raises(ValueError, match="connect_timeout_ms"):
        TransportConfig(connect_timeout_ms=-2)
    decoded = msgspec.toml.decode(b'mode = "router"\nlisten = ["tcp/127.0.0.1:1"]\n',
                                  type=TransportConfig)
    assert decoded.listen_endpoints == ("tcp/127.0.0.1:1",)


def test_deadlines_override_the_tables_policy_by_request_name() -> None:
    decoded = msgspec.toml.decode(
        b'[deadlines.plan]\ndeadline_s = 5.0\n[deadlines.kb_query]\ndeadline_s = 2.0\n'
        b'retries = 0\n', type=TransportConfig)
    assert decoded.deadlines == {"plan": CallPolicy(deadline_s=5.0),
                                 "kb_query": CallPolicy(deadline_s=2.0, retries=0)}
    assert decoded.policy(keys.PLAN) == CallPolicy(deadline_s=5.0, retries=2)
    assert decoded.policy(keys.KB_QUERY) == CallPolicy(deadline_s=2.0, retries=0)
    for rpc in keys.RPCS:  # everything else keeps the table's policy
        if rpc.name not in ("plan", "kb_query"):
            assert decoded.policy(rpc) is rpc.deadline, rpc.name
    assert TransportConfig().deadlines == {}


def test_config_files_refuse_bad_deadlines_and_removed_fields() -> None:
    with pytest.raises(msgspec.ValidationError, match="unknown requests"):
        msgspec.toml.decode(b'[deadlines.nope]\ndeadline_s = 5.0\n', type=TransportConfig)
    with pytest.raises(msgspec.ValidationError, match="deadline_s > 0"):
        msgspec.toml.decode(b'[deadlines.plan]\ndeadline_s = 0.0\n', type=TransportConfig)
    with pytest.raises(msgspec.ValidationError, match="unknown field"):
        msgspec.toml.decode(b'[deadlines.plan]\ndeadline_s = 1.0\nattempts = 3\n',
                            type=TransportConfig)
    with pytest.raises(msgspec.ValidationError, match="unknown field"):  # now Topic.droppable
        msgspec.toml.decode(b'drop_when_congested = ["joint_states"]\n', type=TransportConfig)
    with pytest.raises(ValueError, match="unknown requests"):
        TransportConfig(deadlines={"nope": CallPolicy(deadline_s=1.0)})


@pytest.mark.parametrize(("endpoint", "loopback"), [
    ("tcp/127.0.0.1:7447", True), ("tcp/[::1]:7447", True), ("tcp/localhost:7447", True),
    ("tcp/0.0.0.0:7447", False), ("tcp/[::]:7447", False), ("tcp/10.1.2.3:7447", False),
    ("tcp/example.org:7447", False),
])
def test_is_loopback_endpoint(endpoint: str, loopback: bool) -> None:
    assert is_loopback_endpoint(endpoint) is loopback


def test_a_routers_slow_links_drop_rather_than_block_and_a_client_has_none() -> None:
    """What the router forwards on a slow link's interface is dropped when the link is
    congested or down (recovered later), so it never holds back the stack's own traffic."""
    config = to_zenoh(TransportConfig(mode="router", slow_links=("vr-1a2b3c",)))
    (rule,) = json.loads(config.get_json("qos/network"))
    assert rule["interfaces"] == ["vr-1a2b3c"] and rule["flows"] == ["egress"]
    assert rule["overwrite"]["congestion_control"] == "drop"
    assert set(rule["messages"]) == {"put", "delete"}
    assert json.loads(to_zenoh(TransportConfig(mode="router")).get_json("qos/network")) == []
    with pytest.raises(ValueError, match="slow_links are a router's settings"):
        TransportConfig(slow_links=("eth0",))
