"""Path cost with a reversing penalty, and the cheapest exact word between two poses.

The cost of a path of constant-curvature segments is its forward length, plus ``reverse_penalty`` times
its reverse length, plus ``cusp_penalty`` per change of direction (Nav2 Smac's ``reverse_penalty`` is
2.0 by default).  :class:`Reversing` says whether reversing is ``allowed`` (every metre costs one:
the classic shortest Reeds-Shepp path), ``penalised`` (every path priced as above, so a short reverse may
beat a forward loop), ``forbidden`` (Dubins-like, a cart that must not reverse) or ``forward_first`` (the
explicit choice: forward only where a forward path is found, else penalised; :mod:`planner.paths.costaware`)
or ``quickest`` (the default: the best forward path and the cheapest penalised one are both timed, and the
one of least :func:`time_cost` is kept, so a goal behind the cart is reached by reversing when a forward
loop takes longer than the reverse with its penalties).

:func:`cheapest_words` lists the exact connections between two poses in increasing cost: the 48
Reeds-Shepp words of :mod:`planner.paths.rs` (unless reversing is forbidden) and the 6 Dubins words (forward
only, which the Reeds-Shepp set lacks whenever a forward turn exceeds pi), each re-integrated and kept
only when it ends at the goal.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace
from enum import StrEnum

from planner.errors import InvalidInput
from planner.geometry import MIN_SEGMENT_LENGTH, Segment
from planner.paths.rs import rs_candidates, word_to_segments

TWO_PI = 2.0 * math.pi
#: Tolerance of a re-integrated word's end pose [m, rad].
WORD_POSE_TOL = 1e-6
#: Default cost factor of a reverse metre (Nav2 Smac's reverse_penalty).
DEFAULT_REVERSE_PENALTY = 2.0
#: Default cost of a change of direction [m of forward travel].
DEFAULT_CUSP_PENALTY = 1.0
#: Largest accepted penalty (factor, or metres per cusp).
MAX_PENALTY = 1e3


class Reversing(StrEnum):
    """Whether the reference cart may drive backwards."""

    ALLOWED = "allowed"  # reversing costs as much as driving forward, cusps are free
    PENALISED = "penalised"  # reverse metres cost reverse_penalty each, every cusp cusp_penalty
    FORBIDDEN = "forbidden"  # forward only
    FORWARD_FIRST = "forward_first"  # forward only where a forward path is found, else penalised
    QUICKEST = "quickest"  # the least time cost (time_cost) of the best forward and best penalised paths


#: The default reversing mode: the plan of least time cost among the best forward and penalised ones.
DEFAULT_REVERSING = Reversing.QUICKEST
#: The modes whose searches price reverse metres and cusps with the penalties.
PENALISED_MODES = (Reversing.PENALISED, Reversing.FORWARD_FIRST, Reversing.QUICKEST)


@dataclass(frozen=True)
class CostModel:
    """How a path is priced.

    Attributes
    ----------
    reversing : Reversing
    reverse_penalty : float
        [-] cost of one reverse metre (>= 1), used when ``reversing`` is penalised, forward_first or
        quickest.
    cusp_penalty : float
        [m] cost of one change of direction (>= 0), used when ``reversing`` is penalised, forward_first or
        quickest.
    """

    reversing: Reversing = DEFAULT_REVERSING
    reverse_penalty: float = DEFAULT_REVERSE_PENALTY  # [-]
    cusp_penalty: float = DEFAULT_CUSP_PENALTY  # [m]

    @classmethod
    def build(cls, reversing=None, reverse_penalty=None, cusp_penalty=None) -> CostModel:
        """Validated cost model; ``None`` takes the default.

        Raises
        ------
        InvalidInput
            An unknown reversing mode (field ``reversing``), a reverse penalty not finite or < 1
            (``reverse_penalty``), a cusp penalty not finite or < 0 (``cusp_penalty``).
        """
        mode = DEFAULT_REVERSING if reversing is None else reversing
        try:
            mode = Reversing(mode)
        except ValueError:
            raise InvalidInput(
                f"reversing must be one of {', '.join(m.value for m in Reversing)}, got {reversing!r}",
                field="reversing",
            ) from None
        rp = _penalty(reverse_penalty, DEFAULT_REVERSE_PENALTY, 1.0, "reverse_penalty")
        cp = _penalty(cusp_penalty, DEFAULT_CUSP_PENALTY, 0.0, "cusp_penalty")
        return cls(mode, rp, cp)

    def with_reversing(self, reversing: Reversing) -> CostModel:
        """The same penalties with another reversing mode."""
        return replace(self, reversing=Reversing(reversing))

    @property
    def reverse_factor(self) -> float:
        """[-] effective cost of a reverse metre (inf when forbidden)."""
        if self.reversing is Reversing.FORBIDDEN:
            return math.inf
        return 1.0 if self.reversing is Reversing.ALLOWED else self.reverse_penalty

    @property
    def cusp_cost(self) -> float:
        """[m] effective cost of a cusp (inf when forbidden)."""
        if self.reversing is Reversing.FORBIDDEN:
            return math.inf
        return 0.0 if self.reversing is Reversing.ALLOWED else self.cusp_penalty

    def cost(self, segments: list[Segment]) -> float:
        """Cost of a segment list [m-equivalent] (inf when it reverses and reversing is forbidden)."""
        fwd = sum(s.length for s in segments if s.direction > 0)
        rev = sum(s.length for s in segments if s.direction < 0)
        cusps = count_cusps(segments)
        if rev > 0.0 and self.reversing is Reversing.FORBIDDEN:
            return math.inf
        return (
            fwd
            + (self.reverse_factor * rev if rev > 0.0 else 0.0)
            + (self.cusp_cost * cusps if cusps else 0.0)
        )

    def time_cost(self, duration: float, segments: list[Segment], v_max: float) -> float:
        """[s] the time cost of a timed path: its duration [s], plus ``(reverse_penalty - 1)`` times the
        time of its reverse metres at ``v_max`` [m/s], plus ``cusp_penalty / v_max`` [s] per cusp.

        The penalties keep their units (a reverse metre costs ``reverse_penalty`` forward metres, a cusp
        ``cusp_penalty`` metres) and are turned into seconds at the top speed, so that
        ``reverse_penalty = 1`` and ``cusp_penalty = 0`` price a path by its duration alone.
        """
        rev = reverse_length(segments)
        cusps = count_cusps(segments)
        if rev > 0.0 and self.reversing is Reversing.FORBIDDEN:
            return math.inf
        extra = (self.reverse_factor - 1.0) * rev if rev > 0.0 else 0.0
        extra += self.cusp_cost * cusps if cusps else 0.0
        return float(duration) + extra / v_max

    def to_dict(self) -> dict:
        return {
            "reversing": self.reversing.value,
            "reverse_penalty": self.reverse_penalty,
            "cusp_penalty": self.cusp_penalty,
        }


def _penalty(value, default: float, low: float, name: str) -> float:
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise InvalidInput(f"{name} must be a finite number, got {value!r}", field=name)
    if not low <= value <= MAX_PENALTY:
        raise InvalidInput(f"{name} must be in [{low:g}, {MAX_PENALTY:g}], got {value!r}", field=name)
    return float(value)


def count_cusps(segments: list[Segment]) -> int:
    """Number of changes of direction."""
    return sum(1 for a, b in zip(segments[:-1], segments[1:], strict=True) if a.direction != b.direction)


def reverse_length(segments: list[Segment]) -> float:
    """[m] length travelled backwards."""
    return float(sum(s.length for s in segments if s.direction < 0))


def _wrap(a: float) -> float:
    """A scalar angle [rad] wrapped to (-pi, pi] (math only: a scalar through numpy costs ~10 us here)."""
    r = math.remainder(a, TWO_PI)
    return math.pi if r <= -math.pi else r


def _pos(a: float) -> float:
    """a modulo 2 pi in [0, 2 pi)."""
    r = math.fmod(a, TWO_PI)
    return r + TWO_PI if r < 0.0 else r


def dubins_words(x: float, y: float, phi: float) -> list[tuple[tuple[str, float], ...]]:
    """The admissible forward Dubins words from (0, 0, 0) to (x, y, phi), rho = 1, normalised lengths.

    Circle centres: left of a pose (x, y, th) at (x - sin th, y + cos th), right at (x + sin th, y - cos th).
    """
    out = []
    cl0, cr0 = (0.0, 1.0), (0.0, -1.0)
    s, c = math.sin(phi), math.cos(phi)
    cl1, cr1 = (x - s, y + c), (x + s, y - c)
    # LSL / RSR: outer tangents, the straight is parallel to the centre line
    dx, dy = cl1[0] - cl0[0], cl1[1] - cl0[1]
    psi = math.atan2(dy, dx)
    out.append((("L", _pos(psi)), ("S", math.hypot(dx, dy)), ("L", _pos(phi - psi))))
    dx, dy = cr1[0] - cr0[0], cr1[1] - cr0[1]
    psi = math.atan2(dy, dx)
    out.append((("R", _pos(-psi)), ("S", math.hypot(dx, dy)), ("R", _pos(psi - phi))))
    # LSR: centre line (l, -2) in the frame of the straight's heading psi
    dx, dy = cr1[0] - cl0[0], cr1[1] - cl0[1]
    d2 = dx * dx + dy * dy
    if d2 >= 4.0:
        ell = math.sqrt(d2 - 4.0)
        psi = math.atan2(dy, dx) + math.atan2(2.0, ell)
        out.append((("L", _pos(psi)), ("S", ell), ("R", _pos(psi - phi))))
    # RSL: centre line (l, +2)
    dx, dy = cl1[0] - cr0[0], cl1[1] - cr0[1]
    d2 = dx * dx + dy * dy
    if d2 >= 4.0:
        ell = math.sqrt(d2 - 4.0)
        psi = math.atan2(dy, dx) - math.atan2(2.0, ell)
        out.append((("R", _pos(-psi)), ("S", ell), ("L", _pos(phi - psi))))
    # LRL / RLR: a middle circle tangent to both end circles
    for first, c0, c1, sign in (("L", cl0, cl1, 1.0), ("R", cr0, cr1, -1.0)):
        dx, dy = c1[0] - c0[0], c1[1] - c0[1]
        d = math.hypot(dx, dy)
        if d > 4.0 or d < 1e-12:
            continue
        mid = "R" if first == "L" else "L"
        h = math.sqrt(max(0.0, 4.0 - 0.25 * d * d))
        ux, uy = dx / d, dy / d
        for side in (1.0, -1.0):
            cm = (c0[0] + 0.5 * dx - side * h * uy, c0[1] + 0.5 * dy + side * h * ux)
            # headings at the tangent points: a left circle moves at angle(p - c) + pi/2, a right one - pi/2
            a1 = math.atan2(cm[1] - c0[1], cm[0] - c0[0]) + sign * 0.5 * math.pi
            a2 = math.atan2(c1[1] - cm[1], c1[0] - cm[0]) - sign * 0.5 * math.pi
            t = _pos(sign * (a1 - 0.0))
            u = _pos(-sign * (a2 - a1))
            v = _pos(sign * (phi - a2))
            out.append(((first, t), (mid, u), (first, v)))
    return out


def _words(p, q, rho: float, forward_only: bool) -> list[tuple[tuple[str, float], ...]]:
    dx, dy = q[0] - p[0], q[1] - p[1]
    c, s = math.cos(p[2]), math.sin(p[2])
    x, y = (c * dx + s * dy) / rho, (-s * dx + c * dy) / rho
    phi = _wrap(q[2] - p[2])
    words = dubins_words(x, y, phi)
    if not forward_only:
        words = rs_candidates(x, y, phi) + words
    return words


def cheapest_words(
    p, q, rho: float, model: CostModel, limit: int | None = None
) -> list[tuple[float, list[Segment]]]:
    """Exact connections from pose ``p`` to pose ``q`` as ``(cost, segments)``, cheapest first.

    Parameters
    ----------
    p, q : (x [m], y [m], theta [rad])
    rho : float
        [m] turning radius.
    model : CostModel
    limit : int, optional
        Keep at most this many (after removing duplicates).

    Returns
    -------
    list of (float, list of Segment)
        Words that re-integrate to ``q`` (1e-6 m, rad), forward-only when reversing is forbidden.
    """
    p = tuple(float(v) for v in p)
    q = tuple(float(v) for v in q)
    if math.hypot(q[0] - p[0], q[1] - p[1]) < 1e-12 and abs(_wrap(q[2] - p[2])) < 1e-12:
        return [(0.0, [])]
    forward_only = model.reversing is Reversing.FORBIDDEN
    rev_factor, cusp_cost = model.reverse_factor, model.cusp_cost
    scored: list[tuple[float, tuple]] = []
    for word in _words(p, q, rho, forward_only):
        # priced from the word itself (as model.cost prices its merged segments); segments built later
        fwd = rev = 0.0
        cusps = 0
        last = 0
        for _, v in word:
            if abs(v) * rho < MIN_SEGMENT_LENGTH:
                continue
            d = 1 if v >= 0 else -1
            if d > 0:
                fwd += v
            else:
                rev -= v
            cusps += last != 0 and d != last
            last = d
        if last == 0 or (rev > 0.0 and forward_only):
            continue
        cost = (
            rho * fwd + (rev_factor * rho * rev if rev > 0.0 else 0.0) + (cusp_cost * cusps if cusps else 0.0)
        )
        scored.append((cost, word))
    scored.sort(key=lambda cw: cw[0])
    out = []
    seen: set = set()
    for cost, word in scored:
        segs = word_to_segments(word, rho)
        key = tuple((round(sg.kappa * rho), sg.direction, round(sg.length, 9)) for sg in segs)
        if key in seen:
            continue
        seen.add(key)
        end = _end_pose(p, segs)
        if (
            math.hypot(end[0] - q[0], end[1] - q[1]) > WORD_POSE_TOL
            or abs(_wrap(end[2] - q[2])) > WORD_POSE_TOL
        ):
            continue
        out.append((cost, segs))
        if limit is not None and len(out) >= limit:
            break
    return out


def _end_pose(p, segs: list[Segment]) -> tuple[float, float, float]:
    """End pose of a few segments (scalar chord form of :func:`control.kinematics.arc_step`)."""
    x, y, th = p
    for s in segs:
        sigma = s.direction * s.length
        phi = s.kappa * sigma
        half = 0.5 * phi
        chord = sigma * (math.sin(half) / half if abs(half) > 1e-8 else 1.0 - half * half / 6.0)
        x += chord * math.cos(th + half)
        y += chord * math.sin(th + half)
        th += phi
    return x, y, th


def path_summary(segments: list[Segment], model: CostModel | None = None) -> dict:
    """``{"length", "reverse_length", "cusps", "cost"}`` of a path [m, m, -, m-equivalent]."""
    model = model or CostModel()
    return {
        "length": float(sum(s.length for s in segments)),
        "reverse_length": reverse_length(segments),
        "cusps": count_cusps(segments),
        "cost": model.cost(segments),
    }


__all__ = [
    "DEFAULT_REVERSING",
    "PENALISED_MODES",
    "CostModel",
    "Reversing",
    "cheapest_words",
    "count_cusps",
    "dubins_words",
    "path_summary",
    "reverse_length",
]
