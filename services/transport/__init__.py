"""The transport layer: the only package of eaog that imports zenoh.

Services talk through :class:`Node` (typed pub/sub, idempotent request/reply as pairs of
``…/req`` and ``…/rep`` samples, liveliness); ``eaog.services.transport.router`` is the
stack's router (not imported here, so ``python -m`` runs it without a double import);
:class:`TransportConfig` holds every zenoh setting in one place.
"""

from eaog.services.transport.config import TransportConfig, to_zenoh
from eaog.services.transport.node import (
    Counters,
    DeadlineExceeded,
    Node,
    NodeClosed,
    ServicesMissing,
)

__all__ = [
    "Counters",
    "DeadlineExceeded",
    "Node",
    "NodeClosed",
    "ServicesMissing",
    "TransportConfig",
    "to_zenoh",
]
