"""Offline closed loop for the tracker core tests: ideal carts, scripted pose outages, jumps and lag."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from control import kinematics as kin
from tracker.core import TrackerCore
from wire.payloads import Reference
from wire.stamps import DEFAULT_CMD_TIMEOUT

T0 = 1_000_000.0  # [s] a UNIX-like time origin for the offline runs


@dataclass
class Step:
    """What the world does at one tick (defaults: a fresh true pose, the cart obeys)."""

    publish: bool = True  # a pose is published this tick
    moves: bool = True  # the cart integrates its command (False: frozen or blocked)
    speed: float = 1.0  # [-] fraction of the commanded twist the cart achieves
    offset: tuple[float, float] = (0.0, 0.0)  # [m] added to the published x, y
    ticks: bool = True  # the tracker ticks (False: it is stopped; the cart runs on its last command
    #                     until DEFAULT_CMD_TIMEOUT after it, then stands, as robots.sim does)


@dataclass
class Run:
    """One offline run: ``cmds[k] = (t, v, omega, sent)``, ``held[k]`` the hold info, events."""

    cmds: list = field(default_factory=list)
    held: list = field(default_factory=list)
    events: list = field(default_factory=list)
    state: list = field(default_factory=list)  # x, y, theta, v, omega of the cart at the end
    t_ref: list = field(default_factory=list)  # [s] reference time of each tick
    ref_xy: list = field(default_factory=list)  # [m] reference point (x, y) of each tick
    path: list = field(default_factory=list)  # [m] (t, x, y) of the cart at every step, ticked or not

    def ends(self) -> list[tuple[str, str | None]]:
        return [(e.state.value, e.reason) for e in self.events
                if e.state.value in ("succeeded", "failed", "canceled", "preempted")]


def ref_msg(robot: str, goal_id: str, mode: str, goal, t0: float = T0, **kw) -> Reference:
    return Reference(goal_id=goal_id, robot=robot, mode=mode, t0=t0, goal=tuple(goal), **kw)


def run(core: TrackerCore, robot: str, start, seconds: float, script: Callable[[float], Step] | None = None,
        at: dict[float, Callable[[], None]] | None = None) -> Run:
    """Run ``robot`` from ``start`` (x, y, theta) for ``seconds``; ``script(t - T0)`` shapes the world,
    ``at[t - T0]`` is called before the first tick at or after that time (e.g. to submit a goal)."""
    dt = 1.0 / core.p.rate
    out = Run()
    s = [*start, 0.0, 0.0]
    pending = sorted((at or {}).items())
    last_cmd = (T0, 0.0, 0.0)  # (t, v, omega) of the last command sent
    for k in range(int(round(seconds / dt))):
        now = T0 + k * dt
        while pending and pending[0][0] <= now - T0 + 1e-9:
            pending.pop(0)[1]()
        st = script(now - T0) if script else Step()
        out.path.append((now, s[0], s[1]))
        if not st.ticks:  # the tracker is stopped: no tick, the cart obeys its last command till it expires
            va, wa = last_cmd[1:] if now - last_cmd[0] < DEFAULT_CMD_TIMEOUT else (0.0, 0.0)
            s[0], s[1], s[2] = (float(a) for a in kin.integrate_exact(s[0], s[1], s[2], va, wa, dt))
            s[3], s[4] = va, wa
            continue
        if st.publish:
            core.set_pose(robot, now, s[0] + st.offset[0], s[1] + st.offset[1], s[2], s[3], s[4])
        send, ev = core.tick(now)
        out.events += ev
        i = core.index[robot]
        sent = i in send.tolist()
        v, w = (float(core.slots.cmd_v[i]), float(core.slots.cmd_w[i])) if sent else (0.0, 0.0)
        out.cmds.append((now, v, w, sent))
        if sent:
            last_cmd = (now, v, w)
        out.held.append(core.hold_info(i, now))
        out.t_ref.append(now - float(core.slots.ref_t0[i]))
        out.ref_xy.append((float(core.slots.ref_x[i]), float(core.slots.ref_y[i])))
        if st.moves:
            va, wa = v * st.speed, w * st.speed
            s[0], s[1], s[2] = (float(a) for a in kin.integrate_exact(s[0], s[1], s[2], va, wa, dt))
            s[3], s[4] = va, wa
        else:
            s[3], s[4] = 0.0, 0.0
    out.state = s
    return out


def rate_violations(cmds, dt: float, a_max: float, alpha_max: float, eps: float = 1e-9):
    """Consecutive command pairs (of the ticks that sent one) with |dv|/dt > a_max (1 + eps) or
    |domega|/dt > alpha_max (1 + eps): list of (t, dv/dt [m/s^2], domega/dt [rad/s^2])."""
    bad = []
    sent = [c for c in cmds if c[3]]
    for (t0, v0, w0, _), (t1, v1, w1, _) in zip(sent, sent[1:], strict=False):
        if abs(t1 - t0 - dt) > 1e-9:  # a gap in the commands: no pair
            continue
        av, aw = abs(v1 - v0) / dt, abs(w1 - w0) / dt
        if av > a_max * (1 + eps) + 1e-12 or aw > alpha_max * (1 + eps) + 1e-12:
            bad.append((t1, av, aw))
    return bad


def max_rates(cmds, dt: float) -> tuple[float, float]:
    """Largest |dv|/dt [m/s^2] and |domega|/dt [rad/s^2] over consecutive sent commands."""
    sent = [c for c in cmds if c[3]]
    av = aw = 0.0
    for (t0, v0, w0, _), (t1, v1, w1, _) in zip(sent, sent[1:], strict=False):
        if abs(t1 - t0 - dt) <= 1e-9:
            av, aw = max(av, abs(v1 - v0) / dt), max(aw, abs(w1 - w0) / dt)
    return av, aw
