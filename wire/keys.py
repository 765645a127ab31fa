"""Key expressions and the robot-id rule: every key any refcart process uses is built here.

Layout under the prefix ``P`` (default ``refcart``)::

    P/<robot>/{pose,cmd,reference,telemetry,status}   per-robot streams
    P/alive/robot/<robot>, P/alive/tracker/<id>       liveliness tokens
    P/tracker/<id>/stats                              tracker loop statistics
    P/claim/<robot>/<tracker>                         fleet claim tokens (liveliness)
    P/fleet/member/<tracker>                          fleet membership tokens (liveliness)
    P/fleet/reference/<robot>                         queryable of a fleet's current references
    P/fleet/epoch/<robot>/<tracker>/<epoch>           claim records: the epoch of a claim (liveliness)
    P/tracker/<id>/goals                              queryable of a tracker's goal states
    P/batch/<sender>/{pose,cmd,telemetry}             batched poses / commands / a tracker's telemetry

A robot id (and a tracker id) is 1-64 characters of ``[A-Za-z0-9_.-]`` starting with a letter, a digit
or ``_`` (so it is never taken for a command-line flag), and not one of :data:`RESERVED_ROBOT_IDS`,
the first segments the layout above uses for other things.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from wire.errors import ProtocolError

__all__ = ["DEFAULT_MAX_ROBOTS", "DEFAULT_PREFIX", "RESERVED_ROBOT_IDS", "ROBOT_ID_PATTERN", "Keys",
           "validate_prefix", "validate_robot_id"]

DEFAULT_PREFIX = "refcart"
#: [-] robot ids one process (a tracker, the service) keeps state for; a flood of new ids past it is refused
DEFAULT_MAX_ROBOTS = 10_000
#: first key segments that are not robots (``P/alive``, ``P/tracker``, ``P/claim``, ``P/fleet``, ``P/batch``)
RESERVED_ROBOT_IDS = frozenset({"alive", "tracker", "claim", "fleet", "batch"})
#: last segments of ``P/batch/<sender>/<leaf>``
BATCH_LEAVES = ("pose", "cmd", "telemetry")
#: the robot-id rule as a regular expression (also the service's path-parameter pattern)
ROBOT_ID_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$"
_ID_RE = re.compile(ROBOT_ID_PATTERN)
_PREFIX_SEG_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")
_RULE = "1-64 characters of A-Z a-z 0-9 _ . -, not starting with . or -"


def validate_prefix(prefix: str) -> str:
    """Return ``prefix`` (without surrounding ``/``) or raise :class:`ProtocolError`."""
    p = str(prefix).strip("/")
    if not p:
        raise ProtocolError("prefix", "must not be empty")
    for seg in p.split("/"):
        if not _PREFIX_SEG_RE.match(seg):
            raise ProtocolError("prefix", f"segment {seg!r} must match [A-Za-z0-9_.-]+ (no wildcards)")
    return p


def validate_robot_id(robot: str, field: str = "robot") -> str:
    """Return ``robot`` or raise :class:`ProtocolError` naming ``field`` (rule: module docstring)."""
    if not isinstance(robot, str) or not _ID_RE.fullmatch(robot):  # no trailing newline either
        raise ProtocolError(field, f"{robot!r} is not a valid id ({_RULE})")
    if robot in RESERVED_ROBOT_IDS:
        raise ProtocolError(field, f"{robot!r} is reserved")
    return robot


@dataclass(frozen=True)
class Keys:
    """Key-expression builder under a prefix (default ``refcart``)."""

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        object.__setattr__(self, "prefix", validate_prefix(self.prefix))

    def _robot_key(self, robot: str, leaf: str) -> str:
        return f"{self.prefix}/{validate_robot_id(robot)}/{leaf}"

    def pose(self, robot: str) -> str:
        """``P/<robot>/pose``"""
        return self._robot_key(robot, "pose")

    def cmd(self, robot: str) -> str:
        """``P/<robot>/cmd``"""
        return self._robot_key(robot, "cmd")

    def reference(self, robot: str) -> str:
        """``P/<robot>/reference``"""
        return self._robot_key(robot, "reference")

    def telemetry(self, robot: str) -> str:
        """``P/<robot>/telemetry``"""
        return self._robot_key(robot, "telemetry")

    def status(self, robot: str) -> str:
        """``P/<robot>/status``"""
        return self._robot_key(robot, "status")

    def alive_robot(self, robot: str) -> str:
        """Liveliness token ``P/alive/robot/<robot>``"""
        return f"{self.prefix}/alive/robot/{validate_robot_id(robot)}"

    def alive_tracker(self, tracker_id: str) -> str:
        """Liveliness token ``P/alive/tracker/<id>``"""
        return f"{self.prefix}/alive/tracker/{validate_robot_id(tracker_id, 'tracker')}"

    def stats(self, tracker_id: str) -> str:
        """Tracker loop statistics ``P/tracker/<id>/stats``"""
        return f"{self.prefix}/tracker/{validate_robot_id(tracker_id, 'tracker')}/stats"

    def claim(self, robot: str, tracker_id: str) -> str:
        """Fleet claim token ``P/claim/<robot>/<tracker>`` (liveliness)."""
        return f"{self.prefix}/claim/{validate_robot_id(robot)}/{validate_robot_id(tracker_id, 'tracker')}"

    def all_claims(self) -> str:
        """``P/claim/*/*``: every claim token."""
        return f"{self.prefix}/claim/*/*"

    def parse_claim(self, key: str) -> tuple[str, str] | None:
        """``(robot, tracker)`` of a claim key, or None when ``key`` is not a valid one."""
        head = f"{self.prefix}/claim/"
        key = str(key)
        if not key.startswith(head):
            return None
        parts = key[len(head):].split("/")
        if len(parts) != 2:
            return None
        try:
            return validate_robot_id(parts[0]), validate_robot_id(parts[1], "tracker")
        except ProtocolError:
            return None

    def fleet_member(self, tracker_id: str | None = None) -> str:
        """``P/fleet/member/<tracker>`` (``*`` for None): a fleet tracker ready to drive (liveliness)."""
        t = "*" if tracker_id is None else validate_robot_id(tracker_id, "tracker")
        return f"{self.prefix}/fleet/member/{t}"

    def fleet_reference(self, robot: str | None = None) -> str:
        """``P/fleet/reference/<robot>`` (``*`` for None): the fleet's queryable of current references."""
        r = "*" if robot is None else validate_robot_id(robot)
        return f"{self.prefix}/fleet/reference/{r}"

    def claim_epoch(self, robot: str, tracker_id: str, epoch: int) -> str:
        """Claim record ``P/fleet/epoch/<robot>/<tracker>/<epoch>`` (liveliness, beside the claim token)."""
        if isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0:
            raise ProtocolError("epoch", f"must be a non-negative integer, got {epoch!r}")
        return (f"{self.prefix}/fleet/epoch/{validate_robot_id(robot)}/"
                f"{validate_robot_id(tracker_id, 'tracker')}/{epoch}")

    def all_claim_epochs(self) -> str:
        """``P/fleet/epoch/*/*/*``: every claim record."""
        return f"{self.prefix}/fleet/epoch/*/*/*"

    def parse_claim_epoch(self, key: str) -> tuple[str, str, int] | None:
        """``(robot, tracker, epoch)`` of a claim record key, or None when ``key`` is not a valid one."""
        head = f"{self.prefix}/fleet/epoch/"
        key = str(key)
        if not key.startswith(head):
            return None
        parts = key[len(head):].split("/")
        if len(parts) != 3 or not parts[2].isdigit() or not parts[2].isascii() or len(parts[2]) > 20:
            return None
        try:
            return validate_robot_id(parts[0]), validate_robot_id(parts[1], "tracker"), int(parts[2])
        except ProtocolError:
            return None

    def goals(self, tracker_id: str | None = None) -> str:
        """``P/tracker/<id>/goals`` (``*`` for None): a tracker's queryable of the goals it holds and has
        recently finished (docs/protocol.md, "Recovering goal status")."""
        t = "*" if tracker_id is None else validate_robot_id(tracker_id, "tracker")
        return f"{self.prefix}/tracker/{t}/goals"

    def batch(self, sender: str, leaf: str) -> str:
        """``P/batch/<sender>/<leaf>``, leaf ``pose``, ``cmd`` or ``telemetry``: the batches of a multi-cart
        process (telemetry: of a tracker)."""
        if leaf not in BATCH_LEAVES:
            raise ProtocolError("leaf", f"a batch is pose, cmd or telemetry, got {leaf!r}")
        return f"{self.prefix}/batch/{validate_robot_id(sender, 'sender')}/{leaf}"

    def all_batches(self, leaf: str) -> str:
        """``P/batch/*/<leaf>``: every process's batches."""
        if leaf not in BATCH_LEAVES:
            raise ProtocolError("leaf", f"a batch is pose, cmd or telemetry, got {leaf!r}")
        return f"{self.prefix}/batch/*/{leaf}"

    # wildcards (for subscribers)
    def all(self, leaf: str) -> str:
        """``P/*/<leaf>`` for leaf in pose, cmd, reference, telemetry, status."""
        return f"{self.prefix}/*/{leaf}"

    def all_alive_robots(self) -> str:
        return f"{self.prefix}/alive/robot/*"

    def all_alive_trackers(self) -> str:
        return f"{self.prefix}/alive/tracker/*"

    def all_stats(self) -> str:
        return f"{self.prefix}/tracker/*/stats"

    def parse(self, key: str) -> tuple[str, str]:
        """Split ``P/<robot>/<leaf>`` into ``(robot, leaf)``; raise :class:`ProtocolError` otherwise."""
        key = str(key)
        head = self.prefix + "/"
        if not key.startswith(head):
            raise ProtocolError("key", f"{key!r} is not under prefix {self.prefix!r}")
        parts = key[len(head):].split("/")
        if len(parts) != 2:
            raise ProtocolError("key", f"{key!r} is not of the form {self.prefix}/<robot>/<leaf>")
        return parts[0], parts[1]

    def robot_of(self, key: str) -> str:
        """Robot id of a ``P/<robot>/<leaf>`` key."""
        return self.parse(key)[0]

    def last_segment(self, key: str) -> str:
        """Last segment of any key (e.g. the id of a liveliness token)."""
        return str(key).rsplit("/", 1)[-1]
