"""The ROS 2 robot adapter: any ROS 2 diff-drive robot becomes a refcart cart.

Per robot (``cart7`` = ROS namespace ``/robot7``) a :class:`RobotLink`:

- **pose**: each ``nav_msgs/Odometry`` (pose source ``odom``), or the TF chain ``map -> odom ->
  base_link`` from ``tf``/``tf_static`` (pose source ``tf``), becomes a refcart pose on
  ``P/<robot>/pose`` stamped with the message's header time; ``v``, ``omega`` are the odometry's
  twist (``linear.x``, ``angular.z``).
- **commands**: each refcart command on ``P/<robot>/cmd`` becomes one ``cmd_vel`` (Twist, or
  TwistStamped stamped at publication with ``frame_id`` the base frame), its wheel speeds held
  within the cart's limit (both scaled by one factor: curvature kept).
- **liveliness**: the token ``P/alive/robot/<robot>`` exists only while the newest accepted pose
  arrived less than ``odom_timeout`` ago.
- **silence**: no accepted command for ``cmd_timeout`` -> one zero command, then nothing; one zero
  command again when the adapter stops.  Commands are timed from their stamp (:mod:`wire.stamps`, the
  rule the simulated cart follows too): one older than ``cmd_timeout`` on arrival, or stamped beyond the
  clock skew ahead, is dropped and counted (``cmds_stale``), and an accepted one is obeyed at most
  ``cmd_timeout`` past its stamp.
- **bad input**: NaN/Inf, a malformed message, a stamp older than the previous one, or a pose
  further from the previous (fresh) one than ``v_max dt + jump_margin_xy`` (or turned more than
  ``omega_max dt + jump_margin_theta``) is dropped, counted and logged (rate-limited), never
  forwarded.  After ``odom_timeout`` without an accepted pose the next one is taken as a new start
  (a relocalised robot comes back; the tracker has failed the goal in between).
- **fencing**: commands carrying an integer ``epoch`` older than the newest seen are dropped;
  commands without one lock the robot onto the tracker id of the first accepted command, other
  trackers' commands are dropped until a silence releases the lock.

Every callback catches its own exceptions (counted, logged rate-limited): no message stops the process.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Any

from control.cart import DEFAULT_CART, CartParams
from control.kinematics import wrap_angle
from process.loop import FixedRateLoop
from process.ratelog import RateLimitedLog
from robots.ros2 import msgs
from robots.ros2.tf import TfTree
from robots.ros2.transport import Transport, resolve
from session.zconf import declare_publisher
from wire.keys import Keys, validate_robot_id
from wire.payloads import Cmd, Pose
from wire.stamps import DEFAULT_CMD_TIMEOUT, Freshness, classify

__all__ = ["AdapterParams", "CmdType", "Counters", "PoseSource", "RobotLink",
           "Ros2Adapter", "limit_twist"]

log = logging.getLogger("refcart.ros2")

DEFAULT_ODOM_TIMEOUT = 0.5  # [s] pose age (by arrival) that withdraws the liveliness token
DEFAULT_RATE = 50.0  # [Hz] housekeeping loop (silence, liveliness, stats)
JUMP_MARGIN_XY = 0.05  # [m] allowed beyond v_max dt between two poses
JUMP_MARGIN_THETA = 0.2  # [rad] allowed beyond omega_max dt
LOG_EVERY = 5.0  # [s] at most one log line per robot and kind of trouble in this period


class CmdType(StrEnum):
    """The ``cmd_vel`` message type."""

    TWIST_STAMPED = "twist_stamped"
    TWIST = "twist"


class PoseSource(StrEnum):
    """Where the pose comes from."""

    ODOM = "odom"
    TF = "tf"


@dataclass(frozen=True)
class AdapterParams:
    """Parameters of the adapter (every robot of one process shares them)."""

    cart: CartParams = DEFAULT_CART  # r [m], R [m], wheel limit [rad/s]: the real robot's
    cmd_type: CmdType = CmdType.TWIST_STAMPED
    pose_source: PoseSource = PoseSource.ODOM
    cmd_timeout: float = DEFAULT_CMD_TIMEOUT  # [s]
    odom_timeout: float = DEFAULT_ODOM_TIMEOUT  # [s]
    rate: float = DEFAULT_RATE  # [Hz]
    jump_margin_xy: float = JUMP_MARGIN_XY  # [m]
    jump_margin_theta: float = JUMP_MARGIN_THETA  # [rad]
    cmd_topic: str = "cmd_vel"  # relative names resolve under each robot's namespace
    odom_topic: str = "odom"
    tf_topic: str = "tf"
    tf_static_topic: str = "tf_static"
    map_frame: str = "map"
    base_frame: str = "base_link"
    stats_log_period: float = 10.0  # [s]

    @property
    def v_max(self) -> float:
        """[m/s] fastest forward speed of the mid-axle point (inf without a wheel limit)."""
        return self.cart.v_wheel_max

    @property
    def omega_max(self) -> float:
        """[rad/s] fastest turn (inf without a wheel limit)."""
        return self.cart.v_wheel_max / self.cart.half_axle


def limit_twist(v: float, omega: float, cart: CartParams) -> tuple[float, float, bool]:
    """``(v, omega, limited)``: the twist scaled so that both wheel speeds stay within the cart's limit.

    Wheel speeds of map (4): ``q_R = (v + R omega) / r``, ``q_L = (v - R omega) / r`` [rad/s].
    """
    if cart.max_wheel_speed is None:
        return v, omega, False
    r, R = cart.wheel_radius, cart.half_axle
    peak = max(abs(v + R * omega), abs(v - R * omega)) / r
    if peak <= cart.max_wheel_speed:
        return v, omega, False
    k = cart.max_wheel_speed / peak
    return v * k, omega * k, True


@dataclass
class Counters:
    """What one robot link has seen (monotonic counts since start)."""

    poses_in: int = 0  # odometry / tf messages received
    poses_out: int = 0  # refcart poses published
    poses_bad: int = 0  # malformed or non-finite: dropped
    poses_jump: int = 0  # implausible jump: dropped
    poses_stale: int = 0  # stamp not after the previous one: dropped
    cmds_in: int = 0  # refcart commands received
    cmds_out: int = 0  # cmd_vel published (zero commands included)
    cmds_bad: int = 0  # malformed or non-finite: dropped
    cmds_fenced: int = 0  # older epoch or another tracker: dropped
    cmds_stale: int = 0  # stamp older than cmd_timeout on arrival, or ahead beyond the clock skew: dropped
    cmds_limited: int = 0  # scaled to the wheel limit
    zero_cmds: int = 0  # zero commands after a silence or at stop
    errors: int = 0  # exceptions caught in a callback

    def line(self) -> str:
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self))


@dataclass
class _State:
    last_pose: tuple[float, float, float, float] | None = None  # (t [s], x [m], y [m], theta [rad])
    last_pose_mono: float = -math.inf  # [s] arrival of the newest accepted pose
    twist: tuple[float, float] = (0.0, 0.0)  # [m/s, rad/s] newest odometry twist
    twist_mono: float = -math.inf  # [s] its arrival
    last_cmd_mono: float = -math.inf  # [s] arrival of the newest accepted command
    moving: bool = False  # a non-silent command stream is being forwarded
    tracker: str | None = None  # tracker id the robot is locked onto (no epoch)
    epoch: int | None = None  # newest epoch seen
    alive: Any = None  # the liveliness token while fresh
    tf: TfTree = field(default_factory=TfTree)


class RobotLink:
    """One ROS robot as one refcart cart (see the module docstring)."""

    def __init__(self, session: Any, robot: str, namespace: str, transport: Transport,
                 params: AdapterParams, keys: Keys) -> None:
        self.session = session
        self.robot = validate_robot_id(robot)
        self.namespace = namespace
        self.p = params
        self.keys = keys
        self.transport = transport
        self.counters = Counters()
        self.warn = RateLimitedLog(log, period=LOG_EVERY)
        self.state = _State()
        self.lock = threading.Lock()
        self.stamped = params.cmd_type == CmdType.TWIST_STAMPED
        cmd_type = msgs.TWIST_STAMPED if self.stamped else msgs.TWIST
        self.cmd_topic = resolve(namespace, params.cmd_topic)
        self.odom_topic = resolve(namespace, params.odom_topic)
        self._put_cmd_vel = transport.publisher(namespace, self.cmd_topic, cmd_type)
        self._pose_pub = declare_publisher(session, keys.pose(robot), "pose")
        transport.subscribe(namespace, self.odom_topic, msgs.ODOMETRY, self._guard("odometry", self.on_odom))
        if params.pose_source == PoseSource.TF:
            for topic, static in ((params.tf_topic, False), (params.tf_static_topic, True)):
                on_tf = self._guard("tf", lambda b, s=static: self.on_tf(b, s))
                transport.subscribe(namespace, resolve(namespace, topic), msgs.TF_MESSAGE, on_tf,
                                    transient_local=static)
        on_cmd = self._guard("command", lambda s: self.on_cmd(s.payload.to_bytes()))
        self._cmd_sub = session.declare_subscriber(keys.cmd(robot), on_cmd)

    def _guard(self, what: str, fn: Callable[[Any], None]) -> Callable[[Any], None]:
        def call(arg: Any) -> None:
            try:
                fn(arg)
            except Exception as exc:  # noqa: BLE001 - no message may stop the process
                self.counters.errors += 1
                self.warn.warning(f"error-{what}", "%s: %s callback failed: %s: %s", self.robot, what,
                                  type(exc).__name__, exc)

        return call

    # ------------------------------------------------------------------------------------ poses
    def on_odom(self, data: bytes) -> None:
        """One Odometry payload: the pose (source ``odom``) or the twist (source ``tf``)."""
        self.counters.poses_in += self.p.pose_source == PoseSource.ODOM
        try:
            od = msgs.decode_odometry(data)
        except Exception as exc:  # noqa: BLE001 - rosbags raises several error types
            self._bad_pose(f"malformed Odometry ({type(exc).__name__}: {exc})")
            return
        if not od.finite():
            self._bad_pose(f"non-finite Odometry (t={od.t} x={od.x} y={od.y} theta={od.theta} v={od.v} "
                           f"omega={od.omega})")
            return
        now = time.monotonic()
        with self.lock:
            self.state.twist, self.state.twist_mono = (od.v, od.omega), now
        if self.p.pose_source == PoseSource.ODOM:
            self._accept(od.t, od.x, od.y, od.theta, od.v, od.omega, now)

    def on_tf(self, data: bytes, static: bool) -> None:
        """One TFMessage payload: update the tree, publish the pose when the robot's edge moved."""
        self.counters.poses_in += 1
        try:
            transforms = msgs.decode_tf(data)
        except Exception as exc:  # noqa: BLE001
            self._bad_pose(f"malformed TFMessage ({type(exc).__name__}: {exc})")
            return
        with self.lock:
            refused = self.state.tf.update(transforms, static)
            pose = self.state.tf.lookup(self.p.map_frame, self.p.base_frame)
            twist, twist_mono = self.state.twist, self.state.twist_mono
        if refused:
            self._bad_pose(f"{refused} transform(s) refused (non-finite, stale or self-parented)")
        if pose is None or not any(tr.child == self.p.base_frame or static for tr in transforms):
            return
        now = time.monotonic()
        v, omega = twist if now - twist_mono <= self.p.odom_timeout else (0.0, 0.0)
        self._accept(pose.t, pose.x, pose.y, pose.theta, v, omega, now)

    def _bad_pose(self, why: str) -> None:
        self.counters.poses_bad += 1
        self.warn.warning("bad-pose", "%s: pose dropped: %s", self.robot, why)

    def _accept(self, t: float, x: float, y: float, theta: float, v: float, omega: float, now: float) -> None:
        with self.lock:
            st = self.state
            prev, fresh = st.last_pose, now - st.last_pose_mono <= self.p.odom_timeout
            if prev is not None and fresh:
                dt = t - prev[0]
                if dt <= 0.0:
                    self.counters.poses_stale += 1
                    self.warn.warning("stale-pose", "%s: pose dropped: stamp %.6f not after %.6f",
                                      self.robot, t, prev[0])
                    return
                dist = math.hypot(x - prev[1], y - prev[2])
                turn = abs(float(wrap_angle(theta - prev[3])))
                if (dist > self.p.v_max * dt + self.p.jump_margin_xy
                        or turn > self.p.omega_max * dt + self.p.jump_margin_theta):
                    self.counters.poses_jump += 1
                    self.warn.warning("jump", "%s: pose dropped: jumped %.3f m / %.3f rad in %.3f s",
                                      self.robot, dist, turn, dt)
                    return
            elif prev is not None:
                log.info("%s: pose back after %.2f s without one", self.robot, now - st.last_pose_mono)
            payload = Pose(t=t, x=x, y=y, theta=float(wrap_angle(theta)), v=v, omega=omega).encode()
            st.last_pose, st.last_pose_mono = (t, x, y, theta), now
        self._pose_pub.put(payload)
        self.counters.poses_out += 1

    # --------------------------------------------------------------------------------- commands
    def on_cmd(self, data: bytes) -> None:
        """One refcart command: fenced, limited, forwarded as ``cmd_vel``."""
        self.counters.cmds_in += 1
        try:
            d = json.loads(data)
            cmd = Cmd.from_dict(d)
            epoch = d.get("epoch")
            if epoch is not None and (isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0):
                raise ValueError(f"epoch {epoch!r} is not a non-negative integer")
        except (ValueError, TypeError, RecursionError) as exc:  # ProtocolError is a ValueError
            self.counters.cmds_bad += 1
            self.warn.warning("bad-cmd", "%s: command dropped: %s", self.robot, exc)
            return
        fresh = classify(cmd.t, time.time(), self.p.cmd_timeout)  # the one stamp rule (wire.stamps)
        if fresh is not Freshness.FRESH:
            self.counters.cmds_stale += 1
            self.warn.warning("stale-cmd", "%s: command from %s dropped: stamp %s (%.3f s from now)",
                              self.robot, cmd.tracker, fresh.name.lower(), cmd.t - time.time())
            return
        with self.lock:
            st = self.state
            if epoch is not None:
                if st.epoch is not None and epoch < st.epoch:
                    self._fenced(f"epoch {epoch} older than {st.epoch} (tracker {cmd.tracker})")
                    return
                if st.epoch != epoch:
                    log.info("%s: fencing by epoch: now %d (tracker %s)", self.robot, epoch, cmd.tracker)
                st.epoch = epoch
            else:
                if st.tracker is None:
                    st.tracker = cmd.tracker
                    log.info("%s: fencing by tracker id: locked onto %s until a %.2f s silence", self.robot,
                             cmd.tracker, self.p.cmd_timeout)
                elif cmd.tracker != st.tracker:
                    self._fenced(f"from tracker {cmd.tracker}, locked onto {st.tracker}")
                    return
            v, omega, limited = limit_twist(cmd.v, cmd.omega, self.p.cart)
            now_mono = time.monotonic()  # the silence counts from the stamp (at most now: skew)
            st.last_cmd_mono, st.moving = now_mono - max(0.0, time.time() - cmd.t), True
            self._send(v, omega)
        self.counters.cmds_limited += limited

    def _fenced(self, why: str) -> None:
        self.counters.cmds_fenced += 1
        self.warn.warning("fenced", "%s: command dropped: %s", self.robot, why)

    def _send(self, v: float, omega: float) -> None:
        self._put_cmd_vel(msgs.encode_cmd_vel(v, omega, stamped=self.stamped, t=time.time(),
                                              frame_id=self.p.base_frame))
        self.counters.cmds_out += 1

    def stop_robot(self, why: str, silent_since: float | None = None) -> bool:
        """Publish one zero command and forward nothing until the next accepted command.

        With ``silent_since`` [s monotonic], only if no command was accepted since then (checked under
        the lock, so a command arriving meanwhile wins).  Returns whether the zero command was sent.
        """
        with self.lock:
            st = self.state
            if silent_since is not None and (not st.moving or st.last_cmd_mono > silent_since):
                return False
            st.moving = False
            st.tracker = None
            self._send(0.0, 0.0)
        self.counters.zero_cmds += 1
        log.info("%s: zero command sent (%s)", self.robot, why)
        return True

    # ------------------------------------------------------------------------------------- loop
    def tick(self, now: float) -> None:
        """Silence and liveliness."""
        st = self.state
        if st.moving and now - st.last_cmd_mono > self.p.cmd_timeout:
            self.stop_robot(f"no command for {self.p.cmd_timeout:g} s; tracker lock released",
                            silent_since=now - self.p.cmd_timeout)
        fresh = now - st.last_pose_mono <= self.p.odom_timeout
        if fresh and st.alive is None:
            st.alive = self.session.liveliness().declare_token(self.keys.alive_robot(self.robot))
            log.info("%s: online (pose from %s %s)", self.robot, self.p.pose_source.value,
                     self.odom_topic if self.p.pose_source == PoseSource.ODOM else self.p.tf_topic)
        elif not fresh and st.alive is not None:
            st.alive.undeclare()
            st.alive = None
            log.warning("%s: offline: no pose for %.2f s", self.robot, self.p.odom_timeout)

    def close(self) -> None:
        """Zero command, then undeclare the token, the publishers and the subscriber."""
        try:
            self.stop_robot("adapter stopping")
        except Exception as exc:  # noqa: BLE001 - the session may be gone
            log.warning("%s: no zero command at stop: %s", self.robot, exc)
        for obj in (self.state.alive, self._cmd_sub, self._pose_pub):
            try:
                if obj is not None:
                    obj.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self.state.alive = None


class Ros2Adapter:
    """Several :class:`RobotLink` on one session and one housekeeping loop."""

    def __init__(self, session: Any, robots: dict[str, str], transport: Transport,
                 params: AdapterParams | None = None, keys: Keys | None = None) -> None:
        self.p = params or AdapterParams()
        self.transport = transport
        keys = keys or Keys()
        self.links = [RobotLink(session, r, ns, transport, self.p, keys) for r, ns in robots.items()]
        self.loop = FixedRateLoop(self.p.rate)
        self._last_log = time.monotonic()

    def tick(self, k: int = 0, deadline: float = 0.0) -> None:
        now = time.monotonic()
        for link in self.links:
            try:
                link.tick(now)
            except Exception as exc:  # noqa: BLE001 - the loop must go on
                link.counters.errors += 1
                link.warn.warning("error-tick", "%s: tick failed: %s: %s", link.robot, type(exc).__name__,
                                  exc)
        if now - self._last_log >= self.p.stats_log_period:
            self._last_log = now
            for link in self.links:
                log.info("stats %s: %s", link.robot, link.counters.line())

    def run(self) -> None:
        """Run the housekeeping loop until :meth:`stop`."""
        self.loop.run(self.tick)

    def stop(self) -> None:
        self.loop.stop()

    def close(self) -> None:
        """Zero command to every robot, then undeclare everything."""
        for link in self.links:
            link.close()
            log.info("final stats %s: %s", link.robot, link.counters.line())
        self.transport.close()
