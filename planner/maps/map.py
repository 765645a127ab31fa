"""Maps: bounds, obstacles (polygons, circles) or a ROS ``map_server`` occupancy grid, a cart
footprint (:mod:`planner.maps.footprint`) with a safety margin, and a precomputed clearance field for fast
validity checks.

The clearance field is the Euclidean distance transform of the occupied cells
(``scipy.ndimage.distance_transform_edt``), minus sqrt(2)*resolution, so it is a lower bound of
the true distance to the obstacles at any point (cells touched by an obstacle are occupied,
everything outside the bounds is occupied).  A state is valid when every covering circle of
the footprint has clearance >= its radius + margin: one gather per circle, no Python loop over
obstacles.

Building a map is bounded (:mod:`planner.maps.limits`): the grid's cells, the obstacles, their vertices
and outline are capped and checked before any rasterisation (a ROS image's size from its header, before
its pixels are decoded), the build runs within a time budget, and the footprint must be a sensible size
for the grid (:meth:`planner.maps.footprint.Footprint.check`).  Errors name the field and the user's
file name, never a path of the machine.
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
from planner.maps import raster
from planner.maps.footprint import Footprint
from planner.maps.limits import (
    MAX_COORDINATE,
    MapLimits,
    check_cells,
    check_document,
    coordinate,
    grid_shape,
    image_size,
    ros_meta,
)
from planner.maps.limits import resolution as _resolution

#: Default grid resolution of the clearance field for vector maps [m].
DEFAULT_RESOLUTION = 0.02
#: Swept checks: an uncertified interval is split in this many parts, at most MAX_REFINE per level.
REFINE_SPLIT = 8
MAX_REFINE = 64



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
        self.footprint.check(self.resolution)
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
def _obstacles(obstacles) -> tuple[list[np.ndarray], list[tuple[float, float, float]]]:
    """The obstacles of a JSON map, validated: polygons (k, 2) [m] and circles (x, y, r) [m]."""
    if not isinstance(obstacles, list):
        raise InvalidInput("map.obstacles must be a list", field="obstacles")
    polygons = []
    circles = []
    for i, ob in enumerate(obstacles):
        if not isinstance(ob, dict) or len(ob) != 1 or not ({"polygon", "circle"} & set(ob)):
            raise InvalidInput(
                f"obstacles[{i}] must be {{'polygon': [...]}} or {{'circle': [x, y, r]}}",
                field=f"obstacles[{i}]",
            )
        if "polygon" in ob:
            pts = ob["polygon"]
            bad = InvalidInput(f"obstacles[{i}].polygon needs >= 3 finite [x, y] points",
                               field=f"obstacles[{i}]")
            if not isinstance(pts, list) or not all(isinstance(p, list | tuple) and len(p) == 2 for p in pts):
                raise bad
            if not all(isinstance(v, int | float) and not isinstance(v, bool) for p in pts for v in p):
                raise bad
            poly = np.asarray(pts, dtype=float).reshape(-1, 2)
            if poly.shape[0] < 3 or not np.all(np.isfinite(poly)):
                raise bad
            if np.abs(poly).max() > MAX_COORDINATE:
                raise InvalidInput(f"obstacles[{i}].polygon must lie within +-{MAX_COORDINATE:g} m",
                                   field=f"obstacles[{i}]")
            polygons.append(poly)
        else:
            c = ob["circle"]
            if not isinstance(c, list | tuple) or len(c) != 3:
                raise InvalidInput(f"obstacles[{i}].circle must be [x, y, r]", field=f"obstacles[{i}]")
            cx, cy, r = (coordinate(v, f"obstacles[{i}].circle") for v in c)
            if r <= 0:
                raise InvalidInput(f"obstacles[{i}].circle radius must be > 0", field=f"obstacles[{i}]")
            circles.append((cx, cy, r))
    return polygons, circles


def _check_raster_work(shape, bounds, res, polygons, circles, touch, limits: MapLimits) -> None:
    """Refuse obstacles whose outline or bounding windows would cost more than ``limits`` allow."""
    outline = sum(raster.outline_cells(p, res) for p in polygons)
    if outline > limits.max_outline_cells:
        raise InvalidInput(
            f"the polygons' outline spans {outline:.0f} cells, at most {limits.max_outline_cells}",
            field="obstacles",
        )
    x0, y0 = bounds[0], bounds[1]
    cells = sum(raster.window_cells(shape, x0, y0, res, p.min(axis=0) - touch, p.max(axis=0) + touch)
                for p in polygons)
    cells += sum(raster.window_cells(shape, x0, y0, res, (cx - r - touch, cy - r - touch),
                                         (cx + r + touch, cy + r + touch)) for cx, cy, r in circles)
    if cells > limits.max_raster_cells:
        raise InvalidInput(
            f"the obstacles' bounding boxes cover {cells} cells together, at most {limits.max_raster_cells}",
            field="obstacles",
        )


def map_from_dict(d: dict, resolution: float = DEFAULT_RESOLUTION, base_dir: Path | None = None,
                  limits: MapLimits | None = None) -> Map:
    """Build a vector map from the JSON format.

    ``{"bounds": [xmin, ymin, xmax, ymax], "obstacles": [{"polygon": [[x, y], ...]},
    {"circle": [x, y, r]}], "footprint": {"radius": r}}``; optional ``"resolution"`` [m].
    Every size is checked against ``limits`` (default :class:`MapLimits`) before anything is
    rasterised, and the build runs within ``limits.time_budget``.
    """
    limits = limits or MapLimits()
    deadline = raster.Deadline(limits.time_budget)
    if not isinstance(d, dict):
        raise InvalidInput("map must be a JSON object", field="map")
    unknown = sorted(set(d) - {"bounds", "obstacles", "footprint", "resolution"})
    if unknown:
        raise InvalidInput(f"unknown map key(s) {', '.join(unknown)}", field=unknown[0])
    check_document(d, limits)
    b = d.get("bounds")
    if not isinstance(b, list | tuple) or len(b) != 4:
        raise InvalidInput("map.bounds must be [xmin, ymin, xmax, ymax]", field="bounds")
    bounds = tuple(coordinate(v, "bounds") for v in b)
    if not (bounds[2] > bounds[0] and bounds[3] > bounds[1]):
        raise InvalidInput("map.bounds must have xmax > xmin and ymax > ymin", field="bounds")
    res = _resolution(d.get("resolution", resolution))
    footprint = Footprint.from_dict(d.get("footprint"))
    footprint.check(res)
    shape = grid_shape(bounds, res, limits)
    polygons, circles = _obstacles(d.get("obstacles", []))
    touch = res / math.sqrt(2.0)  # a cell is occupied when the obstacle reaches it
    _check_raster_work(shape, bounds, res, polygons, circles, touch, limits)
    occ = np.zeros(shape, dtype=bool)
    for poly in polygons:
        raster.fill_polygon(occ, bounds[0], bounds[1], res, poly, touch, deadline)
        deadline.check()
    for cx, cy, r in circles:
        raster.fill_circle(occ, bounds[0], bounds[1], res, cx, cy, r, touch)
        deadline.check()
    return Map(
        bounds=bounds,
        occupied=occ,
        resolution=res,
        footprint=footprint,
        polygons=polygons,
        circles=circles,
        source="vector",
    )


def _read_text(path: Path) -> str:
    """The text of a map file; an unreadable file is an :class:`InvalidInput` naming only its file name."""
    try:
        return path.read_text()
    except OSError as exc:
        raise InvalidInput(f"cannot read {path.name} ({exc.strerror or type(exc).__name__})",
                           field="map") from exc


def _decode_image(img_path: Path, limits: MapLimits) -> np.ndarray:
    """The image's grey levels (h, w) uint8, its size checked from the header before decoding."""
    from PIL import Image

    w, h = image_size(img_path, img_path.name)
    check_cells(w, h, limits)
    saved, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, limits.max_cells  # PIL's bomb guard at the cap
    try:
        with Image.open(img_path) as im:
            return np.asarray(im.convert("L"), dtype=np.uint8)
    except (Image.DecompressionBombError, SyntaxError, ValueError, EOFError, OSError) as exc:
        raise InvalidInput(f"{img_path.name}: the image cannot be decoded ({type(exc).__name__})",
                           field="image") from exc
    finally:
        Image.MAX_IMAGE_PIXELS = saved


def load_ros_map(path: Path, footprint: Footprint | None = None, limits: MapLimits | None = None) -> Map:
    """Load a ROS ``map_server`` YAML (image, resolution, origin, occupied/free thresholds, negate).

    Occupied and unknown cells (between the thresholds) are obstacles.  A ``footprint`` key in
    the YAML (same format as the JSON maps) is honoured.  The image's size is checked against
    ``limits.max_cells`` from its header, before it is decoded.
    """
    import yaml

    limits = limits or MapLimits()
    deadline = raster.Deadline(limits.time_budget)
    path = Path(path)
    text = _read_text(path)
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InvalidInput(f"{path.name} is not valid YAML ({type(exc).__name__})", field="yaml") from exc
    m = ros_meta(meta)
    fp = footprint or Footprint.from_dict(m.footprint)
    fp.check(m.resolution)
    img_path = Path(m.image)
    if not img_path.is_absolute():
        img_path = path.parent / img_path
    img = _decode_image(img_path, limits)
    deadline.check()
    if m.mode == "raw":
        occupied = img >= 50  # raw: values are occupancy percentages, 255 unknown
    else:
        # occupancy p = (255 - v) / 255 (v / 255 negated); occupied (p > occupied_thresh) and unknown
        # (free_thresh <= p <= occupied_thresh) both block, i.e. p >= free_thresh: one entry per grey level
        level = np.arange(256, dtype=float)
        p = level / 255.0 if m.negate else (255.0 - level) / 255.0
        occupied = (p >= m.free_thresh)[img]
    del img
    grid = occupied[::-1, :]  # image row 0 is the top (max y)
    ny, nx = grid.shape
    ox, oy = m.origin
    bounds = (ox, oy, ox + nx * m.resolution, oy + ny * m.resolution)
    out = Map(bounds=bounds, occupied=grid, resolution=m.resolution, footprint=fp, source=path.name)
    deadline.check()
    return out


def load_map(path: str | Path, resolution: float = DEFAULT_RESOLUTION,
             limits: MapLimits | None = None) -> Map:
    """Load a map file: JSON (vector format) or ROS ``map_server`` YAML (+ image), within ``limits``."""
    path = Path(path)
    if not path.exists():
        raise InvalidInput(f"map file {path.name} does not exist", field="map")
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return load_ros_map(path, limits=limits)
    if suffix == ".json":
        text = _read_text(path)
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InvalidInput(f"cannot parse map JSON {path.name}: {exc}", field="map") from exc
        return map_from_dict(d, resolution=resolution, base_dir=path.parent, limits=limits)
    raise InvalidInput(f"map file {path.name} must be .json or .yaml", field="map")
