"""Transport settings of one eaog process, and their translation into a ``zenoh.Config``.

Every choice here serves one requirement (DESIGN.md §3): a link with 1 s one-way delay must
open, keep and use its sessions. The defaults are the same for routers and clients because
the lease only holds when *both* ends announce it (FACTS.md).
"""

from __future__ import annotations

import argparse
import ipaddress
import json
from pathlib import Path
from typing import Any, Literal

import msgspec
import zenoh

Mode = Literal["client", "peer", "router"]

#: Where each mode listens / connects when the config says nothing: loopback only.
_DEFAULT_LISTEN: dict[str, tuple[str, ...]] = {
    "router": ("tcp/127.0.0.1:7447",),
    "peer": ("tcp/127.0.0.1:0",),
    "client": (),
}
_DEFAULT_CONNECT: dict[str, tuple[str, ...]] = {
    "router": (),
    "peer": (),
    "client": ("tcp/127.0.0.1:7447",),
}


class CallPolicy(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How long one kind of request may take, and how often it is re-sent (same id) inside
    that time: an attempt lasts ``deadline_s / (retries + 1)``."""

    deadline_s: float
    retries: int = 2

    def __post_init__(self) -> None:
        if self.deadline_s <= 0 or self.retries < 0:
            raise ValueError(f"need deadline_s > 0 and retries >= 0, got {self.deadline_s}, "
                             f"{self.retries}")


class Deadlines(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Deadlines of every request kind. Each attempt must outlast one round trip plus the
    work (at 1 s one-way delay a round trip is 2 s): planning is capped at 5 s a request by
    the TMP Interface, so a plan attempt of 10 s holds; attempts are short enough that a
    restarted service (a motion planner back after ~5 s) is asked again soon."""

    kb: CallPolicy = CallPolicy(deadline_s=20.0, retries=3)
    robot: CallPolicy = CallPolicy(deadline_s=20.0, retries=3)  # joints, ground truth
    camera: CallPolicy = CallPolicy(deadline_s=30.0, retries=2)
    plan: CallPolicy = CallPolicy(deadline_s=120.0, retries=11)
    execute: CallPolicy = CallPolicy(deadline_s=120.0, retries=5)
    perceive: CallPolicy = CallPolicy(deadline_s=60.0, retries=2)
    #: One hyper-arc: every motion planned (several per action) and executed.
    action: CallPolicy = CallPolicy(deadline_s=1800.0, retries=5)
    mission: CallPolicy = CallPolicy(deadline_s=86400.0, retries=0)
    stats: CallPolicy = CallPolicy(deadline_s=10.0, retries=4)

    def policy(self, request_name: str) -> CallPolicy:
        """The policy of a request key of the protocol table (``plan_req`` -> ``plan``)."""
        kind = _POLICY_OF.get(request_name)
        if kind is None:
            raise KeyError(f"no deadline policy for request {request_name!r}")
        policy: CallPolicy = getattr(self, kind)
        return policy


_POLICY_OF: dict[str, str] = {
    "kb_query_req": "kb", "kb_update_req": "kb", "kb_detect_req": "kb",
    "robot_state_req": "robot", "truth_req": "robot", "camera_req": "camera",
    "plan_req": "plan", "execute_req": "execute", "perceive_req": "perceive",
    "action_req": "action", "mission_req": "mission", "stats_req": "stats",
}


class TransportConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How a process talks to the Zenoh network. Unknown fields are refused (a config file)."""

    #: Services are clients of one router (DESIGN.md §2); the router is a Python session.
    mode: Mode = "client"
    #: Endpoints to connect to. ``None``: a client connects to ``tcp/127.0.0.1:7447``.
    connect: tuple[str, ...] | None = None
    #: Endpoints to listen on. ``None``: a router listens on ``tcp/127.0.0.1:7447``, a peer on
    #: an ephemeral loopback port, a client nowhere. Never ``0.0.0.0`` unless written here.
    listen: tuple[str, ...] | None = None
    #: Lease announced to the other end (both ends use it). 20 s rather than zenoh's 10 s: a
    #: transport whose receiving side stalls (a blocked callback blocks the whole link's rx,
    #: see node.py) or a link blackout shorter than this keeps its session; a process that
    #: dies is still noticed at once because its TCP connection closes.
    lease_ms: int = 20_000
    #: Keep-alives per lease (zenoh's 4, ITU-T G.8013): one every 5 s, so at 1 s one-way
    #: delay about three may be lost before the lease expires.
    keep_alive: int = 4
    #: Open *and* accept timeout of a unicast session. Opening takes 2 round trips (4 one-way
    #: delays): 4 s at 1 s one-way; zenoh's 10 s fails at 3 s one-way, 30 s holds to ~7 s.
    open_timeout_ms: int = 30_000
    #: How long ``zenoh.open`` waits for the router (zenoh's client default 0 fails at once
    #: if the router is not up yet); -1 waits forever.
    connect_timeout_ms: int = 30_000
    #: Reconnection back-off: first try after this, doubling up to ``connect_retry_max_ms``.
    #: Also used after a router restart, when clients reconnect on their own.
    connect_retry_init_ms: int = 250
    connect_retry_max_ms: int = 2_000
    #: With congestion control BLOCK zenoh closes the transport when its queue stays full this
    #: long (zenoh's default 5 s). 30 s rides out a burst on a slow link; a dead link is
    #: closed by the lease instead.
    block_wait_before_close_ms: int = 30_000
    #: Off: on one host payloads >= ~3 KB would go through shared memory and bypass a TCP
    #: delay proxy (FACTS.md), and the process set must not depend on a shared segment.
    shared_memory: bool = False
    #: Off: multicast scouting would let unrelated runs on one host find each other.
    multicast_scouting: bool = False
    #: Off: gossip only helps peers find peers; services are clients of a known router.
    gossip: bool = False
    #: Key-table names whose samples may be dropped under congestion (congestion control
    #: DROP): periodic streams in which the next sample supersedes the last. All else BLOCKs.
    drop_when_congested: tuple[str, ...] = ("joint_states", "health")
    #: Replies kept per served key for idempotent retries (oldest evicted first).
    reply_cache_size: int = 1024
    #: Messages waiting per subscribed/served key before new ones are dropped and counted.
    queue_size: int = 256
    #: Deadline and retries of each kind of request (``Node.ask``).
    deadlines: Deadlines = Deadlines()

    def __post_init__(self) -> None:
        if self.mode not in _DEFAULT_LISTEN:
            raise ValueError(f"mode must be client, peer or router, not {self.mode!r}")
        positive = {
            "lease_ms": self.lease_ms, "keep_alive": self.keep_alive,
            "open_timeout_ms": self.open_timeout_ms,
            "connect_retry_init_ms": self.connect_retry_init_ms,
            "connect_retry_max_ms": self.connect_retry_max_ms,
            "block_wait_before_close_ms": self.block_wait_before_close_ms,
            "reply_cache_size": self.reply_cache_size, "queue_size": self.queue_size,
        }
        for name, value in positive.items():
            if value <= 0:
                raise ValueError(f"{name} must be positive, got {value}")
        if self.connect_timeout_ms < -1:
            raise ValueError("connect_timeout_ms must be -1 (forever) or >= 0")
        if self.connect_retry_max_ms < self.connect_retry_init_ms:
            raise ValueError("connect_retry_max_ms must be >= connect_retry_init_ms")

    @property
    def listen_endpoints(self) -> tuple[str, ...]:
        """The endpoints actually listened on, after the mode's default."""
        return _DEFAULT_LISTEN[self.mode] if self.listen is None else self.listen

    @property
    def connect_endpoints(self) -> tuple[str, ...]:
        """The endpoints actually connected to, after the mode's default."""
        return _DEFAULT_CONNECT[self.mode] if self.connect is None else self.connect


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether ``proto/host:port`` names a loopback address (``localhost`` counts)."""
    _, _, address = endpoint.partition("/")
    host = address.rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def to_zenoh(cfg: TransportConfig) -> zenoh.Config:
    """The ``zenoh.Config`` for ``cfg``. Whole objects are inserted where the parent may be
    ``null`` (``connect/retry``): ``insert_json5`` fails with "unknown key" otherwise."""
    settings: dict[str, Any] = {
        "mode": cfg.mode,
        "connect/endpoints": list(cfg.connect_endpoints),
        "listen/endpoints": list(cfg.listen_endpoints),
        "scouting/multicast/enabled": cfg.multicast_scouting,
        "scouting/gossip/enabled": cfg.gossip,
        "transport/shared_memory/enabled": cfg.shared_memory,
        "transport/link/tx/lease": cfg.lease_ms,
        "transport/link/tx/keep_alive": cfg.keep_alive,
        "transport/unicast/open_timeout": cfg.open_timeout_ms,
        "transport/unicast/accept_timeout": cfg.open_timeout_ms,
        # zenoh counts this one in microseconds.
        "transport/link/tx/queue/congestion_control/block/wait_before_close":
            cfg.block_wait_before_close_ms * 1000,
    }
    if cfg.mode != "router":
        settings["connect/timeout_ms"] = cfg.connect_timeout_ms
        settings["connect/retry"] = {
            "period_init_ms": cfg.connect_retry_init_ms,
            "period_max_ms": cfg.connect_retry_max_ms,
            "period_increase_factor": 2,
        }
    conf = zenoh.Config()
    for path, value in settings.items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def add_transport_arguments(parser: argparse.ArgumentParser) -> None:
    """The transport flags every client process takes, in one place: ``--config FILE`` (TOML
    of TransportConfig fields) layered under ``--connect ENDPOINT`` (repeatable)."""
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="router endpoint, repeatable (default tcp/127.0.0.1:7447)")
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help="TOML file of TransportConfig fields")


def transport_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace,
                        base: TransportConfig | None = None) -> TransportConfig:
    """The config the flags of :func:`add_transport_arguments` describe: file, then flags;
    a bad file is a usage error naming it."""
    config = base or TransportConfig()
    if getattr(args, "config", None) is not None:
        try:
            config = msgspec.toml.decode(args.config.read_bytes(), type=TransportConfig)
        except (OSError, msgspec.DecodeError, ValueError) as exc:
            parser.error(f"{args.config}: {exc}")
    if getattr(args, "connect", None):
        config = msgspec.structs.replace(config, connect=tuple(args.connect))
    return config
