"""Simulated carts over Zenoh: what a real base driver does, for any number of carts in one process.

Each cart integrates the kinematics *exactly* between commands (the twist is held constant between
two command arrivals, :func:`control.kinematics.integrate_exact`), honours a wheel-speed limit
(both wheels scaled by the same factor: curvature kept), publishes its pose at a fixed rate and stops
by itself ``cmd_timeout`` (0.5 s by default) after the stamp of the last command it obeyed.

Commands are timed out from their stamp ``t`` (tracker wall clock), not their delivery
(:mod:`wire.stamps`): one older than ``cmd_timeout`` on arrival is dropped (``cmds_stale``), one stamped
over :data:`~wire.stamps.MAX_CLOCK_SKEW` ahead too (``cmds_future``); an obeyed one runs at most
``cmd_timeout`` past the earlier of its stamp and arrival.  Poses are stamped with their state's time.

Imperfections, all seeded (``seed``) so that a run can be repeated:

- ``noise_xy`` [m], ``noise_theta`` [rad]: standard deviation of white noise on the published pose;
- ``latency`` [s]: the pose is published that long after it was measured (its stamp is the
  measurement time);
- ``drop`` [-]: probability that a pose sample is not published;
- ``slip`` [-]: each wheel's travel is reduced by a random fraction in [0, slip] at every step;
- ``radius_error`` [-]: each wheel's true radius is ``r * (1 + e)``, e drawn once per wheel in
  [-radius_error, radius_error] (the commanded wheel speeds are computed with the nominal r).

The cart obeys the wheel speeds of the command (``wheel_right``, ``wheel_left``), as a real
differential-drive base does.

Keys (``pose_keys``, ``refcart sim --pose-keys``): ``"robot"`` publishes each cart's pose on its own
``P/<robot>/pose`` at ``rate``; ``"batch"`` publishes all of them as one :mod:`wire.batch` sample per
tick on ``P/batch/<sim_id>/pose`` and, for the per-robot observers (the REST service's start poses, a
dashboard), each cart's own pose key at ``robot_pose_rate`` only (spread over the ticks).  ``"auto"``
(the default) is ``"batch"`` from :data:`BATCH_MIN_ROBOTS` carts up, ``"robot"`` below: a few carts
cost a tracker nothing per message, and tools watching per-robot keys see every pose.  Commands are
obeyed from both ``P/<robot>/cmd`` and ``P/batch/<sim_id>/cmd`` (a :class:`wire.batch.CmdBatch`,
which a tracker sends to a sim it has seen pose batches from), all through :meth:`SimFleet.admit`.
Every received sample is isolated: a payload that fails to decode is counted (``cmds_rejected``) and
dropped, its key logged (rate-limited); nothing a sample holds can stop the loop.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from control import kinematics as kin
from control.cart import DEFAULT_CART, CartParams
from process.loop import FixedRateLoop
from robots.sim_poses import POSE_GRID_SIDE, default_poses, default_sim_id, pose_from_id
from session.zconf import declare_publisher
from wire.batch import POSE_DTYPE, BatchEncoder, decode_cmd_batch, encode_pose_batch
from wire.codecs import decode_cmd
from wire.errors import ProtocolError
from wire.keys import Keys, validate_robot_id
from wire.stamps import DEFAULT_CMD_TIMEOUT, MAX_CLOCK_SKEW, Freshness, classify, classify_many

__all__ = ["BATCH_MIN_ROBOTS", "POSE_GRID_SIDE", "SimParams", "SimFleet", "default_poses", "default_sim_id",
           "pose_from_id"]


log = logging.getLogger("refcart.sim")

DEFAULT_POSE_RATE = 100.0  # [Hz]
BATCH_MIN_ROBOTS = 16  # [-] pose_keys "auto" batches the poses of this many carts and more
DEFAULT_ROBOT_POSE_RATE = 2.0  # [Hz] per-robot pose keys beside the batches (pose_keys "batch")
POSE_KEYS = ("auto", "batch", "robot")
_BATCH_CMD_RING = 64  # [-] command batches buffered between two ticks


@dataclass(frozen=True)
class SimParams:
    """Parameters of the simulated carts (all carts of a fleet share them).

    ``cart`` gives the nominal wheel radius r, the half axle R and the wheel-speed limit
    (:data:`control.cart.DEFAULT_CART` unless told otherwise; ``max_wheel_speed=None`` = no limit).
    """

    rate: float = DEFAULT_POSE_RATE  # [Hz] integration and pose publication rate
    cart: CartParams = DEFAULT_CART  # r [m] (nominal), R [m], wheel limit [rad/s]
    cmd_timeout: float = DEFAULT_CMD_TIMEOUT  # [s]
    noise_xy: float = 0.0  # [m] std of published x, y
    noise_theta: float = 0.0  # [rad] std of published theta
    latency: float = 0.0  # [s] pose publication delay
    drop: float = 0.0  # [-] pose drop probability
    slip: float = 0.0  # [-] max fraction of wheel travel lost per step
    radius_error: float = 0.0  # [-] max relative error of each wheel's true radius
    seed: int = 0
    pose_keys: str = "auto"  # [-] "auto", "batch" or "robot" (module docstring)
    robot_pose_rate: float = DEFAULT_ROBOT_POSE_RATE  # [Hz] per-robot pose keys when batching (0: none)

    def __post_init__(self) -> None:
        def need(cond: bool, name: str, what: str) -> None:
            if not cond:
                raise ValueError(f"{name} must be {what}, got {getattr(self, name)!r}")

        need(isinstance(self.cart, CartParams), "cart", "a control.cart.CartParams")
        for name in ("rate", "cmd_timeout"):
            v = getattr(self, name)
            need(isinstance(v, int | float) and math.isfinite(v) and v > 0, name, "a positive number")
        for name in ("noise_xy", "noise_theta", "latency"):
            v = getattr(self, name)
            need(isinstance(v, int | float) and math.isfinite(v) and v >= 0, name, "a number >= 0")
        need(0.0 <= self.drop <= 1.0, "drop", "in [0, 1]")
        need(0.0 <= self.slip < 1.0, "slip", "in [0, 1)")
        need(0.0 <= self.radius_error < 1.0, "radius_error", "in [0, 1)")
        need(self.pose_keys in POSE_KEYS, "pose_keys", f"one of {POSE_KEYS}")
        need(isinstance(self.robot_pose_rate, int | float) and math.isfinite(self.robot_pose_rate)
             and self.robot_pose_rate >= 0, "robot_pose_rate", "a number >= 0")


class SimFleet:
    """N simulated carts publishing ``P/<robot>/pose`` and obeying ``P/<robot>/cmd``.

    Parameters
    ----------
    session : zenoh.Session
    robots : list of str
        Robot ids.
    poses : array_like, shape (N, 3)
        Initial poses ``(x [m], y [m], theta [rad])``.
    params : SimParams
    keys : Keys
    sim_id : str, optional
        Sender id of the batches (default :func:`default_sim_id`).
    """

    def __init__(self, session, robots: list[str], poses, params: SimParams | None = None,
                 keys: Keys | None = None, sim_id: str | None = None):
        self.session = session
        self.p = params or SimParams()
        self.keys = keys or Keys()
        self.sim_id = validate_robot_id(sim_id or default_sim_id(), "sim_id")
        self.robots = [validate_robot_id(r) for r in robots]
        if len(set(self.robots)) != len(self.robots):
            raise ValueError("robot ids must be distinct")
        n = len(self.robots)
        poses = np.asarray(poses, dtype=float).reshape(n, 3)
        if not np.all(np.isfinite(poses)):
            raise ValueError("initial poses must be finite")
        self.index = {r: i for i, r in enumerate(self.robots)}
        self.x = poses[:, 0].copy()  # [m]
        self.y = poses[:, 1].copy()  # [m]
        self.theta = kin.wrap_angle(poses[:, 2])  # [rad]
        self.v = np.zeros(n)  # [m/s] actual twist (held)
        self.omega = np.zeros(n)  # [rad/s]
        self.q_right = np.zeros(n)  # [rad/s] wheel speeds being applied
        self.q_left = np.zeros(n)
        self.t_state = np.full(n, time.monotonic())  # [s] monotonic time the state refers to
        self.last_cmd = np.full(n, -math.inf)  # [s] monotonic stamp (arrival if earlier) of the last command
        self.t_wall = time.time()  # [s UNIX] the wall time of the state (the last step's instant)
        self.rng = np.random.default_rng(self.p.seed)
        e = self.p.radius_error
        r = self.p.cart.wheel_radius
        self.r_right = r * (1.0 + self.rng.uniform(-e, e, n))  # [m] true radii
        self.r_left = r * (1.0 + self.rng.uniform(-e, e, n))
        # i -> [(t_arrival [s mono], qR [rad/s], qL [rad/s], t_expiry_from [s mono])]
        self._pending: dict[int, list[tuple[float, float, float, float]]] = {}
        self._delayed: deque[tuple[float, object, bytes]] = deque()
        self.cmds_received = 0
        self.cmds_rejected = 0
        self.cmds_fenced = 0  # [-] commands dropped: an epoch older than the newest seen (fencing)
        self.cmds_stale = 0  # [-] commands dropped: stamp older than cmd_timeout at arrival
        self.cmds_future = 0  # [-] commands dropped: stamp more than MAX_CLOCK_SKEW ahead of the clock
        self._last_stale_log: dict[Freshness, float] = {}  # [s monotonic] last log line per kind
        self.epoch = [-1] * n  # [-] newest claim epoch seen per cart (-1: none yet)
        self.loop = FixedRateLoop(self.p.rate)
        self.stats_log_period = 10.0  # [s]
        self._last_log = time.monotonic()
        self._pubs = [declare_publisher(session, self.keys.pose(r), "pose") for r in self.robots]
        self._tokens = [session.liveliness().declare_token(self.keys.alive_robot(r)) for r in self.robots]
        import zenoh

        # commands through bounded rings drained every tick (newest win under overload)
        self._cmd_ring = session.declare_subscriber(self.keys.all("cmd"),
                                                    zenoh.handlers.RingChannel(max(1024, 8 * n)))
        self._batch_ring = session.declare_subscriber(self.keys.batch(self.sim_id, "cmd"),
                                                      zenoh.handlers.RingChannel(_BATCH_CMD_RING))
        self.batching = self.p.pose_keys == "batch" or (self.p.pose_keys == "auto" and n >= BATCH_MIN_ROBOTS)
        self._batch_pub = (declare_publisher(session, self.keys.batch(self.sim_id, "pose"), "pose")
                           if self.batching else None)
        self._pose_enc = BatchEncoder("pose", self.sim_id, self.robots) if self.batching else None
        self._robot_every = (max(1, round(self.p.rate / self.p.robot_pose_rate))
                             if self.p.robot_pose_rate > 0 else 0)  # [ticks] per-robot pose period
        self._ticks = 0
        self._index_of_key: dict[str, int] = {}
        self._index_of_ids: dict[tuple[str, ...], np.ndarray] = {}  # batch id table -> cart index (-1)
        self.batches_received = 0
        self._last_reject_log = -math.inf
        self._last_drain = time.monotonic()

    # ------------------------------------------------------------------------------ commands
    def _drain_cmds(self, now_mono: float, now_wall: float) -> None:
        """Take the commands waiting in the ring and queue them per cart with their arrival time.

        The arrival instant is estimated from the command's stamp (the tracker's clock), clamped to
        the interval since the previous drain: exact on one host, never off by more than one sim
        period otherwise.
        """
        lo = self._last_drain
        self._last_drain = now_mono
        self._drain_batches(now_mono, now_wall, lo)
        recv = self._cmd_ring.try_recv
        cache = self._index_of_key
        while True:
            sample = recv()
            if sample is None:
                break
            try:
                self._on_cmd(sample, cache, now_mono, now_wall, lo)
            except Exception as exc:  # noqa: BLE001 - one bad sample never stops the loop
                self._rejected(str(sample.key_expr), exc)

    def _rejected(self, key: str, exc: BaseException) -> None:
        """Count a command sample that could not be used, log its key at most once a second."""
        self.cmds_rejected += 1
        now = time.monotonic()
        if now - self._last_reject_log >= 1.0:
            self._last_reject_log = now
            log.warning("%s: rejected command (%d so far): %s", key, self.cmds_rejected, str(exc)[:200])

    def _drain_batches(self, now_mono: float, now_wall: float, lo: float) -> None:
        """Queue the commands of every command batch waiting (each batch isolated like a sample)."""
        while True:
            sample = self._batch_ring.try_recv()
            if sample is None:
                return
            try:
                b = decode_cmd_batch(sample.payload.to_bytes())
                idx = self._index_of_ids.get(b.robots)
                if idx is None:
                    if len(self._index_of_ids) >= 64:
                        self._index_of_ids.clear()
                    idx = self._index_of_ids[b.robots] = np.fromiter(
                        (self.index.get(r, -1) for r in b.robots), dtype=np.intp, count=len(b.robots))
                self.batches_received += 1
                rec = b.records
                fresh = classify_many(rec["t"], now_wall, self.p.cmd_timeout)
                t_stamp = now_mono - (now_wall - rec["t"])  # [s mono] the stamp on this clock
                t_arr = np.minimum(np.maximum(t_stamp, lo), now_mono)
                t_from = np.minimum(t_stamp, t_arr).tolist()
                t_arr = t_arr.tolist()
                qr, ql, ep = rec["wheel_right"].tolist(), rec["wheel_left"].tolist(), rec["epoch"].tolist()
                fr = fresh.tolist()
                admit, pending = self.admit, self._pending
                for k, i in enumerate(idx.tolist()):
                    if i < 0:
                        continue
                    if fr[k] != Freshness.FRESH:
                        self._dropped_stamp(i, Freshness(fr[k]), now_wall - float(rec["t"][k]), b.sender)
                    elif admit(i, ep[k] or None, b.sender):  # epoch 0: not a fleet command
                        pending.setdefault(i, []).append((t_arr[k], qr[k], ql[k], t_from[k]))
                        self.cmds_received += 1
                self.cmds_rejected += b.dropped
            except Exception as exc:  # noqa: BLE001 - one bad batch never stops the loop
                self._rejected(str(sample.key_expr), exc)

    def _on_cmd(self, sample, cache: dict[str, int], now_mono: float, now_wall: float, lo: float) -> None:
        """Queue one per-robot command sample (raises on a payload that does not decode)."""
        key = str(sample.key_expr)
        i = cache.get(key, -2)
        if i == -2:
            try:
                i = cache[key] = self.index.get(self.keys.robot_of(key), -1)
            except ProtocolError:
                i = cache[key] = -1
            if len(cache) > 4 * len(self.robots) + 1024:  # keys of strangers: bounded
                cache.clear()
        if i < 0:
            return
        cmd = decode_cmd(sample.payload.to_bytes())
        fresh = classify(cmd.t, now_wall, self.p.cmd_timeout)
        if fresh != Freshness.FRESH:
            self._dropped_stamp(i, fresh, now_wall - cmd.t, cmd.tracker)
            return
        if not self.admit(i, cmd.epoch, cmd.tracker):
            return
        t_stamp = now_mono - (now_wall - cmd.t)  # [s mono] the stamp on this clock
        t_arr = min(max(t_stamp, lo), now_mono)
        self._pending.setdefault(i, []).append((t_arr, cmd.wheel_right, cmd.wheel_left, min(t_stamp, t_arr)))
        self.cmds_received += 1

    def _dropped_stamp(self, i: int, fresh: Freshness, age: float, tracker: str) -> None:
        """Count a command dropped for its stamp (STALE or FUTURE), log it at most once a second."""
        if fresh == Freshness.STALE:
            self.cmds_stale += 1
        else:
            self.cmds_future += 1
        now = time.monotonic()
        if now - self._last_stale_log.get(fresh, -math.inf) >= 1.0:  # each kind at most once a second
            self._last_stale_log[fresh] = now
            what = (f"{age:.3f} s old (> {self.p.cmd_timeout:g} s)" if fresh == Freshness.STALE
                    else f"{-age:.3f} s ahead of this clock (> {MAX_CLOCK_SKEW:g} s)")
            log.warning("%s: command from %s dropped: stamp %s (%d stale, %d future so far)", self.robots[i],
                        tracker, what, self.cmds_stale, self.cmds_future)

    def admit(self, i: int, epoch: int | None, tracker: str) -> bool:
        """Fencing: whether cart ``i`` obeys a command of claim ``epoch`` from ``tracker``.

        A command older than the newest epoch seen for the cart is dropped and counted
        (``cmds_fenced``, logged); a newer epoch becomes the cart's; None (not a fleet command) is
        always obeyed.  Every command path (per-robot key or batch) goes through here.
        """
        if epoch is None:
            return True
        newest = self.epoch[i]
        if epoch < newest:
            self.cmds_fenced += 1
            if self.cmds_fenced < 10 or self.cmds_fenced % 1000 == 0:
                log.warning("%s: fenced command from %s: epoch %d older than %d (%d fenced so far)",
                            self.robots[i], tracker, epoch, newest, self.cmds_fenced)
            return False
        if epoch > newest:
            self.epoch[i] = epoch
            log.info("%s: claim epoch %d (tracker %s)", self.robots[i], epoch, tracker)
        return True

    def _apply_wheels(self, idx: np.ndarray, q_r: np.ndarray, q_l: np.ndarray) -> None:
        """Set the held wheel speeds of carts ``idx`` (wheel limit, slip and true radii applied)."""
        q_max = self.p.cart.max_wheel_speed
        if q_max is not None:
            peak = np.maximum(np.abs(q_r), np.abs(q_l))
            scale = np.where(peak > q_max, q_max / np.maximum(peak, 1e-300), 1.0)
            q_r = q_r * scale
            q_l = q_l * scale
        self.q_right[idx] = q_r
        self.q_left[idx] = q_l
        self._update_twist(idx)

    def _update_twist(self, idx: np.ndarray) -> None:
        q_r, q_l = self.q_right[idx], self.q_left[idx]
        if self.p.slip > 0.0:
            q_r = q_r * (1.0 - self.rng.uniform(0.0, self.p.slip, q_r.size))
            q_l = q_l * (1.0 - self.rng.uniform(0.0, self.p.slip, q_l.size))
        R = self.p.cart.half_axle
        s_r, s_l = q_r * self.r_right[idx], q_l * self.r_left[idx]  # [m/s] wheel ground speeds
        self.v[idx] = 0.5 * (s_r + s_l)
        self.omega[idx] = (s_r - s_l) / (2.0 * R)

    def _advance(self, idx: np.ndarray, t_to: np.ndarray) -> None:
        """Integrate carts ``idx`` exactly from their state time to ``t_to`` under the held twist."""
        if idx.size == 0:
            return
        dt = np.maximum(t_to - self.t_state[idx], 0.0)
        x, y, th = kin.integrate_exact(self.x[idx], self.y[idx], self.theta[idx], self.v[idx],
                                       self.omega[idx], dt)
        self.x[idx], self.y[idx], self.theta[idx] = x, y, th
        self.t_state[idx] = np.maximum(self.t_state[idx], t_to)

    def step(self, now: float | None = None) -> None:
        """Advance every cart to ``now`` (monotonic [s]), applying the commands that arrived."""
        wall, mono = time.time(), time.monotonic()
        now = mono if now is None else now
        wall += now - mono  # [s UNIX] the wall time of ``now``
        self._drain_cmds(now, wall)
        pending, self._pending = self._pending, {}
        # command arrivals, in rounds so that each cart's commands are applied in order
        rounds = max((len(v) for v in pending.values()), default=0)
        for k in range(rounds):
            items = [(i, cmds[k]) for i, cmds in pending.items() if len(cmds) > k]
            idx = np.fromiter((i for i, _ in items), dtype=np.intp, count=len(items))
            t_arr = np.fromiter((c[0] for _, c in items), dtype=float, count=len(items))
            self._timeout(idx, t_arr)
            self._advance(idx, t_arr)
            self._apply_wheels(idx, np.fromiter((c[1] for _, c in items), dtype=float, count=len(items)),
                               np.fromiter((c[2] for _, c in items), dtype=float, count=len(items)))
            self.last_cmd[idx] = np.fromiter((c[3] for _, c in items), dtype=float, count=len(items))
        every = np.arange(len(self.robots))
        self._timeout(every, np.full(every.size, now))
        if self.p.slip > 0.0:
            moving = every[(self.q_right != 0.0) | (self.q_left != 0.0)]
            self._advance(moving, np.full(moving.size, now))
            self._update_twist(moving)  # a new slip draw per step
        self._advance(every, np.full(every.size, now))
        self.t_wall = wall

    def _timeout(self, idx: np.ndarray, t_to: np.ndarray) -> None:
        """Carts whose last command is older than cmd_timeout at ``t_to`` stop at the timeout instant."""
        t_stop = self.last_cmd[idx] + self.p.cmd_timeout
        moving = (self.q_right[idx] != 0.0) | (self.q_left[idx] != 0.0)
        hit = moving & (t_stop < t_to)
        if np.any(hit):
            j = idx[hit]
            self._advance(j, t_stop[hit])
            self.q_right[j] = 0.0
            self.q_left[j] = 0.0
            self.v[j] = 0.0
            self.omega[j] = 0.0

    # -------------------------------------------------------------------------------- poses
    def publish(self) -> None:
        """Publish every cart's pose (noise, drop and latency applied)."""
        n = len(self.robots)
        t = self.t_wall  # [s UNIX] the state's time, not the publication's
        x, y, th = self.x, self.y, self.theta
        if self.p.noise_xy > 0.0:
            x = x + self.rng.normal(0.0, self.p.noise_xy, n)
            y = y + self.rng.normal(0.0, self.p.noise_xy, n)
        if self.p.noise_theta > 0.0:
            th = kin.wrap_angle(th + self.rng.normal(0.0, self.p.noise_theta, n))
        keep = np.ones(n, dtype=bool) if self.p.drop <= 0.0 else self.rng.random(n) >= self.p.drop
        due = time.monotonic() + self.p.latency
        per_robot = keep
        if self.batching:
            self._publish_batch(t, x, y, th, keep, due)
            k = self._robot_every
            per_robot = keep & (np.arange(n) % k == self._ticks % k) if k else np.zeros(n, dtype=bool)
        self._ticks += 1
        xs, ys, ths, vs, ws = x.tolist(), y.tolist(), th.tolist(), self.v.tolist(), self.omega.tolist()
        for i in np.flatnonzero(per_robot).tolist():
            payload = (f'{{"t":{t!r},"x":{xs[i]!r},"y":{ys[i]!r},"theta":{ths[i]!r},'
                       f'"v":{vs[i]!r},"omega":{ws[i]!r}}}').encode()
            if self.p.latency > 0.0:
                self._delayed.append((due, self._pubs[i], payload))
            else:
                self._pubs[i].put(payload)
        self._flush_delayed()

    def _publish_batch(self, t: float, x: np.ndarray, y: np.ndarray, th: np.ndarray, keep: np.ndarray,
                       due: float) -> None:
        """One :class:`wire.batch.PoseBatch` of the kept carts (all stamped ``t`` [s UNIX])."""
        rec = np.empty(len(self.robots), POSE_DTYPE)
        rec["t"], rec["x"], rec["y"], rec["theta"], rec["v"], rec["omega"] = t, x, y, th, self.v, self.omega
        if keep.all():
            payload = self._pose_enc.encode(rec)
        else:  # drops: another id table every tick (a simulation option, not the fast path)
            idx = np.flatnonzero(keep)
            payload = encode_pose_batch(self.sim_id, [self.robots[i] for i in idx.tolist()], rec[idx])
        if self.p.latency > 0.0:
            self._delayed.append((due, self._batch_pub, payload))
        else:
            self._batch_pub.put(payload)

    def _flush_delayed(self) -> None:
        now = time.monotonic()
        while self._delayed and self._delayed[0][0] <= now:
            _, pub, payload = self._delayed.popleft()
            pub.put(payload)

    def tick(self, k: int = 0, deadline: float = 0.0) -> None:
        """One loop tick: integrate to now, publish poses; a stats line every ``stats_log_period``."""
        self.step()
        self.publish()
        now = time.monotonic()
        if now - self._last_log >= self.stats_log_period:
            self._last_log = now
            st = self.loop.snapshot()
            log.info("stats: %d carts, %d ticks, %d overruns, tick p50 %.2f ms p99 %.2f ms, "
                     "jitter p99 %.2f ms, %d commands (%d rejected, %d fenced, %d stale, %d future)",
                     len(self.robots), st.ticks, st.overruns, 1e3 * st.tick_p50, 1e3 * st.tick_p99,
                     1e3 * st.jitter_p99, self.cmds_received, self.cmds_rejected, self.cmds_fenced,
                     self.cmds_stale, self.cmds_future)

    def run(self) -> None:
        """Run at ``params.rate`` until :meth:`stop`."""
        self.loop.run(self.tick)

    def stop(self) -> None:
        self.loop.stop()

    def close(self) -> None:
        """Undeclare the subscriber, publishers and liveliness tokens."""
        for obj in [self._cmd_ring, self._batch_ring, self._batch_pub, *self._pubs, *self._tokens]:
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001 - session may already be closed
                pass
