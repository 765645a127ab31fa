"""A tracker sharing one fleet with others: a :class:`tracker.node.TrackerNode` whose core runs the
:class:`tracker.fleet.ownership.FleetOwnership` policy, joined to the fleet by a
:class:`tracker.fleet.member.FleetMember`.

Run with ``refcart tracker --fleet`` (see ``docs/deploy.md``).
"""

from __future__ import annotations

import json
import logging
from typing import Any

from tracker.core import TrackerCore
from tracker.fleet.claims import DEFAULT_SETTLE, DEFAULT_STALL_LIMIT
from tracker.fleet.member import FleetMember
from tracker.fleet.ownership import FleetOwnership
from tracker.node import TrackerNode
from tracker.params import TrackerParams
from wire.keys import Keys
from wire.payloads import Status

__all__ = ["FleetTrackerNode"]

log = logging.getLogger("refcart.fleet")


class FleetTrackerNode(TrackerNode):
    """A tracker that shares the fleet with the other ``--fleet`` trackers under the same prefix.

    Parameters
    ----------
    session : zenoh.Session
    params : TrackerParams, optional
    keys : Keys, optional
    settle, stall_limit : float
        [s] see :class:`tracker.fleet.claims.ClaimArbiter`.
    """

    def __init__(self, session: Any, params: TrackerParams | None = None, keys: Keys | None = None,
                 settle: float = DEFAULT_SETTLE, stall_limit: float = DEFAULT_STALL_LIMIT, **kw: Any):
        params = params or TrackerParams()
        keys = keys or Keys()
        policy = FleetOwnership(params.tracker_id)
        core = TrackerCore(params, policy=policy)
        super().__init__(session, params, keys, core=core, **kw)
        self.member = FleetMember(session, keys, self.tid, settle=settle, stall_limit=stall_limit)
        n = self.member.catch_up(policy.standby.continue_goal, want=policy.wants)
        if n:
            log.info("caught up with %d running reference(s)", n)
        policy.join(self.member)
        self.member.status_listener = self._observe_status
        self.member.announce()

    def _observe_status(self, payload: bytes) -> None:
        """Another tracker's status (Zenoh thread): the goal board keeps it for robots it has recorded."""
        try:
            st = Status.from_dict(json.loads(payload))
        except (ValueError, TypeError, RecursionError):  # ProtocolError is a ValueError
            return
        self.goals.observe(st, payload)

    def close(self) -> None:
        self.member.close()
        super().close()

