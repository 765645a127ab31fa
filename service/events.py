"""The robots' and trackers' live messages applied: to the ownership rules, the goal log, the traffic
schedule, the live-event hub and the trackers' stats.

The transport calls :meth:`LiveEvents.on_event` on the loop thread for each decoded Zenoh message;
reconciliation applies a tracker's report with :meth:`LiveEvents.apply_status`, as a live status.
Status and telemetry count only from the tracker that owns the robot's goal (:mod:`service.goals.owners`);
what is refused is counted, not published.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

from process.ratelog import RateLimitedLog
from service.errors import StorageFull
from service.goals.delivery import Delivery
from service.goals.owners import GoalOwners, Verdict
from service.goals.pipeline import GoalPipeline
from service.goals.states import ACTIVE_STATES
from service.goals.store import GoalStore
from service.hub import Event, Hub
from service.settings import Settings
from service.traffic.admission import Traffic

PROGRESS_WRITE_PERIOD = 1.0  # [s] at most one progress write per goal and period
_ACTIVE = {s.value for s in ACTIVE_STATES}

log = logging.getLogger("refcart.service")


class LiveEvents:
    """Applies the live messages (see the module docstring).

    Parameters
    ----------
    store : GoalStore
        The goal log: statuses and progress are written there.
    owners : GoalOwners
        Who may speak for a goal.
    goals : GoalPipeline
        A held cart's telemetry re-times the goals its reservation meets.
    traffic : Traffic
        Poses move idle carts' reservations; an ended goal releases its cart's.
    hub : Hub
        The live events published to the subscribers.
    settings : Settings
        ``pose_event_rate`` [1/s], ``max_robots``, ``max_trackers``, ``tracker_stats_ttl`` [s].
    delivery : Delivery
        A status the ownership rules take confirms a goal's reference or cancel, or shows a lost cancel.
    """

    def __init__(self, store: GoalStore, owners: GoalOwners, goals: GoalPipeline, traffic: Traffic, hub: Hub,
                 settings: Settings, delivery: Delivery) -> None:
        self._delivery = delivery
        self._store = store
        self._owners = owners
        self._goals = goals
        self._traffic = traffic
        self._hub = hub
        self._settings = settings
        self.tracker_stats: dict[str, dict[str, Any]] = {}  # tracker id -> newest stats (bounded)
        self.dropped_trackers = 0  # [-] trackers forgotten because of the cap
        self._progress: dict[str, dict[str, Any]] = {}  # active goal id -> its newest trusted progress
        self._progress_written: dict[str, float] = {}  # goal id -> [s monotonic] of its last progress write
        self._pose_sent: dict[str, float] = {}  # robot -> [s monotonic] of its last pose event
        self._warn = RateLimitedLog(log)

    def progress(self, goal_id: str) -> dict[str, Any] | None:
        """The newest progress its owner reported for an active goal, or None."""
        return self._progress.get(goal_id)

    def fresh_tracker_stats(self) -> dict[str, dict[str, Any]]:
        """The stats of the trackers heard within ``tracker_stats_ttl`` [s]."""
        now = time.monotonic()
        ttl = self._settings.tracker_stats_ttl
        return {t: d for t, d in self.tracker_stats.items() if now - d["_rx"] <= ttl}

    def apply_status(self, robot: str, data: dict[str, Any]) -> None:
        """A status learnt by reconciliation, applied as a live one."""
        self.on_event("status", robot, data)

    def on_event(self, kind: str, who: str, data: dict[str, Any]) -> None:
        """Apply one decoded Zenoh message of ``kind`` (pose, telemetry, status, stats) from ``who`` (the
        robot, or the tracker of ``stats``); called on the loop thread.  A ``telemetry_batch`` (from the
        tracker ``who``: ``{"tracker", "rows": [telemetry dict, ...]}``, the rows of a
        :class:`wire.batch.TelemetryBatch` the transport took) is each row's telemetry, in order."""
        if kind == "telemetry_batch":
            for row in data["rows"]:
                try:
                    self.on_event("telemetry", row["robot"], row)
                except Exception as exc:  # noqa: BLE001 - one row never keeps the batch's others out
                    self._warn.warning("batch_row", "telemetry of %s from %s not applied: %r",
                                       row.get("robot"), who, exc)
            return
        now = time.monotonic()
        if kind == "pose":
            self._traffic.note_pose(who, data)
            last = self._pose_sent.get(who, -math.inf)
            if now - last < 1.0 / self._settings.pose_event_rate:
                return
            if len(self._pose_sent) >= 2 * self._settings.max_robots:  # robots forgotten by the transport
                self._pose_sent = {r: t for r, t in self._pose_sent.items() if now - t < 60.0}
            self._pose_sent[who] = now
        elif kind == "telemetry":
            trusted, reopen = self._owners.note_telemetry(who, data)
            if not trusted:
                return
            self._goals.note_telemetry(who, data)  # a hold extends the cart's reservation
            gid, prog = data.get("goal_id"), data.get("progress")
            if reopen is not None and self._owners.reopen(reopen, who, data["state"]):
                self._hub.publish(Event("status", who, {
                    "t": time.time(), "robot": who, "tracker": data["tracker"], "goal_id": reopen,
                    "state": data["state"], "reason": None, "detail": "reopened: the owner still runs it"}))
            if gid and prog is not None and data.get("state") in _ACTIVE and self._owners.owner(gid):
                self._progress[gid] = prog
                if now - self._progress_written.get(gid, -math.inf) >= PROGRESS_WRITE_PERIOD:
                    self._progress_written[gid] = now
                    try:
                        self._store.set_progress(gid, prog)
                    except StorageFull as exc:  # the live progress is still served and published
                        self._warn.warning("full", "progress of goal %s not recorded: %s", gid, exc.detail)
        elif kind == "status":
            if self._owners.check_status(who, data) is not Verdict.ACCEPTED:
                return
            gid = data["goal_id"]
            prog = self._progress.get(gid)
            at = data.get("t")  # the tracker's time (a repeat or a recovered status is learnt late)
            try:
                changed = self._store.transition(gid, data["state"], data.get("reason"), data.get("detail"),
                                                prog, at=at)
            except StorageFull as exc:  # the log keeps its last state; traffic and the streams still learn it
                self._warn.warning("full", "status %s of goal %s not recorded: %s", data["state"], gid,
                                   exc.detail)
                changed = None
            self._owners.applied(gid, data["state"], changed is not None)
            self._delivery.note_status(who, data, self._owners.ended_by_status)
            if data["state"] not in _ACTIVE:  # also for goals the service ended first (cancel, preempt)
                self._progress.pop(gid, None)
                self._progress_written.pop(gid, None)
        elif kind == "stats":
            self._note_tracker_stats(who, data)
            return
        if kind == "status" and data.get("state") not in _ACTIVE:
            self._traffic.goal_ended(who, data.get("goal_id"), data["state"])
        self._hub.publish(Event(kind, who, data))

    def _note_tracker_stats(self, who: str, data: dict[str, Any]) -> None:
        """Keep the newest stats of at most ``max_trackers`` trackers, each for ``tracker_stats_ttl`` s:
        a flood of fake tracker ids can neither grow memory nor the metrics' label sets."""
        now = time.monotonic()
        stats = self.tracker_stats
        stats.pop(who, None)
        stats[who] = {**data, "_rx": now}
        ttl, cap = self._settings.tracker_stats_ttl, self._settings.max_trackers
        for t in [t for t, d in stats.items() if now - d["_rx"] > ttl]:
            del stats[t]
        while len(stats) > cap:
            del stats[next(iter(stats))]  # the least recently heard
            self.dropped_trackers += 1
