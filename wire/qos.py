"""Per-key Zenoh publication options, as plain strings (mapped to zenoh enums in :mod:`session.zconf`)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["QOS", "QoS"]


@dataclass(frozen=True)
class QoS:
    """Zenoh publication options for one key, as plain strings (mapped to zenoh enums in ``zconf``).

    reliability : ``"reliable"`` or ``"best_effort"``
    congestion_control : ``"block"`` (never dropped; the publisher waits) or ``"drop"`` (newest wins)
    priority : zenoh priority name (``"real_time"`` ... ``"background"``)
    express : send without batching (lower latency)
    """

    reliability: str
    congestion_control: str
    priority: str
    express: bool


# Per-key choices (see docs/protocol.md, "QoS"):
QOS: dict[str, QoS] = {
    # Poses and commands are streams where only the newest value matters: never block the
    # publisher's loop (DROP); commands get the highest priority, poses the next.  They are batched
    # (express off): an express put is one write per message, about 6x the CPU of a batched one,
    # which a tracker driving a thousand carts cannot afford; on an idle link a batch leaves at once.
    "pose": QoS("best_effort", "drop", "interactive_high", False),
    "cmd": QoS("best_effort", "drop", "real_time", False),
    # References and status transitions must not be lost: reliable, and block rather than drop;
    # they are rare, so they are sent at once (express).
    "reference": QoS("reliable", "block", "interactive_low", True),
    "status": QoS("reliable", "block", "interactive_low", True),
    # Periodic monitoring streams: a lost sample is replaced by the next one.
    "telemetry": QoS("best_effort", "drop", "data", False),
    "stats": QoS("best_effort", "drop", "data_low", False),
}
