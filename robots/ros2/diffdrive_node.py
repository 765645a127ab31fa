"""A ROS 2 diff-drive robot in one rclpy node: what a ``diff_drive_controller`` does, without hardware.

Run it with the Python of a ROS 2 environment (it imports rclpy and the message packages, nothing of
refcart)::

    python robots/ros2/diffdrive_node.py --namespace /robot7 --cmd-type twist_stamped

- subscribes ``<ns>/cmd_vel`` (``geometry_msgs/TwistStamped`` or ``Twist``, reliable, depth 10);
- integrates the held twist exactly (an arc) between commands and ticks;
- stops when no ``cmd_vel`` arrived for ``--cmd-timeout`` (``diff_drive_controller``'s
  ``cmd_vel_timeout``, 0.5 s);
- publishes ``nav_msgs/Odometry`` on ``<ns>/odom`` at ``--rate`` Hz (50), frame ``odom`` ->
  ``base_link``, stamped with the wall clock, twist = the twist being applied.

``--cmd-log FILE`` appends one JSON line per ``cmd_vel`` received: ``{"t": arrival [s UNIX], "v": [m/s],
"omega": [rad/s], "stamp": header stamp [s] or null}`` (the tests read it).  On SIGINT/SIGTERM it
prints a summary line ``diffdrive: <n> cmd_vel, <rate> Hz while commanded``.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time


def arc(x: float, y: float, th: float, v: float, w: float, dt: float) -> tuple[float, float, float]:
    """Exact pose after ``dt`` [s] at constant ``(v [m/s], w [rad/s])``."""
    if abs(w * dt) < 1e-9:
        return x + v * dt * math.cos(th), y + v * dt * math.sin(th), th
    th2 = th + w * dt
    return x + v / w * (math.sin(th2) - math.sin(th)), y - v / w * (math.cos(th2) - math.cos(th)), \
        math.atan2(math.sin(th2), math.cos(th2))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--namespace", default="/robot7")
    ap.add_argument("--cmd-type", choices=["twist_stamped", "twist"], default="twist_stamped")
    ap.add_argument("--rate", type=float, default=50.0, help="odometry rate [Hz]")
    ap.add_argument("--cmd-timeout", type=float, default=0.5, help="[s] stop without cmd_vel")
    ap.add_argument("--pose", default="0,0,0", help="start pose x,y,theta [m,m,rad]")
    ap.add_argument("--cmd-log", default=None, help="append one JSON line per cmd_vel to this file")
    args = ap.parse_args(argv)

    import rclpy
    from geometry_msgs.msg import Twist, TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node

    stamped = args.cmd_type == "twist_stamped"
    x0, y0, th0 = (float(a) for a in args.pose.split(","))

    class DiffDrive(Node):
        def __init__(self) -> None:
            super().__init__("diffdrive", namespace=args.namespace)
            self.x, self.y, self.th = x0, y0, th0
            self.v = self.w = 0.0  # [m/s], [rad/s] applied twist
            self.t_state = self.last_cmd = time.time()
            self.n_cmd = 0
            self.first_cmd = self.last_rx = None
            self.log = open(args.cmd_log, "a", buffering=1) if args.cmd_log else None  # noqa: SIM115
            self.pub = self.create_publisher(Odometry, "odom", 10)
            self.create_subscription(TwistStamped if stamped else Twist, "cmd_vel", self.on_cmd, 10)
            self.create_timer(1.0 / args.rate, self.tick)

        def advance_to(self, t: float) -> None:
            dt = max(0.0, t - self.t_state)
            self.x, self.y, self.th = arc(self.x, self.y, self.th, self.v, self.w, dt)
            self.t_state = max(self.t_state, t)

        def advance(self, now: float) -> None:
            if now - self.last_cmd > args.cmd_timeout and (self.v or self.w):
                self.advance_to(self.last_cmd + args.cmd_timeout)  # stopped at the timeout instant
                self.v, self.w = 0.0, 0.0
            self.advance_to(now)

        def on_cmd(self, msg) -> None:
            now = time.time()
            tw = msg.twist if stamped else msg
            self.advance(now)
            v, w = float(tw.linear.x), float(tw.angular.z)
            if math.isfinite(v) and math.isfinite(w):
                self.v, self.w, self.last_cmd = v, w, now
            self.n_cmd += 1
            self.first_cmd = self.first_cmd or now
            self.last_rx = now
            if self.log:
                stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 if stamped else None
                frame = msg.header.frame_id if stamped else None
                rec = {"t": now, "v": v, "omega": w, "stamp": stamp, "frame": frame}
                self.log.write(json.dumps(rec) + "\n")

        def tick(self) -> None:
            now = time.time()
            self.advance(now)
            o = Odometry()
            o.header.frame_id, o.child_frame_id = "odom", "base_link"
            ns = time.time_ns()
            o.header.stamp.sec, o.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
            o.pose.pose.position.x, o.pose.pose.position.y = self.x, self.y
            o.pose.pose.orientation.z = math.sin(self.th / 2)
            o.pose.pose.orientation.w = math.cos(self.th / 2)
            o.twist.twist.linear.x, o.twist.twist.angular.z = self.v, self.w
            self.pub.publish(o)

    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = DiffDrive()
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    print(f"diffdrive {args.namespace} ready ({args.cmd_type}, odom at {args.rate:g} Hz)", flush=True)
    try:
        while not stop and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        span = (node.last_rx - node.first_cmd) if node.n_cmd > 1 else 0.0
        rate = (node.n_cmd - 1) / span if span > 0 else 0.0
        print(f"diffdrive: {node.n_cmd} cmd_vel, {rate:.1f} Hz while commanded", flush=True)
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
