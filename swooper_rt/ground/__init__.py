"""The authenticated ground link: command server and status publisher on the drone,
``swooper-ctl`` on the ground station (ZMQ, CURVE + ZAP)."""

from swooper_rt.ground.protocol import (
    COMMANDS,
    PROTOCOL_VERSION,
    Command,
    GraspTarget,
    ProtocolError,
    Reply,
)
from swooper_rt.ground.server import (
    CommandServer,
    LinkSecurity,
    ServerCounters,
    is_loopback_endpoint,
    resolve_security,
)

__all__ = [
    "COMMANDS",
    "PROTOCOL_VERSION",
    "Command",
    "CommandServer",
    "GraspTarget",
    "LinkSecurity",
    "ProtocolError",
    "Reply",
    "ServerCounters",
    "is_loopback_endpoint",
    "resolve_security",
]
