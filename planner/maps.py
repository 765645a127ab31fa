"""Maps: bounds, obstacles (polygons, circles) or a ROS ``map_server`` occupancy grid, a cart
footprint with a safety margin, and a precomputed clearance field for fast validity checks.

The clearance field is the Euclidean distance transform of the occupied cells
(``scipy.ndimage.distance_transform_edt``), minus sqrt(2)*resolution, so it is a lower bound of
the true distance to the obstacles at any point (cells touched by an obstacle are occupied,
everything outside the bounds is occupied).  A state is valid when every covering circle of
the footprint has clearance >= its radius + margin: one gather per circle, no Python loop over
obstacles.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage

from control.kinematics import arc_step
from planner.errors import InvalidInput

#: Default grid resolution of the clearance field for vector maps [m].
DEFAULT_RESOLUTION = 0.02
#: Default footprint radius [m] and safety margin [m].
DEFAULT_RADIUS = 0.25
DEFAULT_MARGIN = 0.05
#: Swept checks: an uncertified interval is split in this many parts, at most MAX_REFINE per level.
REFINE_SPLIT = 8
MAX_REFINE = 64
#: Largest clearance grid accepted (cells).
MAX_CELLS = 25_000_000


def _num(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InvalidInput(f"{name} must be a finite number, got {value!r}", field=name)
    return float(value)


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


@dataclass
class Map:
    """A planning map.

    Parameters
    ----------
    bounds : (xmin, ymin, xmax, ymax) [m]
    occupied : (ny, nx) bool array, row i at y = ymin + (i + 0.5) * resolution
    resolution : float [m] cell size
    footprint : Footprint
    polygons, circles : the vector obstacles (for plots), polygons as (k, 2) arrays, circles (x, y, r)
    """

    bounds: tuple[float, float, float, float]
    occupied: np.ndarray
    resolution: float
    footprint: Footprint = field(default_factory=Footprint)
    polygons: list[np.ndarray] = field(default_factory=list)
    circles: list[tuple[float, float, float]] = field(default_factory=list)
    source: str = "vector"

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied, dtype=bool)
        # Pad with one occupied ring so leaving the bounds counts as a collision.
        padded = np.pad(occ, 1, constant_values=True)
        edt = ndimage.distance_transform_edt(~padded) * self.resolution
        self.clearance = edt - math.sqrt(2.0) * self.resolution  # [m] lower bound, shape (ny+2, nx+2)
        # [m] lower-left corner of the padded clearance grid
        self.grid_origin = (self.bounds[0] - self.resolution, self.bounds[1] - self.resolution)
        self._offsets, self._radius = self.footprint.circles()

    # ------------------------------------------------------------------ queries
    def clearance_at(self, x, y) -> np.ndarray:
        """Lower bound of the distance from points to the nearest obstacle [m] (negative inside)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        ny, nx = self.clearance.shape
        ix = np.floor((x - self.grid_origin[0]) / self.resolution).astype(np.int64)
        iy = np.floor((y - self.grid_origin[1]) / self.resolution).astype(np.int64)
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        val = self.clearance[np.clip(iy, 0, ny - 1), np.clip(ix, 0, nx - 1)]
        return np.where(inside, val, -1.0)

    def in_bounds(self, x, y) -> np.ndarray:
        """Whether points lie inside the bounds."""
        xmin, ymin, xmax, ymax = self.bounds
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        return (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)

    def footprint_clearance(self, x, y, theta, extra_margin: float = 0.0) -> np.ndarray:
        """min over the footprint circles of clearance - radius - margin [m]; >= 0 means valid."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        theta = np.atleast_1d(np.asarray(theta, dtype=float))
        cx = x[:, None] + np.cos(theta)[:, None] * self._offsets[None, :]
        cy = y[:, None] + np.sin(theta)[:, None] * self._offsets[None, :]
        c = self.clearance_at(cx, cy).min(axis=1)
        return c - self._radius - self.footprint.margin - extra_margin

    def circle_clearance(self, x, y, theta) -> np.ndarray:
        """Clearance - radius - margin of each footprint circle, shape (n, n_circles) [m]."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        theta = np.atleast_1d(np.asarray(theta, dtype=float))
        cx = x[:, None] + np.cos(theta)[:, None] * self._offsets[None, :]
        cy = y[:, None] + np.sin(theta)[:, None] * self._offsets[None, :]
        return self.clearance_at(cx, cy) - self._radius - self.footprint.margin

    def swept_is_free(self, poses: np.ndarray, sigma: np.ndarray, kappa: np.ndarray, depth: int = 4) -> bool:
        """Whether the footprint swept between consecutive poses is certified collision-free.

        ``poses`` (n, 3) sample a path that has constant curvature ``kappa`` (n-1,) [1/m] and signed
        displacement ``sigma`` (n-1,) [m] on each interval.  The true obstacle distance is
        1-Lipschitz and a circle centre at offset o moves sqrt(1 + o^2 kappa^2) per metre of arc, so
        an interval is certified when the mean of its two end clearances covers half that motion;
        an interval that is not is split in REFINE_SPLIT, down to ``depth`` levels.
        """
        c = self.circle_clearance(poses[:, 0], poses[:, 1], poses[:, 2])  # (n, m)
        if np.any(c < 0.0):
            return False
        if c.shape[0] < 2:
            return True
        rate = np.sqrt(1.0 + (self._offsets[None, :] * kappa[:, None]) ** 2)  # (n-1, m)
        ok = np.all(0.5 * (c[:-1] + c[1:]) >= 0.5 * np.abs(sigma)[:, None] * rate, axis=1)
        bad = np.flatnonzero(~ok)
        if bad.size == 0:
            return True
        if depth <= 0 or bad.size > MAX_REFINE:
            return False
        for k in bad:
            sig = np.linspace(0.0, sigma[k], REFINE_SPLIT + 1)
            x, y, th = arc_step(poses[k, 0], poses[k, 1], poses[k, 2], sig, kappa[k] * sig)
            sub = np.column_stack([x, y, th])
            if not self.swept_is_free(sub, np.diff(sig), np.full(REFINE_SPLIT, kappa[k]), depth - 1):
                return False
        return True

    def is_valid(self, x, y, theta, extra_margin: float = 0.0) -> np.ndarray:
        """Whether the footprint at each pose is collision-free (bool array)."""
        return self.footprint_clearance(x, y, theta, extra_margin) >= 0.0

    @property
    def obstacles(self) -> list[dict]:
        """The vector obstacles in the JSON map format (empty for grid maps)."""
        return [{"polygon": p.tolist()} for p in self.polygons] + [{"circle": list(c)} for c in self.circles]

    def to_dict(self) -> dict:
        """Vector maps only: the JSON map format."""
        return {
            "bounds": list(self.bounds),
            "obstacles": self.obstacles,
            "footprint": self.footprint.to_dict(),
        }


# ---------------------------------------------------------------------- builders
def _grid_centres(bounds, res):
    xmin, ymin, xmax, ymax = bounds
    nx = max(1, math.ceil((xmax - xmin) / res))
    ny = max(1, math.ceil((ymax - ymin) / res))
    if nx * ny > MAX_CELLS:
        raise InvalidInput(f"map too large for resolution {res} m ({nx}x{ny} cells)", field="resolution")
    xs = xmin + (np.arange(nx) + 0.5) * res
    ys = ymin + (np.arange(ny) + 0.5) * res
    return xs, ys


def _segment_distance(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / den, 0.0, 1.0) if den > 0 else 0.0
    return np.hypot(px - (ax + t * dx), py - (ay + t * dy))


def map_from_dict(d: dict, resolution: float = DEFAULT_RESOLUTION, base_dir: Path | None = None) -> Map:
    """Build a vector map from the JSON format.

    ``{"bounds": [xmin, ymin, xmax, ymax], "obstacles": [{"polygon": [[x, y], ...]},
    {"circle": [x, y, r]}], "footprint": {"radius": r}}``; optional ``"resolution"`` [m].
    """
    from matplotlib.path import Path as MplPath

    if not isinstance(d, dict):
        raise InvalidInput("map must be a JSON object", field="map")
    unknown = sorted(set(d) - {"bounds", "obstacles", "footprint", "resolution"})
    if unknown:
        raise InvalidInput(f"unknown map key(s) {', '.join(unknown)}", field=unknown[0])
    b = d.get("bounds")
    if not isinstance(b, list | tuple) or len(b) != 4:
        raise InvalidInput("map.bounds must be [xmin, ymin, xmax, ymax]", field="bounds")
    bounds = tuple(_num(v, "bounds") for v in b)
    if not (bounds[2] > bounds[0] and bounds[3] > bounds[1]):
        raise InvalidInput("map.bounds must have xmax > xmin and ymax > ymin", field="bounds")
    res = _num(d.get("resolution", resolution), "resolution")
    if res <= 0:
        raise InvalidInput("resolution must be > 0", field="resolution")
    footprint = Footprint.from_dict(d.get("footprint"))
    xs, ys = _grid_centres(bounds, res)
    occ = np.zeros((len(ys), len(xs)), dtype=bool)

    def window(lo, hi):
        """Row/column slices of the cells whose centres lie in the box [lo, hi], and their centres."""
        i0 = max(0, int(math.floor((lo[0] - bounds[0]) / res - 0.5)))
        i1 = min(len(xs), int(math.ceil((hi[0] - bounds[0]) / res + 0.5)))
        j0 = max(0, int(math.floor((lo[1] - bounds[1]) / res - 0.5)))
        j1 = min(len(ys), int(math.ceil((hi[1] - bounds[1]) / res + 0.5)))
        gx, gy = np.meshgrid(xs[i0:i1], ys[j0:j1])
        return (slice(j0, j1), slice(i0, i1)), gx.ravel(), gy.ravel()

    touch = res / math.sqrt(2.0)  # a cell is occupied when the obstacle reaches it
    polygons, circles = [], []
    obstacles = d.get("obstacles", [])
    if not isinstance(obstacles, list):
        raise InvalidInput("map.obstacles must be a list", field="obstacles")
    for i, ob in enumerate(obstacles):
        if not isinstance(ob, dict) or len(ob) != 1 or not ({"polygon", "circle"} & set(ob)):
            raise InvalidInput(
                f"obstacles[{i}] must be {{'polygon': [...]}} or {{'circle': [x, y, r]}}",
                field=f"obstacles[{i}]",
            )
        if "polygon" in ob:
            try:
                poly = np.asarray(ob["polygon"], dtype=float)
            except (TypeError, ValueError) as exc:
                raise InvalidInput(
                    f"obstacles[{i}].polygon must be [[x, y], ...]", field=f"obstacles[{i}]"
                ) from exc
            if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3 or not np.all(np.isfinite(poly)):
                raise InvalidInput(
                    f"obstacles[{i}].polygon needs >= 3 finite [x, y] points", field=f"obstacles[{i}]"
                )
            win, px, py = window(poly.min(axis=0) - touch, poly.max(axis=0) + touch)  # cells near it only
            if px.size:
                hit = MplPath(poly).contains_points(np.column_stack([px, py]))
                for k in range(poly.shape[0]):
                    a, bb = poly[k], poly[(k + 1) % poly.shape[0]]
                    hit |= _segment_distance(px, py, a[0], a[1], bb[0], bb[1]) <= touch
                occ[win] |= hit.reshape(occ[win].shape)
            polygons.append(poly)
        else:
            c = ob["circle"]
            if not isinstance(c, list | tuple) or len(c) != 3:
                raise InvalidInput(f"obstacles[{i}].circle must be [x, y, r]", field=f"obstacles[{i}]")
            cx, cy, r = (_num(v, f"obstacles[{i}].circle") for v in c)
            if r <= 0:
                raise InvalidInput(f"obstacles[{i}].circle radius must be > 0", field=f"obstacles[{i}]")
            win, px, py = window((cx - r - touch, cy - r - touch), (cx + r + touch, cy + r + touch))
            if px.size:
                occ[win] |= (np.hypot(px - cx, py - cy) <= r + touch).reshape(occ[win].shape)
            circles.append((cx, cy, r))
    grid = occ
    return Map(
        bounds=bounds,
        occupied=grid,
        resolution=res,
        footprint=footprint,
        polygons=polygons,
        circles=circles,
        source="vector",
    )


def load_ros_map(path: Path, footprint: Footprint | None = None) -> Map:
    """Load a ROS ``map_server`` YAML (image, resolution, origin, occupied/free thresholds, negate).

    Occupied and unknown cells (between the thresholds) are obstacles.  A ``footprint`` key in
    the YAML (same format as the JSON maps) is honoured.
    """
    import yaml
    from PIL import Image

    try:
        meta = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InvalidInput(f"cannot read map YAML {path}: {exc}", field="map") from exc
    if not isinstance(meta, dict):
        raise InvalidInput(f"map YAML {path} must be a mapping", field="map")
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise InvalidInput(f"map YAML {path} lacks '{key}'", field=key)
    res = _num(meta["resolution"], "resolution")
    if res <= 0:
        raise InvalidInput("resolution must be > 0", field="resolution")
    origin = meta["origin"]
    if not isinstance(origin, list) or len(origin) < 2:
        raise InvalidInput("origin must be [x, y, yaw]", field="origin")
    ox, oy = _num(origin[0], "origin"), _num(origin[1], "origin")
    yaw = _num(origin[2], "origin") if len(origin) > 2 else 0.0
    if abs(yaw) > 1e-12:
        raise InvalidInput("rotated map origins (yaw != 0) are not supported", field="origin")
    occ_th = _num(meta.get("occupied_thresh", 0.65), "occupied_thresh")
    free_th = _num(meta.get("free_thresh", 0.196), "free_thresh")
    negate = int(meta.get("negate", 0))
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise InvalidInput(f"unsupported map mode {mode!r}", field="mode")
    img_path = Path(meta["image"])
    if not img_path.is_absolute():
        img_path = path.parent / img_path
    try:
        with Image.open(img_path) as im:
            img = np.asarray(im.convert("L"), dtype=float)
    except OSError as exc:
        raise InvalidInput(f"cannot read map image {img_path}: {exc}", field="image") from exc
    if mode == "raw":
        occupied = img >= 50.0  # raw: values are occupancy percentages, 255 unknown
    else:
        p = img / 255.0 if negate else (255.0 - img) / 255.0
        if not 0.0 <= free_th <= occ_th <= 1.0:
            raise InvalidInput("need 0 <= free_thresh <= occupied_thresh <= 1", field="free_thresh")
        # occupied (p > occupied_thresh) and unknown (free_thresh <= p <= occupied_thresh) both block
        occupied = (p > occ_th) | (p >= free_th)
    grid = occupied[::-1, :]  # image row 0 is the top (max y)
    ny, nx = grid.shape
    bounds = (ox, oy, ox + nx * res, oy + ny * res)
    fp = footprint or Footprint.from_dict(meta.get("footprint"))
    return Map(bounds=bounds, occupied=grid, resolution=res, footprint=fp, source=str(path))


def load_map(path: str | Path, resolution: float = DEFAULT_RESOLUTION) -> Map:
    """Load a map file: JSON (vector format) or ROS ``map_server`` YAML (+ image)."""
    path = Path(path)
    if not path.exists():
        raise InvalidInput(f"map file {path} does not exist", field="map")
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return load_ros_map(path)
    if suffix == ".json":
        try:
            d = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise InvalidInput(f"cannot parse map JSON {path}: {exc}", field="map") from exc
        return map_from_dict(d, resolution=resolution, base_dir=path.parent)
    raise InvalidInput(f"map file {path} must be .json or .yaml", field="map")
