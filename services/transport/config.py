"""Transport settings of one eaog process, and their translation into a ``zenoh.Config``.

Every choice here serves one requirement: a link with 1 s one-way delay must open, keep and
use its sessions. The defaults are the same for routers and clients because the lease only
holds when *both* ends announce it (zenoh keeps a session through a blackout shorter than the
lease only if both ends announce the longer lease).
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import os
from pathlib import Path
from typing import Any, Literal

import msgspec
import zenoh

from eaog.protocol import keys
from eaog.protocol.keys import CallPolicy, Rpc
from eaog.services.persist import STATE_DIR_ENV
from eaog.services.transport.access import (
    CREDENTIALS_ENV,
    TLS_ROOT_CA_ENV,
    AccessError,
    read_credentials,
)

Mode = Literal["client", "peer", "router"]

#: The router's endpoint when nothing says otherwise (zenoh's port, on loopback only).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: Where each mode listens / connects when the config says nothing: loopback only.
_DEFAULT_LISTEN: dict[str, tuple[str, ...]] = {
    "router": (DEFAULT_ENDPOINT,),
    "peer": ("tcp/127.0.0.1:0",),
    "client": (),
}
_DEFAULT_CONNECT: dict[str, tuple[str, ...]] = {
    "router": (),
    "peer": (),
    "client": (DEFAULT_ENDPOINT,),
}


class TransportConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How a process talks to the Zenoh network. Unknown fields are refused (a config file)."""

    #: Services are clients of one router; the router is a Python session in router mode.
    mode: Mode = "client"
    #: Endpoints to connect to. ``None``: a client connects to ``DEFAULT_ENDPOINT``.
    connect: tuple[str, ...] | None = None
    #: Endpoints to listen on. ``None``: a router listens on ``DEFAULT_ENDPOINT``, a peer on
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
    #: delay proxy (seen with zenoh 1.x on one host), and the process set must not depend on
    #: a shared segment.
    shared_memory: bool = False
    #: Off: multicast scouting would let unrelated runs on one host find each other.
    multicast_scouting: bool = False
    #: Off: gossip only helps peers find peers; services are clients of a known router.
    gossip: bool = False
    #: Replies kept per served key for idempotent retries (oldest evicted first), at most
    #: this many and this many bytes (a robot's camera replies are ~1 MB each).
    reply_cache_size: int = 1024
    reply_cache_bytes: int = 64 * 1024 * 1024
    #: Messages waiting per subscribed/served key before new ones are dropped and counted.
    queue_size: int = 256
    #: Larger payloads are not decoded: counted and, for a request, answered ``Rejected``
    #: (a camera frame is ~1.1 MB; a 10 MB string is an attack, not a message).
    max_payload_bytes: int = 4 * 1024 * 1024
    #: Deadline and retries per request kind, by the key table's Rpc name (``plan``,
    #: ``kb_query``...), overriding the table's own policy of that Rpc.
    deadlines: dict[str, CallPolicy] = {}
    #: This process's credentials: a file of one ``user:password`` line that only its user
    #: may read (``transport.access``). ``None``: no authentication (a router with ``users``
    #: refuses the session).
    credentials: str | None = None
    #: Router only: the dictionary of every identity's ``user:password``; with it the router
    #: accepts authenticated sessions only.
    users: str | None = None
    #: Router only: a JSON file of zenoh's ``access_control`` section (made from the key
    #: table by ``transport.access``).
    acl: str | None = None
    #: TLS (``tls/HOST:PORT`` endpoints, between hosts). A client verifies the router's
    #: certificate against this CA (the stack's own, in its access folder: never the
    #: system's); the router presents ``tls_certificate`` with ``tls_private_key``.
    tls_root_ca: str | None = None
    tls_certificate: str | None = None
    tls_private_key: str | None = None
    #: Router only: network interfaces of slow links (a ground station's) on which what
    #: this router forwards is dropped when the link is congested or down, instead of
    #: blocking until it drains: a link that is down must not hold back the robot's own
    #: traffic (the samples dropped there are fetched again by a recovering subscriber,
    #: and requests and replies are asked again).
    slow_links: tuple[str, ...] = ()
    #: A folder where a service keeps the count of what it sent (``sent.SERVICE``), so the
    #: count goes on across its restarts and ``sent == recorded`` still holds after one.
    #: Default ``$EAOG_STATE_DIR`` (the supervisor's state folder); ``None``: not kept.
    state_dir: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in _DEFAULT_LISTEN:
            raise ValueError(f"mode must be client, peer or router, not {self.mode!r}")
        if self.mode != "router" and (self.users is not None or self.acl is not None
                                      or self.slow_links):
            raise ValueError("users, acl and slow_links are a router's settings; a client "
                             "has credentials")
        if (self.tls_certificate is None) != (self.tls_private_key is None):
            raise ValueError("tls_certificate and tls_private_key go together")

        positive = {
            "lease_ms": self.lease_ms, "keep_alive": self.keep_alive,
            "open_timeout_ms": self.open_timeout_ms,
            "connect_retry_init_ms": self.connect_retry_init_ms,
            "connect_retry_max_ms": self.connect_retry_max_ms,
            "block_wait_before_close_ms": self.block_wait_before_close_ms,
            "reply_cache_size": self.reply_cache_size, "queue_size": self.queue_size,
            "max_payload_bytes": self.max_payload_bytes,
            "reply_cache_bytes": self.reply_cache_bytes,
        }
        for name, value in positive.items():
            if value <= 0:
                raise ValueError(f"{name} must be positive, got {value}")
        if self.connect_timeout_ms < -1:
            raise ValueError("connect_timeout_ms must be -1 (forever) or >= 0")
        if self.connect_retry_max_ms < self.connect_retry_init_ms:
            raise ValueError("connect_retry_max_ms must be >= connect_retry_init_ms")
        unknown = sorted(set(self.deadlines) - set(keys.RPC_BY_NAME))
        if unknown:
            raise ValueError(f"deadlines for unknown requests {unknown}; known: "
                             f"{', '.join(sorted(keys.RPC_BY_NAME))}")

    def policy(self, rpc: Rpc[Any, Any]) -> CallPolicy:
        """How long a call of ``rpc`` may take: this config's override, else the table's."""
        return self.deadlines.get(rpc.name, rpc.deadline)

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
    if cfg.slow_links:
        settings["qos/network"] = [{
            "id": "slow-links", "interfaces": list(cfg.slow_links),
            "messages": ["put", "delete"], "flows": ["egress"],
            "overwrite": {"congestion_control": "drop"}}]
    if cfg.credentials is not None:
        own = read_credentials(cfg.credentials)
        settings["transport/auth/usrpwd/user"] = own.user
        settings["transport/auth/usrpwd/password"] = own.password
    if cfg.users is not None:
        if not Path(cfg.users).is_file():
            raise AccessError(f"users {cfg.users}: no such file")
        settings["transport/auth/usrpwd/dictionary_file"] = cfg.users
    if cfg.acl is not None:
        try:
            settings["access_control"] = json.loads(Path(cfg.acl).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise AccessError(f"acl {cfg.acl}: {exc}") from exc
    if cfg.mode == "client" and cfg.tls_root_ca is None and any(
            e.startswith("tls/") for e in cfg.connect_endpoints):
        raise AccessError(f"a tls/ endpoint needs tls_root_ca (--tls-root-ca FILE or "
                          f"${TLS_ROOT_CA_ENV}): the stack's CA, from its access folder")
    tls = {"root_ca_certificate": cfg.tls_root_ca, "listen_certificate": cfg.tls_certificate,
           "listen_private_key": cfg.tls_private_key}
    for name, path in tls.items():
        if path is not None:
            if not Path(path).is_file():
                raise AccessError(f"TLS {name} {path}: no such file")
            settings[f"transport/link/tls/{name}"] = path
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
                        help=f"router endpoint, repeatable (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help="TOML file of TransportConfig fields")
    parser.add_argument("--credentials", type=Path, metavar="FILE",
                        help=f"this process's USER:PASSWORD file (default ${CREDENTIALS_ENV}, "
                             "which the supervisor sets for each service)")
    parser.add_argument("--tls-root-ca", type=Path, metavar="FILE",
                        help=f"the stack's CA, for tls/ endpoints (default ${TLS_ROOT_CA_ENV})")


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
    credentials = getattr(args, "credentials", None) or os.environ.get(CREDENTIALS_ENV)
    root_ca = getattr(args, "tls_root_ca", None) or os.environ.get(TLS_ROOT_CA_ENV)
    kept = os.environ.get(STATE_DIR_ENV)
    if kept and config.state_dir is None and config.mode != "router":
        config = msgspec.structs.replace(config, state_dir=kept)
    try:
        if credentials and config.mode != "router":
            config = msgspec.structs.replace(config, credentials=str(credentials))
        if root_ca and config.mode != "router":
            config = msgspec.structs.replace(config, tls_root_ca=str(root_ca))
    except ValueError as exc:
        parser.error(str(exc))
    return config
