"""Service settings, read from the environment (prefix ``REFCART_``) by pydantic-settings.

Every field can be set as ``REFCART_<NAME>`` (e.g. ``REFCART_TOKEN``, ``REFCART_DB_PATH``); list fields
take JSON (``REFCART_CONNECT='["tcp/127.0.0.1:7447"]'``).  ``refcart serve`` flags override them.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from planner.maps import limits as ml
from wire.fields import MAX_JSON_BYTES
from wire.keys import DEFAULT_MAX_ROBOTS
from wire.payloads import DEFAULT_TOLERANCE


class Settings(BaseSettings):
    """Configuration of one service instance."""

    model_config = SettingsConfigDict(env_prefix="REFCART_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    token: str | None = Field(None, description="bearer token required on mutating routes; None refuses them")
    open_reads: bool = Field(False, description="serve read routes without a token")
    allowed_origins: list[str] = Field(
        default_factory=list,
        description="extra browser origins allowed on the WebSocket (the service's own origin always is)",
    )
    db_path: Path = Field(Path("var/refcart.sqlite3"), description="SQLite goal log")
    # the goal log's bounds (service.goals.store, service.goals.retention); past them a write is a 507
    db_max_bytes: int | None = Field(4 << 30, ge=64 << 10)  # [bytes] the file's cap; None = the disk's
    db_min_free_bytes: int = Field(64 << 20, ge=0)  # [bytes] less free on its disk: /readyz not ready
    # [bytes] a longer reference text is not kept (the goal keeps its summary; GET .../trajectory answers
    # 404 NO_TRAJECTORY); by default every reference a tracker takes (wire.fields.MAX_JSON_BYTES) is kept
    db_reference_max_bytes: int = Field(MAX_JSON_BYTES, ge=1024, le=1 << 30)
    retention_max_age: float = Field(7 * 86_400.0, gt=0.0)  # [s] a terminal goal is deleted this long
    # after it finished
    retention_max_goals: int = Field(10_000, ge=1)  # [-] terminal goals kept, the newest (active never count)
    retention_period: float = Field(60.0, gt=0.0, le=86_400.0)  # [s] between two retention rounds
    map_path: Path | None = Field(
        None, description="initial planning map (JSON or ROS YAML); None = free space"
    )
    map_store: Path | None = Field(
        None, description="where PUT /v1/map keeps the map; default beside db_path"
    )
    # map limits (planner.maps.limits), for JSON and ROS maps alike; a map over them is a 422
    map_max_cells: int = Field(ml.MAX_CELLS, ge=1, le=100_000_000)  # [-] grid cells (ROS: image w x h)
    map_max_obstacles: int = Field(ml.MAX_OBSTACLES, ge=0, le=1_000_000)  # [-]
    map_max_vertices: int = Field(ml.MAX_VERTICES, ge=3, le=10_000_000)  # [-] all polygons together
    map_max_polygon_vertices: int = Field(ml.MAX_POLYGON_VERTICES, ge=3, le=10_000_000)  # [-] one polygon
    map_build_budget: float = Field(ml.DEFAULT_BUILD_BUDGET, gt=0.0, le=600.0)  # [s] validate + rasterise

    # Zenoh (passed to session.zconf.build_config)
    prefix: str = "refcart"
    connect: list[str] = Field(default_factory=list)
    listen: list[str] = Field(default_factory=list)
    zenoh_config: Path | None = None
    zenoh_mode: str | None = Field(None, pattern="^(peer|client|router)$")

    # traffic: False runs with no coordination (every goal planned alone and sent as planned, nothing
    # reserved, no GOAL_OCCUPIED, no wait: carts may collide); the baseline of bench/lifelong.py
    traffic: bool = Field(True, description="coordinate the carts through the traffic schedule")

    # planning
    plan_workers: int = Field(2, ge=1, le=32)
    plan_time_budget: float = Field(2.0, gt=0.0, le=60.0)  # [s] OMPL solve budget per goal
    plan_grace: float = Field(10.0, gt=0.0, le=120.0)  # [s] extra wait before a plan is declared hung
    plan_nice: int = Field(5, ge=0, le=19)  # niceness of planning workers (keeps the API responsive)
    trajectory_dt: float = Field(0.25, gt=0.0, le=1.0)  # [s] samples step in the reference JSON (size)
    # a reference's caps, checked before it is timed or sampled (a path goal over them is a 422
    # REFERENCE_TOO_LONG): its duration, and its samples at trajectory_dt (the encoded reference must
    # also fit the trackers' 4 MiB message cap, wire.fields.MAX_JSON_BYTES: else REFERENCE_TOO_LARGE)
    max_reference_duration: float = Field(3600.0, gt=0.0, le=86_400.0)  # [s]
    max_reference_samples: int = Field(20_000, ge=10, le=1_000_000)  # [-]
    # a goal re-timed in place gets a new revision of its reference each time (a standing one, then the
    # scheduled one): past this revision it fails REVISION_LIMIT instead of being re-timed for ever
    max_revisions: int = Field(32, ge=1, le=100_000)  # [-]

    # the trackers' command bounds (tracker.params.TrackerParams: v_max, a_max, omega_max, alpha_max;
    # set them to what the fleet's trackers run): a goal's limit above one is refused (422
    # LIMIT_ABOVE_TRACKER naming the field), since the tracker could not follow the reference
    tracker_v_max: float = Field(1.0, gt=0.0, le=100.0)  # [m/s]
    tracker_a_max: float = Field(1.5, gt=0.0, le=1000.0)  # [m/s^2]
    tracker_omega_max: float = Field(2.0, gt=0.0, le=100.0)  # [rad/s]
    tracker_alpha_max: float = Field(6.0, gt=0.0, le=1000.0)  # [rad/s^2]
    turning_radius: float | None = Field(None, gt=0.0, le=100.0)  # [m] None = planner default

    # idle carts make way (service.traffic.yielding): an idle cart whose footprint blocks a new goal's way,
    # or holds its goal pose, gets a YIELD goal to the nearest pose that frees the way; the fleet's switch
    # (each robot also has its own, PUT /v1/robots/{robot}/yielding)
    yield_idle: bool = Field(True, description="send idle carts aside out of a goal's way (YIELD goals)")
    yield_return: bool = Field(False, description="a cart sent aside returns where it stood once the goal "
                               "it made way for has ended")
    yield_max_distance: float = Field(3.0, gt=0.0, le=50.0)  # [m] farthest aside pose searched

    # robots
    # goal-log reconciliation with the trackers (service.goals.reconcile)
    reconcile_window: float = Field(3.0, gt=0.0, le=600.0)  # [s] at start, for a tracker to know a goal
    reconcile_period: float = Field(5.0, gt=0.0, le=3600.0)  # [s] a round this often while goals are active
    pose_stale_after: float = Field(2.0, gt=0.0, le=3600.0)  # [s] a pose older than this cannot start a plan
    # what is published counts once a tracker confirms it (service.goals.delivery)
    reference_confirm_timeout: float = Field(10.0, gt=0.0, le=600.0)  # [s] then TRACKER_UNCONFIRMED
    cancel_confirm_wait: float = Field(1.0, ge=0.0, le=30.0)  # [s] DELETE waits for the owner's word
    default_tolerance: tuple[float, float] = DEFAULT_TOLERANCE  # [m, rad]

    # HTTP limits (service.api.guard, before any route runs)
    max_body_bytes: int = Field(1 << 20, ge=1024, le=1 << 30)  # [bytes] largest request body (413 above)
    auth_fail_limit: int = Field(20, ge=1, le=100_000)  # [-] refused credentials per peer in the window
    auth_fail_window: float = Field(60.0, gt=0.0, le=86_400.0)  # [s] then 429 (never to the right token)
    trusted_proxies: list[str] = Field(
        default_factory=list,
        description="addresses or networks (CIDR) of reverse proxies whose X-Forwarded-For and "
        "X-Forwarded-Proto are believed; empty (default): none, the socket peer is the client",
    )

    # bounded resources
    max_robots: int = Field(DEFAULT_MAX_ROBOTS, ge=1, le=100_000)  # [-] robots kept (announced by liveliness)
    robot_ttl: float = Field(60.0, gt=0.0, le=86_400.0)  # [s] a robot offline this long is forgotten
    max_trackers: int = Field(64, ge=1, le=10_000)  # [-] trackers whose stats (and metric labels) are kept
    tracker_stats_ttl: float = Field(30.0, gt=0.0, le=3600.0)  # [s] a tracker silent this long is forgotten

    # telemetry
    telemetry_queue: int = Field(256, ge=8, le=100_000)  # per-subscriber buffer (oldest dropped)
    pose_event_rate: float = Field(10.0, gt=0.0, le=1000.0)  # [Hz] max pose events per robot to subscribers

    @field_validator("trusted_proxies")
    @classmethod
    def _networks(cls, value: list[str]) -> list[str]:
        """Each entry an IP address or a network, written as uvicorn reads it (``10.0.0.0/24``)."""
        out = []
        for entry in value:
            try:
                out.append(str(ipaddress.ip_network(entry, strict=False)) if "/" in entry
                           else str(ipaddress.ip_address(entry)))
            except ValueError:
                msg = f"{entry!r} is not an IP address or network (e.g. 10.0.0.5, 10.0.0.0/24)"
                raise ValueError(msg) from None
        return out

    def map_limits(self) -> ml.MapLimits:
        """The limits every map (uploaded or initial) is built within."""
        return ml.MapLimits(max_cells=self.map_max_cells, max_obstacles=self.map_max_obstacles,
                            max_vertices=self.map_max_vertices,
                            max_polygon_vertices=self.map_max_polygon_vertices,
                            time_budget=self.map_build_budget)

    def tracker_limits(self) -> dict[str, float]:
        """The trackers' command bounds by limit name [m/s, m/s^2, rad/s, rad/s^2] (no jerk bound)."""
        return {"v_max": self.tracker_v_max, "a_max": self.tracker_a_max,
                "omega_max": self.tracker_omega_max, "alpha_max": self.tracker_alpha_max}

    def reference_duration_cap(self) -> float:
        """[s] the longest reference a path goal may plan: ``max_reference_duration``, and no more than
        ``max_reference_samples`` samples at ``trajectory_dt``."""
        return min(self.max_reference_duration, self.max_reference_samples * self.trajectory_dt)

    def resolved_map_store(self) -> Path:
        """Directory where an uploaded map is persisted."""
        return self.map_store if self.map_store is not None else self.db_path.parent / "map"
