"""Reeds-Shepp words, derived in numpy and checked against OMPL's ``ReedsSheppStateSpace``.

OMPL 2's Python bindings give the length of the shortest Reeds-Shepp path (``distance``) and
points along it (``interpolate``) but not its word.  :func:`rs_candidates` evaluates the
Reeds-Shepp formulas (8.1-8.11 of Reeds & Shepp 1990, with time-flip, reflection and
backwards symmetries: 48 words) in normalised coordinates (rho = 1);
:func:`shortest_segments` keeps the words whose length equals OMPL's distance and whose
end pose is the goal, and returns the one that reproduces OMPL's own interpolated path.
"""

from __future__ import annotations

import math

import numpy as np

from control.kinematics import arc_step, wrap_angle
from planner.errors import InvalidInput
from planner.geometry import Segment, end_poses, merge_segments

PI = math.pi
HALF_PI = 0.5 * math.pi
#: Sign tolerance of the formulas (as in the Reeds-Shepp literature).
RS_ZERO = 10.0 * np.finfo(float).eps
#: Relative tolerance between a candidate's length and OMPL's distance().
LENGTH_RTOL = 1e-9
#: Tolerance on the re-integrated end pose [m, rad].
POSE_TOL = 1e-6
#: Tolerance when comparing to OMPL's interpolate() [m, rad].
INTERP_TOL = 1e-6

Word = tuple[tuple[str, float], ...]  # ((letter in "LSR", signed normalised length), ...)


def _mod2pi(x: float) -> float:
    v = math.fmod(x, 2.0 * PI)
    if v < -PI:
        v += 2.0 * PI
    elif v > PI:
        v -= 2.0 * PI
    return v


def _polar(x: float, y: float) -> tuple[float, float]:
    return math.hypot(x, y), math.atan2(y, x)


def _tau_omega(u: float, v: float, xi: float, eta: float, phi: float) -> tuple[float, float]:
    delta = _mod2pi(u - v)
    a = math.sin(u) - math.sin(delta)
    b = math.cos(u) - math.cos(delta) - 1.0
    t1 = math.atan2(eta * a - xi * b, xi * a + eta * b)
    t2 = 2.0 * (math.cos(delta) - math.cos(v) - math.cos(u)) + 3.0
    tau = _mod2pi(t1 + PI) if t2 < 0 else _mod2pi(t1)
    return tau, _mod2pi(tau - u + v - phi)


# --- base formulas: each returns the signed lengths of its word, or None -------------------------


def _lsl(x, y, phi):  # 8.1  L+ S+ L+
    u, t = _polar(x - math.sin(phi), y - 1.0 + math.cos(phi))
    if t >= -RS_ZERO:
        v = _mod2pi(phi - t)
        if v >= -RS_ZERO:
            return ("L", t), ("S", u), ("L", v)
    return None


def _lsr(x, y, phi):  # 8.2  L+ S+ R+
    r1, t1 = _polar(x + math.sin(phi), y - 1.0 - math.cos(phi))
    r1 = r1 * r1
    if r1 >= 4.0:
        u = math.sqrt(r1 - 4.0)
        t = _mod2pi(t1 + math.atan2(2.0, u))
        v = _mod2pi(t - phi)
        if t >= -RS_ZERO and v >= -RS_ZERO:
            return ("L", t), ("S", u), ("R", v)
    return None


def _lrl(x, y, phi):  # 8.3/8.4  L+ R- L
    xi, eta = x - math.sin(phi), y - 1.0 + math.cos(phi)
    r, theta = _polar(xi, eta)
    if r <= 4.0:
        u = -2.0 * math.asin(0.25 * r)
        t = _mod2pi(theta + 0.5 * u + PI)
        v = _mod2pi(phi - t + u)
        if t >= -RS_ZERO and u <= RS_ZERO:
            return ("L", t), ("R", u), ("L", v)
    return None


def _lrlr_a(x, y, phi):  # 8.7  L+ R+ L- R-
    xi, eta = x + math.sin(phi), y - 1.0 - math.cos(phi)
    rho = 0.25 * (2.0 + math.hypot(xi, eta))
    if rho <= 1.0:
        u = math.acos(rho)
        t, v = _tau_omega(u, -u, xi, eta, phi)
        if t >= -RS_ZERO and v <= RS_ZERO:
            return ("L", t), ("R", u), ("L", -u), ("R", v)
    return None


def _lrlr_b(x, y, phi):  # 8.8  L+ R- L- R+
    xi, eta = x + math.sin(phi), y - 1.0 - math.cos(phi)
    rho = (20.0 - xi * xi - eta * eta) / 16.0
    if 0.0 <= rho <= 1.0:
        u = -math.acos(rho)
        if u >= -HALF_PI:
            t, v = _tau_omega(u, u, xi, eta, phi)
            if t >= -RS_ZERO and v >= -RS_ZERO:
                return ("L", t), ("R", u), ("L", u), ("R", v)
    return None


def _lrsl(x, y, phi):  # 8.9  L+ R-(pi/2) S- L-
    xi, eta = x - math.sin(phi), y - 1.0 + math.cos(phi)
    rho, theta = _polar(xi, eta)
    if rho >= 2.0:
        r = math.sqrt(rho * rho - 4.0)
        u = 2.0 - r
        t = _mod2pi(theta + math.atan2(r, -2.0))
        v = _mod2pi(phi - HALF_PI - t)
        if t >= -RS_ZERO and u <= RS_ZERO and v <= RS_ZERO:
            return ("L", t), ("R", -HALF_PI), ("S", u), ("L", v)
    return None


def _lrsr(x, y, phi):  # 8.10  L+ R-(pi/2) S- R-
    xi, eta = x + math.sin(phi), y - 1.0 - math.cos(phi)
    rho, theta = _polar(-eta, xi)
    if rho >= 2.0:
        t = theta
        u = 2.0 - rho
        v = _mod2pi(t + HALF_PI - phi)
        if t >= -RS_ZERO and u <= RS_ZERO and v <= RS_ZERO:
            return ("L", t), ("R", -HALF_PI), ("S", u), ("R", v)
    return None


def _lrslr(x, y, phi):  # 8.11  L+ R-(pi/2) S- L-(pi/2) R+
    xi, eta = x + math.sin(phi), y - 1.0 - math.cos(phi)
    rho, _ = _polar(xi, eta)
    if rho >= 2.0:
        u = 4.0 - math.sqrt(rho * rho - 4.0)
        if u <= RS_ZERO:
            t = _mod2pi(math.atan2((4.0 - u) * xi - 2.0 * eta, -2.0 * xi + (u - 4.0) * eta))
            v = _mod2pi(t - phi)
            if t >= -RS_ZERO and v >= -RS_ZERO:
                return ("L", t), ("R", -HALF_PI), ("S", u), ("L", -HALF_PI), ("R", v)
    return None


_SWAP = {"L": "R", "R": "L", "S": "S"}
# (formula, also try the "backwards" symmetry)
_FAMILIES = (
    (_lsl, False),
    (_lsr, False),
    (_lrl, True),
    (_lrlr_a, False),
    (_lrlr_b, False),
    (_lrsl, True),
    (_lrsr, True),
    (_lrslr, False),
)


def rs_candidates(x: float, y: float, phi: float) -> list[Word]:
    """All admissible Reeds-Shepp words from (0, 0, 0) to (x, y, phi), rho = 1.

    Applies to each base formula the time-flip (-x, y, -phi: negate lengths), the
    reflection (x, -y, -phi: swap L and R), both, and for the asymmetric families the
    backwards symmetry (reverse the word).  Returned in a fixed order.
    """
    out: list[Word] = []
    c, s = math.cos(phi), math.sin(phi)
    xb, yb = x * c + y * s, x * s - y * c
    for formula, backwards in _FAMILIES:
        variants = [(x, y, False)]
        if backwards:
            variants.append((xb, yb, True))
        for x0, y0, rev in variants:
            for flip, refl in ((False, False), (True, False), (False, True), (True, True)):
                xx = -x0 if flip else x0
                yy = -y0 if refl else y0
                pp = -phi if flip != refl else phi
                word = formula(xx, yy, pp)
                if word is None:
                    continue
                if flip:
                    word = tuple((k, -v) for k, v in word)
                if refl:
                    word = tuple((_SWAP[k], v) for k, v in word)
                if rev:
                    word = tuple(reversed(word))
                out.append(word)
    return out


def word_length(word: Word) -> float:
    """Normalised length of a word."""
    return sum(abs(v) for _, v in word)


def word_to_segments(word: Word, rho: float) -> list[Segment]:
    """Segments (in metres) of a normalised word, zero-length pieces dropped, equal neighbours merged."""
    kappa = {"L": 1.0 / rho, "R": -1.0 / rho, "S": 0.0}
    segs = [Segment(kappa[k], 1 if v >= 0 else -1, abs(v) * rho) for k, v in word]
    return merge_segments(segs)


class ReedsShepp:
    """OMPL's Reeds-Shepp state space for one turning radius, with word recovery.

    Parameters
    ----------
    rho : float
        Minimum turning radius [m], > 0.
    """

    def __init__(self, rho: float) -> None:
        from ompl import base as ob

        if not (isinstance(rho, int | float) and math.isfinite(rho) and rho > 0):
            raise InvalidInput(f"turning radius must be finite and > 0, got {rho!r}", field="turning_radius")
        self.rho = float(rho)
        self.space = ob.ReedsSheppStateSpace(self.rho)
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(-1e9)
        bounds.setHigh(1e9)
        self.space.setBounds(bounds)
        self._a = self.space.allocState()
        self._b = self.space.allocState()
        self._m = self.space.allocState()

    def _set(self, st, pose) -> None:
        st.setXY(float(pose[0]), float(pose[1]))
        st.setYaw(float(pose[2]))

    def distance(self, p, q) -> float:
        """OMPL's Reeds-Shepp distance between two poses [m]."""
        self._set(self._a, p)
        self._set(self._b, q)
        return float(self.space.distance(self._a, self._b))

    def interpolate(self, p, q, fractions) -> np.ndarray:
        """OMPL's interpolated poses at the given fractions of the path, shape (n, 3)."""
        self._set(self._a, p)
        self._set(self._b, q)
        out = np.empty((len(fractions), 3))
        for i, f in enumerate(fractions):
            self.space.interpolate(self._a, self._b, float(f), self._m)
            out[i] = (self._m.getX(), self._m.getY(), self._m.getYaw())
        return out

    def segments(self, p, q, check_interpolation: bool = True) -> list[Segment]:
        """The segments of OMPL's shortest Reeds-Shepp path from pose ``p`` to pose ``q``.

        Raises
        ------
        RuntimeError
            If no derived word matches OMPL's path (never observed; signals a bug).
        """
        p = tuple(float(v) for v in p)
        q = tuple(float(v) for v in q)
        dist = self.distance(p, q)
        if dist <= 1e-12:
            return []
        dx, dy = q[0] - p[0], q[1] - p[1]
        c, s = math.cos(p[2]), math.sin(p[2])
        x, y = (c * dx + s * dy) / self.rho, (-s * dx + c * dy) / self.rho
        phi = q[2] - p[2]
        best: list[tuple[float, list[Segment]]] = []
        for word in rs_candidates(x, y, phi):
            length = word_length(word) * self.rho
            if abs(length - dist) > LENGTH_RTOL * max(dist, 1.0):
                continue
            segs = word_to_segments(word, self.rho)
            end = end_poses(p, segs)[-1]
            if (
                math.hypot(end[0] - q[0], end[1] - q[1]) > POSE_TOL
                or abs(wrap_angle(end[2] - q[2])) > POSE_TOL
            ):
                continue
            best.append((length, segs))
        if not best:
            raise RuntimeError(f"no Reeds-Shepp word matches OMPL's path from {p} to {q}")
        if not check_interpolation or len(best) == 1:
            return best[0][1]
        fractions = np.linspace(0.0, 1.0, 9)[1:-1]
        ref = self.interpolate(p, q, fractions)
        for _, segs in best:
            mine = poses_at_fractions(p, segs, fractions)
            err_xy = np.hypot(mine[:, 0] - ref[:, 0], mine[:, 1] - ref[:, 1])
            err_th = np.abs(wrap_angle(mine[:, 2] - ref[:, 2]))
            if err_xy.max() <= INTERP_TOL and err_th.max() <= INTERP_TOL:
                return segs
        raise RuntimeError(f"no Reeds-Shepp word reproduces OMPL's interpolation from {p} to {q}")


def poses_at_fractions(start, segments: list[Segment], fractions) -> np.ndarray:
    """Poses at fractions of the total length of a segment list, shape (n, 3) (heading unwrapped)."""
    fractions = np.asarray(fractions, dtype=float)
    lengths = np.array([s.length for s in segments])
    total = lengths.sum()
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    poses = end_poses(start, segments)
    target = fractions * total
    idx = np.clip(np.searchsorted(cum, target, side="right") - 1, 0, len(segments) - 1)
    kap = np.array([s.kappa for s in segments])[idx]
    dirs = np.array([s.direction for s in segments])[idx]
    sigma = dirs * (target - cum[idx])
    x, y, th = arc_step(poses[idx, 0], poses[idx, 1], poses[idx, 2], sigma, kap * sigma)
    return np.column_stack([x, y, th])
