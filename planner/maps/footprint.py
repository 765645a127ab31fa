"""The cart's footprint about the mid-axle point M: a circle or a rectangle, covered by circles.

The planner's validity checks (:class:`planner.maps.map.Map`) test the covering circles
(:meth:`Footprint.circles`) against the clearance field; :meth:`Footprint.check` refuses a footprint
too small for the grid or absurdly large.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.errors import InvalidInput
from planner.maps.limits import num as _num

#: Default footprint radius [m] and safety margin [m].
DEFAULT_RADIUS = 0.25
DEFAULT_MARGIN = 0.05
#: A footprint's width, length or diameter spans at least this many grid cells [-].
MIN_FOOTPRINT_CELLS = 2.0
#: Largest footprint dimension or margin [m].
MAX_FOOTPRINT_SIZE = 50.0
#: Most covering circles of a rectangular footprint (its length / width) [-].
MAX_FOOTPRINT_CIRCLES = 64


@dataclass(frozen=True)
class Footprint:
    """The cart's footprint about the mid-axle point M, covered by circles along its axis.

    Either a circle (``radius``) or a rectangle (``front`` [m] ahead of M, ``rear`` [m]
    behind M, ``width`` [m]).  ``margin`` [m] is added to every clearance check.
    """

    radius: float | None = DEFAULT_RADIUS  # [m]
    front: float | None = None  # [m]
    rear: float | None = None  # [m]
    width: float | None = None  # [m]
    margin: float = DEFAULT_MARGIN  # [m]

    @classmethod
    def from_dict(cls, d: dict | None) -> Footprint:
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise InvalidInput("footprint must be an object", field="footprint")
        allowed = {"radius", "front", "rear", "width", "margin", "length"}
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise InvalidInput(f"unknown footprint key(s) {', '.join(unknown)}", field="footprint")
        margin = _num(d.get("margin", DEFAULT_MARGIN), "footprint.margin")
        if margin < 0:
            raise InvalidInput("footprint.margin must be >= 0", field="footprint.margin")
        if "radius" in d:
            r = _num(d["radius"], "footprint.radius")
            if r <= 0:
                raise InvalidInput("footprint.radius must be > 0", field="footprint.radius")
            return cls(radius=r, margin=margin)
        if "width" in d and ("front" in d or "length" in d):
            if "length" in d:  # centred rectangle
                length = _num(d["length"], "footprint.length")
                front, rear = 0.5 * length, 0.5 * length
            else:
                front = _num(d["front"], "footprint.front")
                rear = _num(d.get("rear", 0.0), "footprint.rear")
            width = _num(d["width"], "footprint.width")
            if width <= 0 or front + rear <= 0 or front < -rear:
                raise InvalidInput(
                    "footprint rectangle needs width > 0 and front + rear > 0", field="footprint"
                )
            return cls(radius=None, front=front, rear=rear, width=width, margin=margin)
        raise InvalidInput(
            "footprint needs 'radius' or 'width' with 'front'/'rear' (or 'length')", field="footprint"
        )

    def check(self, resolution: float) -> None:
        """Refuse a footprint too small for a grid of ``resolution`` [m], or absurdly large.

        Its diameter (a circle), or its width and length (a rectangle), must span at least
        :data:`MIN_FOOTPRINT_CELLS` cells; no dimension nor the margin may exceed
        :data:`MAX_FOOTPRINT_SIZE`; a rectangle is covered by at most :data:`MAX_FOOTPRINT_CIRCLES` circles.
        Raises :class:`InvalidInput` naming the footprint's field.
        """
        smallest = MIN_FOOTPRINT_CELLS * resolution  # [m]
        if self.radius is not None:
            dims = {"footprint.radius": 2.0 * self.radius}
        else:
            dims = {"footprint.width": self.width, "footprint.length": self.front + self.rear}
        for name, size in dims.items():
            if size < smallest:
                raise InvalidInput(
                    f"{name} spans {size / resolution:.3g} cells of {resolution:g} m, at least "
                    f"{MIN_FOOTPRINT_CELLS:g} needed", field=name)
        sizes = {**dims, "footprint.margin": self.margin}
        if self.radius is None:
            sizes.update({"footprint.front": abs(self.front), "footprint.rear": abs(self.rear)})
        for name, size in sizes.items():
            if size > MAX_FOOTPRINT_SIZE:
                raise InvalidInput(f"{name} is {size:g} m, at most {MAX_FOOTPRINT_SIZE:g} m", field=name)
        if self.radius is None and (self.front + self.rear) / self.width > MAX_FOOTPRINT_CIRCLES:
            raise InvalidInput(
                f"footprint is more than {MAX_FOOTPRINT_CIRCLES} times longer than wide",
                field="footprint.width",
            )

    def to_dict(self) -> dict:
        if self.radius is not None:
            return {"radius": self.radius, "margin": self.margin}
        return {"front": self.front, "rear": self.rear, "width": self.width, "margin": self.margin}

    def circles(self) -> tuple[np.ndarray, float]:
        """Covering circles: offsets along the heading (n,) [m] and their common radius [m]."""
        if self.radius is not None:
            return np.zeros(1), float(self.radius)
        length = self.front + self.rear
        half_w = 0.5 * self.width
        n = max(1, math.ceil(length / self.width))
        step = length / n
        centres = -self.rear + step * (np.arange(n) + 0.5)
        return centres, math.hypot(0.5 * step, half_w)

    def outline(self, x: float, y: float, theta: float) -> np.ndarray:
        """Closed outline polygon at a pose, shape (m, 2) [m]."""
        if self.radius is not None:
            a = np.linspace(0.0, 2 * math.pi, 33)
            return np.column_stack([x + self.radius * np.cos(a), y + self.radius * np.sin(a)])
        hw = 0.5 * self.width
        local = np.array(
            [[self.front, hw], [-self.rear, hw], [-self.rear, -hw], [self.front, -hw], [self.front, hw]]
        )
        c, s = math.cos(theta), math.sin(theta)
        return np.column_stack([x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1]])
