"""``refcart ros2`` as a process over real Zenoh, the ROS side played by the test with rosbags CDR on the
keys the bridge (or rmw_zenoh) uses: pose and liveliness, commands and silence, the wheel limit, bad
input, fencing, stop, the TF pose source and the rmw_zenoh transport.  The same adapter against real
ROS 2 behind the real bridge: test_ros2_e2e.py."""

from __future__ import annotations

import json
import math
import re
import signal
import threading
import time
from dataclasses import dataclass

import pytest

from control.cart import DEFAULT_CART
from harness import Procs, wait_until
from robots.ros2 import msgs
from robots.ros2 import rmw_zenoh as rz
from wire.keys import Keys

pytestmark = pytest.mark.process

PREFIX = "rostest"
KEYS = Keys(PREFIX)
START = 60.0  # [s] process start-up on two loaded cores
CMD_TIMEOUT = 0.5  # [s] the adapter's default silence
ODOM_TIMEOUT = 0.5  # [s] the adapter's default pose freshness
LATE = 0.3  # [s] allowed on top of a timeout for scheduling on loaded cores


@dataclass
class Rx:
    t: float  # [s] arrival
    v: float
    omega: float
    stamp: float | None
    frame: str | None
    attachment: bytes | None = None


class CmdVel:
    """Every cmd_vel the adapter publishes on ``key``, decoded."""

    def __init__(self, session, key: str, stamped: bool) -> None:
        self.stamped = stamped
        self.lock = threading.Lock()
        self.rx = []
        self.sub = session.declare_subscriber(key, self.on)

    def on(self, s) -> None:
        data = s.payload.to_bytes()
        ts = msgs.typestore()
        frame = ts.deserialize_cdr(data, msgs.TWIST_STAMPED).header.frame_id if self.stamped else None
        v, w, stamp = msgs.decode_cmd_vel(data, stamped=self.stamped)
        att = s.attachment.to_bytes() if s.attachment is not None else None
        with self.lock:
            self.rx.append(Rx(time.time(), v, w, stamp, frame, att))

    def since(self, t: float) -> list[Rx]:
        with self.lock:
            return [r for r in self.rx if r.t >= t]

    def close(self) -> None:
        self.sub.undeclare()


class FakeOdom:
    """A robot's odometry at ``rate`` Hz on ``key`` (a thread), pose set by the test."""

    def __init__(self, session, key: str, rate: float = 50.0) -> None:
        self.pub = session.declare_publisher(key)
        self.rate = rate
        self.pose = (0.0, 0.0, 0.0)
        self.twist = (0.0, 0.0)
        self.running = threading.Event()
        self.stop_ev = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop_ev.wait(1.0 / self.rate):
            if self.running.is_set():
                self.pub.put(msgs.encode_odometry(time.time(), *self.pose, *self.twist))

    def close(self) -> None:
        self.stop_ev.set()
        self.thread.join()
        self.pub.undeclare()


def cmd(tracker: str, seq: int, v: float, omega: float = 0.0, epoch: int | None = None) -> bytes:
    r, R = DEFAULT_CART.wheel_radius, DEFAULT_CART.half_axle
    d = {"t": time.time(), "seq": seq, "tracker": tracker, "goal_id": "g", "v": v, "omega": omega,
         "wheel_right": (v + R * omega) / r, "wheel_left": (v - R * omega) / r}
    if epoch is not None:
        d["epoch"] = epoch
    return json.dumps(d).encode()


def restamp(payload: bytes) -> bytes:
    """``payload`` with its ``t`` set to now when it is a command object with a numeric stamp (the adapter
    drops commands older than its cmd_timeout); anything else (the malformed payloads) unchanged."""
    try:
        d = json.loads(payload)
    except ValueError:
        return payload
    if not isinstance(d, dict) or type(d.get("t")) not in (int, float):
        return payload
    return json.dumps({**d, "t": time.time()}).encode()


def stream(session, robot: str, payloads, rate: float = 50.0, fresh: bool = True) -> float:
    """Put ``payloads`` on ``P/<robot>/cmd`` at ``rate`` Hz, each stamped as it is sent unless not ``fresh``;
    the time of the last put."""
    pub = session.declare_publisher(KEYS.cmd(robot))
    t = time.time()
    for p in payloads:
        pub.put(restamp(p) if fresh else p)
        t = time.time()
        time.sleep(1.0 / rate)
    pub.undeclare()
    return t


def counters(proc, robot: str) -> dict[str, int]:
    """The newest stats line of ``robot`` in the adapter's log."""
    lines = [ln for ln in proc.text().splitlines() if f"stats {robot}: " in ln]
    if not lines:
        return {}
    return {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", lines[-1].split(f"stats {robot}: ")[1])}


def route_up(session, robot: str, payload: bytes, rx: CmdVel) -> None:
    """Send ``payload`` until ``rx`` sees a cmd_vel (a new publisher takes a moment to match)."""
    wait_until(lambda: stream(session, robot, [payload], 100) and rx.since(0), 15, 0.1,
               f"the adapter's command route of {robot}")


@pytest.fixture(scope="module")
def adapter(zenoh_hub):
    group = Procs("test_ros2_adapter/shared", zenoh_hub)
    p = group.refcart("adapter", "ros2", "--robot", "cart7=/robot7", "--robot", "cart8=/robot8", "--prefix",
                      PREFIX, "--stats-log-period", "0.5")
    p.wait_ready("serving 2 ROS 2 robot(s)", START)
    yield p
    group.close()


@pytest.fixture
def odom7(zenoh_hub):
    fake = FakeOdom(zenoh_hub.session, "robot7/odom")
    yield fake
    fake.close()


def alive_robots(session) -> set[str]:
    return {KEYS.last_segment(str(r.ok.key_expr)) for r in session.liveliness().get(KEYS.all_alive_robots(),
                                                                                  timeout=2.0) if r.ok}


def test_pose_carries_the_header_stamp_and_liveliness_follows_odometry(adapter, zenoh_hub, odom7):
    poses: list[tuple[float, dict]] = []
    sub = zenoh_hub.session.declare_subscriber(KEYS.pose("cart7"),
                                               lambda s: poses.append((time.time(),
                                                                       json.loads(s.payload.to_bytes()))))
    try:
        assert "cart7" not in alive_robots(zenoh_hub.session)  # no odometry yet: not announced
        odom7.pose, odom7.twist = (1.5, -0.5, 2.0), (0.25, -0.125)
        odom7.running.set()
        wait_until(lambda: len(poses) >= 20, 15, message="20 poses of cart7")
        t_rx, p = poses[-1]
        assert (p["x"], p["y"], p["v"], p["omega"]) == (1.5, -0.5, 0.25, -0.125)
        assert p["theta"] == pytest.approx(2.0, abs=1e-12)
        assert t_rx - 0.5 < p["t"] <= t_rx  # the odometry's header stamp (made by the fake robot)
        assert len({q["t"] for _, q in poses}) == len(poses)  # one pose per odometry message
        wait_until(lambda: "cart7" in alive_robots(zenoh_hub.session), 5, message="cart7 alive")
        assert "cart8" not in alive_robots(zenoh_hub.session)  # positive control: never fed
        odom7.running.clear()
        t_stop = time.time()
        wait_until(lambda: "cart7" not in alive_robots(zenoh_hub.session), ODOM_TIMEOUT + 3,
                   message="cart7's token withdrawn")
        assert time.time() - t_stop >= ODOM_TIMEOUT - 0.05
    finally:
        sub.undeclare()


def test_commands_become_twist_stamped_then_one_zero_after_silence(adapter, zenoh_hub):
    rx = CmdVel(zenoh_hub.session, "robot7/cmd_vel", stamped=True)
    try:
        route_up(zenoh_hub.session, "cart7", cmd("trk1", 0, 0.3, 0.2), rx)
        t0 = time.time()
        t_last = stream(zenoh_hub.session, "cart7", [cmd("trk1", k, 0.3, 0.2) for k in range(1, 51)])
        got = rx.since(t0)
        moving = [r for r in got if r.v]
        assert len(moving) >= 45  # every command forwarded (best effort: a couple may be dropped)
        for r in moving:
            assert (r.v, r.omega, r.frame) == (0.3, 0.2, "base_link")
            assert r.t - 0.25 <= r.stamp <= r.t  # stamped when published
        wait_until(lambda: any(r.v == 0.0 and r.omega == 0.0 for r in rx.since(t_last)), CMD_TIMEOUT + 2,
                   message="the zero command")
        zero = next(r for r in rx.since(t_last) if r.v == 0.0)
        assert CMD_TIMEOUT - 0.05 <= zero.t - t_last <= CMD_TIMEOUT + LATE
        time.sleep(1.0)  # nothing may follow the one zero command: observed over a second
        assert [(r.v, r.omega) for r in rx.since(zero.t)] == [(0.0, 0.0)]
        assert {(r.v, r.omega) for r in rx.since(t_last) if r.t < zero.t} <= {(0.3, 0.2)}  # the stream's tail
        # the wheel limit: 5 m/s straight is 100 rad/s on the wheels, scaled to 25 rad/s (1.25 m/s)
        t1 = time.time()
        stream(zenoh_hub.session, "cart7", [cmd("trk1", k, 5.0, 0.0) for k in range(5)])
        wait_until(lambda: any(r.v for r in rx.since(t1)), 5, message="the limited command")
        assert {r.v for r in rx.since(t1) if r.v} == {DEFAULT_CART.v_wheel_max}
    finally:
        rx.close()


def test_bad_input_is_dropped_counted_and_never_forwarded(adapter, zenoh_hub, odom7):
    poses: list[dict] = []
    sub = zenoh_hub.session.declare_subscriber(KEYS.pose("cart7"),
                                               lambda s: poses.append(json.loads(s.payload.to_bytes())))
    rx = CmdVel(zenoh_hub.session, "robot7/cmd_vel", stamped=True)
    raw = zenoh_hub.session.declare_publisher("robot7/odom")
    try:
        odom7.pose = (0.0, 0.0, 0.0)
        odom7.running.set()
        wait_until(lambda: len(poses) >= 5, 15, message="poses of cart7")
        before = counters(adapter, "cart7")
        # NaN, a malformed payload, a jump of 5 m in 20 ms, a stale stamp: none forwarded
        now = time.time()
        raw.put(msgs.encode_odometry(now, math.nan, 0.0, 0.0))
        raw.put(b"\x00\x01\x00\x00garbage")
        raw.put(b"")
        raw.put(msgs.encode_odometry(now + 0.5, 5.0, 0.0, 0.0))  # 5 m in 0.5 s: 4x the wheels' top speed
        raw.put(msgs.encode_odometry(now - 100.0, 0.0, 0.0, 0.0))
        cmdpub = zenoh_hub.session.declare_publisher(KEYS.cmd("cart7"))
        for bad in (b"{not json", b'{"t": 1, "seq": 0, "tracker": "x", "v": NaN, "omega": 0,'
                    b' "wheel_right": 0, "wheel_left": 0}', cmd("trk1", 0, 0.1)[:-1], b"[]",
                    cmd("trk1", 0, 0.1).replace(b'"seq": 0', b'"seq": -1')):
            cmdpub.put(bad)

        def counted() -> dict[str, int] | None:
            c = counters(adapter, "cart7")
            ok = (c.get("poses_bad", 0) >= before.get("poses_bad", 0) + 3
                  and c.get("poses_jump", 0) >= before.get("poses_jump", 0) + 1
                  and c.get("poses_stale", 0) >= before.get("poses_stale", 0) + 1
                  and c.get("cmds_bad", 0) >= before.get("cmds_bad", 0) + 5)
            return c if ok else None

        c = wait_until(counted, 5, 0.1, lambda: f"counters {counters(adapter, 'cart7')} after {before}")
        assert c["errors"] == before.get("errors", 0)  # all handled as bad input, none as a crash
        assert all(math.isfinite(p["x"]) and abs(p["x"]) < 1.0 and p["t"] > now - 50 for p in poses)
        assert not [r for r in rx.since(now) if r.v]
        assert adapter.alive()
        # positive control: a valid command still goes through
        cmdpub.put(cmd("trk1", 1, 0.1))
        wait_until(lambda: any(r.v == 0.1 for r in rx.since(now)), 5, message="the valid command")
        cmdpub.undeclare()
        # a robot that really moved (relocalised): after ODOM_TIMEOUT without an accepted pose, a new start
        odom7.pose = (5.0, 0.0, 0.0)
        wait_until(lambda: poses[-1]["x"] == 5.0, ODOM_TIMEOUT + 5, message="the relocalised pose taken")
        assert "pose back after" in adapter.text()
    finally:
        raw.undeclare()
        sub.undeclare()
        rx.close()


def test_stale_and_future_stamped_commands_are_dropped_and_counted(adapter, zenoh_hub):
    rx = CmdVel(zenoh_hub.session, "robot7/cmd_vel", stamped=True)
    try:
        route_up(zenoh_hub.session, "cart7", cmd("trk1", 0, 0.05), rx)
        before = counters(adapter, "cart7").get("cmds_stale", 0)
        t0 = time.time()
        late = {**json.loads(cmd("trk1", 1, 0.25)), "t": t0 - 5 * CMD_TIMEOUT}  # made long ago
        ahead = {**json.loads(cmd("trk1", 2, 0.25)), "t": t0 + 5.0}  # a clock far ahead
        stream(zenoh_hub.session, "cart7", [json.dumps(d).encode() for d in (late, ahead) * 10], fresh=False)
        wait_until(lambda: counters(adapter, "cart7").get("cmds_stale", 0) >= before + 20, 5, 0.1,
                   lambda: f"stale commands counted: {counters(adapter, 'cart7')}")
        assert not [r for r in rx.since(t0) if r.v == 0.25]
        # positive control: the same command stamped now is forwarded
        stream(zenoh_hub.session, "cart7", [cmd("trk1", 3, 0.25)])
        wait_until(lambda: any(r.v == 0.25 for r in rx.since(t0)), 5, message="the fresh command")
    finally:
        rx.close()


def test_fencing_by_tracker_lock_then_by_epoch(adapter, zenoh_hub):
    rx = CmdVel(zenoh_hub.session, "robot8/cmd_vel", stamped=True)
    fenced0 = counters(adapter, "cart8").get("cmds_fenced", 0)
    try:
        route_up(zenoh_hub.session, "cart8", cmd("trkA", 0, 0.1), rx)
        # trkA holds the lock: trkB's interleaved commands are dropped
        t0 = time.time()
        stream(zenoh_hub.session, "cart8", [cmd("trkA" if k % 2 else "trkB", k, 0.1 if k % 2 else 0.2)
                                            for k in range(40)])
        assert {r.v for r in rx.since(t0) if r.v} == {0.1}
        assert "fencing by tracker id: locked onto trkA" in adapter.text()
        # a silence releases the lock (and sends the one zero command): trkB is taken
        wait_until(lambda: any(r.v == 0 for r in rx.since(t0)), CMD_TIMEOUT + 2, message="zero after silence")
        t1 = time.time()
        stream(zenoh_hub.session, "cart8", [cmd("trkB", k, 0.2) for k in range(5)])
        assert {r.v for r in rx.since(t1) if r.v} == {0.2}
        # with epochs: an older epoch is dropped whoever sends it, a newer one wins
        t2 = time.time()
        stream(zenoh_hub.session, "cart8", [cmd("trkB", 10, 0.3, epoch=2), cmd("trkA", 11, 0.4, epoch=1),
                                            cmd("trkA", 12, 0.5, epoch=3), cmd("trkB", 13, 0.6, epoch=2)])
        assert [r.v for r in rx.since(t2) if r.v] == [0.3, 0.5]
        wait_until(lambda: counters(adapter, "cart8").get("cmds_fenced", 0) >= fenced0 + 20 + 2, 3,
                   message=lambda: f"22 more fenced commands counted: {counters(adapter, 'cart8')}")
    finally:
        rx.close()


def test_stopping_the_adapter_sends_a_zero_twist_at_once(zenoh_hub, tmp_path):
    """Plain Twist; SIGTERM: one zero command to every robot within 0.6 s."""
    rx = {r: CmdVel(zenoh_hub.session, f"robot{r}/cmd_vel", stamped=False) for r in (1, 2)}
    with Procs(tmp_path, zenoh_hub) as group:
        p = group.refcart("adapter-twist", "ros2", "--robot", "c1=/robot1", "--robot", "c2=/robot2",
                          "--cmd-type", "twist", "--prefix", PREFIX)
        p.wait_ready("serving 2 ROS 2 robot(s)", START)
        route_up(zenoh_hub.session, "c1", cmd("t", 0, 0.2), rx[1])
        assert [(r.v, r.omega, r.stamp) for r in rx[1].since(0)][0] == (0.2, 0.0, None)
        t_stop = time.time()
        p.signal(signal.SIGTERM)
        assert p.wait(20) == 0
        for r in (1, 2):
            zeros = [x for x in rx[r].since(t_stop) if x.v == 0.0 and x.omega == 0.0]
            assert zeros and zeros[0].t - t_stop <= 0.6, (r, zeros)
    for c in rx.values():
        c.close()


def tf_key(domain: int, robot: int, topic: str, ros_type: str) -> str:
    fq = f"/robot{robot}/{topic}"
    return rz.topic_key(domain, fq, msgs.dds_type_name(ros_type), msgs.type_hash(ros_type))


def test_tf_pose_source_over_rmw_zenoh(zenoh_hub, tmp_path):
    """map -> odom on tf_static (transient local, published *before* the adapter starts), odom ->
    base_link on tf, the twist from odom, Twist commands with the rmw_zenoh attachment, and the tokens."""
    import zenoh
    import zenoh.ext as zext

    from session.zconf import build_config

    conf = build_config(connect=[zenoh_hub.endpoint], mode="client", env={})
    conf.insert_json5("timestamping/enabled", "true")
    robot_side = zenoh.open(conf)
    static = zext.declare_advanced_publisher(robot_side, tf_key(5, 9, "tf_static", msgs.TF_MESSAGE),
                                             cache=zext.CacheConfig(max_samples=1), publisher_detection=True)
    static.put(msgs.encode_tf([(time.time(), "map", "odom", 2.0, 1.0, math.pi / 2)]))
    tf_pub = robot_side.declare_publisher(tf_key(5, 9, "tf", msgs.TF_MESSAGE))
    odom_pub = robot_side.declare_publisher(tf_key(5, 9, "odom", msgs.ODOMETRY))
    rx = CmdVel(zenoh_hub.session, tf_key(5, 9, "cmd_vel", msgs.TWIST), stamped=False)
    poses: list[dict] = []
    sub = zenoh_hub.session.declare_subscriber(KEYS.pose("cart9"),
                                               lambda s: poses.append(json.loads(s.payload.to_bytes())))
    tokens: set[str] = set()
    lv = zenoh_hub.session.liveliness().declare_subscriber(
        "@ros2_lv/5/**", lambda s: tokens.add(str(s.key_expr)), history=True)
    try:
        with Procs(tmp_path, zenoh_hub) as group:
            p = group.refcart("adapter-tf", "ros2", "--robot", "cart9=/robot9", "--transport", "rmw_zenoh",
                              "--domain", "5", "--pose-source", "tf", "--cmd-type", "twist",
                              "--prefix", PREFIX)
            p.wait_ready("serving 1 ROS 2 robot(s)", START)

            def feed() -> bool:
                now = time.time()
                odom_pub.put(msgs.encode_odometry(now, 0.0, 0.0, 0.0, 0.3, 0.1))
                tf_pub.put(msgs.encode_tf([(now, "odom", "base_link", 1.0, 0.0, 0.25)]))
                # the tf and odom subscriptions match one after the other: poses composed before the
                # first odometry arrived carry no twist yet
                return len(poses) >= 5 and (poses[-1]["v"], poses[-1]["omega"]) == (0.3, 0.1)

            wait_until(feed, 15, 0.02, lambda: f"poses of cart9 with the odometry's twist: {poses[-1:]}")
            last = poses[-1]
            # base_link at (1, 0) in odom, odom at (2, 1) turned by pi/2 in map: (2, 2), heading pi/2 + 0.25
            assert (last["x"], last["y"]) == pytest.approx((2.0, 2.0), abs=1e-12)
            assert last["theta"] == pytest.approx(math.pi / 2 + 0.25, abs=1e-12)
            assert (last["v"], last["omega"]) == (0.3, 0.1)
            route_up(zenoh_hub.session, "cart9", cmd("t", 0, 0.2, 0.1), rx)
            r = rx.since(0)[0]
            assert (r.v, r.omega, r.stamp) == (0.2, 0.1, None)
            att = rz.decode_attachment(r.attachment)
            assert att.seq >= 1 and abs(att.timestamp_ns / 1e9 - r.t) < 1.0
            kinds = {t.split("/")[5] for t in tokens}
            assert {"NN", "MP", "MS"} <= kinds
            assert any(t.endswith("/::,10:,:,:,,") and "%robot9%cmd_vel" in t for t in tokens)
            assert any("%robot9%tf_static" in t and t.endswith("/:1:,1:,:,:,,") for t in tokens)
    finally:
        for obj in (lv, sub, static, tf_pub, odom_pub):
            obj.undeclare()
        rx.close()
        robot_side.close()
