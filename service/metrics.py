"""Prometheus metrics of one service instance (own registry, so several apps can live in one process).

- ``refcart_goals{state}``: goals in the log by state (read from SQLite at scrape time).
- ``refcart_goals_submitted_total{mode,outcome}``: POST /goals outcomes (accepted or a reason code).
- ``refcart_plan_seconds``: plan latency histogram (queueing included), by outcome.
- ``refcart_robots{online}``, ``refcart_trackers``: what liveliness shows.
- ``refcart_tracker_*{tracker}``: the tracker's loop figures from its ``stats`` messages (tick time
  quantiles, wake-up jitter, overruns, ticks, carts, active goals, configured rate).
- ``refcart_zenoh_messages_total{kind}``, ``refcart_zenoh_decode_errors_total``.
- ``refcart_zenoh_dropped_total{reason}``: what the bounds dropped (``robots``, ``trackers``, ``claims``
  past their caps; ``unannounced`` poses and telemetry batch rows of robots without a liveliness token;
  ``mismatch`` messages naming another robot than their key's, or batches another sender than theirs;
  ``batch`` telemetry batches that do not decode; ``records`` batch rows with a non-finite number;
  ``not_speaker`` batch rows of a tracker that may not speak for their robot).
- ``refcart_status_rejected_total{reason}`` (``unknown_goal``, ``not_owner``),
  ``refcart_telemetry_rejected_total``, ``refcart_goals_reopened_total``: :mod:`service.goals.owners`.
- ``refcart_goals_pruned_total``: terminal goals deleted by retention (:mod:`service.goals.retention`).

The registry is the service's own: no process or platform collector (no host name, no PID).  The
``tracker`` label is each tracker's id as it names itself (its default id carries its host and PID).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector

from service.goals.states import GoalState

PLAN_BUCKETS = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0)  # [s]
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


class _Live(Collector):
    """Figures read at scrape time from the goal log, the bridge and the tracker stats."""

    def __init__(self, source: Callable[[], dict[str, Any]]) -> None:
        self._source = source

    def collect(self):  # noqa: ANN201 - prometheus_client protocol
        s = self._source()
        goals = GaugeMetricFamily("refcart_goals", "Goals in the log by state", labels=["state"])
        counts = s.get("goal_counts", {})
        for st in GoalState:
            goals.add_metric([st.value], counts.get(st.value, 0))
        yield goals
        robots = GaugeMetricFamily("refcart_robots", "Robots known, by liveliness", labels=["online"])
        robots.add_metric(["true"], s.get("robots_online", 0))
        robots.add_metric(["false"], s.get("robots_offline", 0))
        yield robots
        yield GaugeMetricFamily("refcart_trackers", "Trackers alive", value=s.get("trackers", 0))
        yield GaugeMetricFamily(
            "refcart_plans_in_flight", "Plans queued or running", value=s.get("plans_in_flight", 0)
        )
        msgs = CounterMetricFamily("refcart_zenoh_messages", "Zenoh messages received", labels=["kind"])
        for kind, n in s.get("messages", {}).items():
            msgs.add_metric([kind], n)
        yield msgs
        yield CounterMetricFamily(
            "refcart_zenoh_decode_errors",
            "Zenoh payloads dropped as invalid",
            value=s.get("decode_errors", 0),
        )
        dropped = CounterMetricFamily("refcart_zenoh_dropped", "Zenoh messages or entries dropped by a bound",
                                      labels=["reason"])
        for reason, n in s.get("dropped", {}).items():
            dropped.add_metric([reason], n)
        yield dropped
        rejected = CounterMetricFamily("refcart_status_rejected", "Statuses not from the goal's owner",
                                       labels=["reason"])
        for reason, n in s.get("status_rejected", {}).items():
            rejected.add_metric([reason], n)
        yield rejected
        yield CounterMetricFamily("refcart_telemetry_rejected", "Telemetry not from the robot's owner",
                                  value=s.get("telemetry_rejected", 0))
        yield CounterMetricFamily("refcart_goals_reopened",
                                  "Goals whose terminal status the owner contradicted",
                                  value=s.get("goals_reopened", 0))
        yield CounterMetricFamily("refcart_goals_pruned", "Terminal goals deleted by retention",
                                  value=s.get("goals_pruned", 0))
        yield CounterMetricFamily(
            "refcart_trackers_dropped",
            "Trackers forgotten because more than REFCART_MAX_TRACKERS sent stats",
            value=s.get("dropped_trackers", 0),
        )
        stats: dict[str, dict[str, Any]] = s.get("tracker_stats", {})
        fams = {
            "tick": GaugeMetricFamily(
                "refcart_tracker_tick_seconds",
                "Tracker tick compute+publish time",
                labels=["tracker", "quantile"],
            ),
            "jitter": GaugeMetricFamily(
                "refcart_tracker_jitter_seconds", "Tracker wake-up lateness", labels=["tracker", "quantile"]
            ),
        }
        simple = {
            "rate": GaugeMetricFamily("refcart_tracker_rate_hz", "Configured loop rate", labels=["tracker"]),
            "ticks": CounterMetricFamily("refcart_tracker_ticks", "Ticks since start", labels=["tracker"]),
            "overruns": CounterMetricFamily(
                "refcart_tracker_overruns", "Missed deadlines since start", labels=["tracker"]
            ),
            "carts": GaugeMetricFamily("refcart_tracker_carts", "Carts with a pose", labels=["tracker"]),
            "active": GaugeMetricFamily(
                "refcart_tracker_active_goals", "Carts with a goal", labels=["tracker"]
            ),
        }
        for tid, st in stats.items():
            fams["tick"].add_metric([tid, "0.5"], st["tick_p50"])
            fams["tick"].add_metric([tid, "0.99"], st["tick_p99"])
            fams["tick"].add_metric([tid, "1"], st["tick_max"])
            fams["jitter"].add_metric([tid, "0.5"], st["jitter_p50"])
            fams["jitter"].add_metric([tid, "0.99"], st["jitter_p99"])
            for k, fam in simple.items():
                fam.add_metric([tid], st[k])
        yield from fams.values()
        yield from simple.values()


class Metrics:
    """The registry and the instruments the routes update."""

    def __init__(self, source: Callable[[], dict[str, Any]]) -> None:
        self.registry = CollectorRegistry()
        self.plan_seconds = Histogram(
            "refcart_plan_seconds",
            "Plan latency, queueing included",
            ["outcome"],
            buckets=PLAN_BUCKETS,
            registry=self.registry,
        )
        self.goals_submitted = Counter(
            "refcart_goals_submitted", "POST goal outcomes", ["mode", "outcome"], registry=self.registry
        )
        self.registry.register(_Live(source))

    def render(self) -> bytes:
        return generate_latest(self.registry)
