"""Ownership policy: which carts a tracker runs, and which of them it speaks for on the wire.

A :class:`tracker.core.TrackerCore` and its :class:`tracker.node.TrackerNode` ask one
:class:`Ownership` object, instead of subclasses overriding their private steps:

- the core: :meth:`Ownership.before_tick` and :meth:`Ownership.after_tick` around each tick (claims,
  takeovers, the events and commands kept), :meth:`Ownership.continues` (a goal continued from the
  fleet, whose t0 may be long past), :meth:`Ownership.refuses` (a continuation not taken) and
  :meth:`Ownership.shutdown`;
- the node: :meth:`Ownership.wants` (a reference goes to the core), :meth:`Ownership.speaks` (telemetry
  published), :meth:`Ownership.may_report` (the goal board answers for the goal),
  :meth:`Ownership.cmd_epochs` (the claim epoch of each command) and :meth:`Ownership.take_quiet`
  (goal states to record on the board without publishing them).

:class:`SoleOwnership`, the default, is a single tracker's: it owns every cart and speaks for every
one.  A fleet tracker's is :class:`tracker.fleet.ownership.FleetOwnership`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from tracker.goals import Event, Goal

__all__ = ["Ownership", "SoleOwnership", "Stop"]

#: ``stop(now) -> (send, events)``: fail every active goal, zero every cart (TrackerCore.stop_all)
Stop = Callable[[float | None], tuple[np.ndarray, list[Event]]]


class Ownership:
    """The policy interface, with a single tracker's answers: every cart is this tracker's."""

    def attach(self, core: Any) -> None:
        """Called once by the constructor of ``core`` (a :class:`tracker.core.TrackerCore`, not imported
        here: the core imports this module): the core this policy steers."""

    # ------------------------------------------------------------------------------- the core
    def before_tick(self, now: float) -> None:
        """Before the control step at ``now`` [s] (a fleet tracker: claims, hot set, takeovers)."""

    def after_tick(self, send: np.ndarray, events: list[Event]) -> tuple[np.ndarray, list[Event]]:
        """The commands (slots, shape (M,)) and events of the tick that this tracker sends."""
        return send, events

    def continues(self, goal: Goal) -> bool:
        """Whether ``goal`` continues a goal already running elsewhere (its start time is not checked)."""
        return False

    def refuses(self, goal: Goal) -> str | None:
        """Why ``goal`` is dropped unseen when the core takes it (no event: a continuation of a goal whose
        end this tracker already published), or None."""
        return None

    def shutdown(self, now: float | None, stop: Stop) -> tuple[np.ndarray, list[Event]]:
        """Stop the tracker: by default ``stop(now)``, every goal failed and every cart zeroed."""
        return stop(now)

    # ------------------------------------------------------------------------------- the node
    def wants(self, robot: str) -> bool:
        """Whether a reference for ``robot`` goes to the core."""
        return True

    def speaks(self, slots: np.ndarray) -> np.ndarray:
        """Per slot of ``slots`` (ndarray of int, shape (M,)): whether its telemetry is published.

        Returns
        -------
        ndarray of bool, shape (M,)
        """
        return np.ones(slots.size, dtype=bool)

    def may_report(self, robot: str) -> bool:
        """Whether this tracker speaks for the active goal of ``robot`` (the goal board answers)."""
        return True

    def cmd_epochs(self, send: np.ndarray) -> list[int] | None:
        """Claim epoch of the command of each slot of ``send`` (shape (M,); -1: none), or None: no claims."""
        return None

    def frees_departed(self) -> bool:
        """Whether the node gives departed robots' slots back (:meth:`tracker.node.TrackerNode.depart`)."""
        return True

    def take_quiet(self) -> list[Event]:
        """Goal states this tracker now answers for without publishing them (taken over), once each."""
        return []


class SoleOwnership(Ownership):
    """A single tracker: it runs, commands and reports every cart it handles."""
