"""Size limits of a planning map, and the checks that apply them before any heavy work.

A map is refused (:class:`~planner.errors.InvalidInput` naming the field) when building it would cost
more than :class:`MapLimits` allow, and the checks here are cheap enough to run on a request's thread:

- :func:`check_document` counts a JSON map's obstacles and vertices from the document alone (the
  builder then checks the grid's cells, the outline and the obstacles' windows before rasterising);
- :func:`image_size` reads a map image's header only (PIL's ``Image.open`` decodes nothing), so a
  ROS map's cells are checked before its pixels are decompressed;
- :func:`ros_meta` validates the values of a ROS ``map_server`` YAML (a bad ``negate`` or ``mode`` is a
  field error, not a crash).

Error messages name the user's field or file name, never a path of the machine.
"""

from __future__ import annotations

import io
import math
import os
import warnings
from dataclasses import dataclass
from typing import Any

from planner.errors import InvalidInput

#: Largest grid (cells) of a map: JSON maps' bounds / resolution, ROS maps' image width x height [-].
MAX_CELLS = 9_000_000
#: Most obstacles of a JSON map [-].
MAX_OBSTACLES = 10_000
#: Most polygon vertices of a JSON map, all polygons together [-].
MAX_VERTICES = 50_000
#: Most vertices of one polygon [-].
MAX_POLYGON_VERTICES = 10_000
#: Longest total polygon outline, in cells (the boundary band's work) [-].
MAX_OUTLINE_CELLS = 2_000_000
#: Most cells of the obstacles' bounding windows, all obstacles together, as a multiple of the grid's
#: cell cap (the interior fill's work; overlapping obstacles count each) [-].
RASTER_CELLS_FACTOR = 4
#: Largest |coordinate| of a map's bounds, origin and obstacles [m] (planner.api.MAX_COORDINATE's value).
MAX_COORDINATE = 1e6
#: Finest grid resolution [m] (the cell cap bounds the grid anyway; this keeps the arithmetic finite).
MIN_RESOLUTION = 1e-4
#: Default time budget of building one map (rasterisation and clearance field) [s].
DEFAULT_BUILD_BUDGET = 30.0
#: The keys of a ROS map YAML this planner reads (``footprint`` is its own extension).
ROS_KEYS = ("image", "mode", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "footprint")
ROS_MODES = ("trinary", "scale", "raw")


@dataclass(frozen=True)
class MapLimits:
    """What building one map may cost (defaults: the module's constants).

    ``time_budget`` [s] bounds the rasterisation and the clearance field (None: unbounded).
    """

    max_cells: int = MAX_CELLS  # [-]
    max_obstacles: int = MAX_OBSTACLES  # [-]
    max_vertices: int = MAX_VERTICES  # [-]
    max_polygon_vertices: int = MAX_POLYGON_VERTICES  # [-]
    max_outline_cells: int = MAX_OUTLINE_CELLS  # [-]
    time_budget: float | None = DEFAULT_BUILD_BUDGET  # [s]

    @property
    def max_raster_cells(self) -> int:
        """[-] cells of all obstacles' bounding windows together."""
        return RASTER_CELLS_FACTOR * self.max_cells


def num(value: Any, name: str, bound: float | None = None) -> float:
    """``value`` as a finite float (within +-``bound`` if given), or :class:`InvalidInput` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InvalidInput(f"{name} must be a finite number, got {_short(value)}", field=name)
    if bound is not None and abs(value) > bound:
        raise InvalidInput(f"{name} must be within +-{bound:g}, got {_short(value)}", field=name)
    return float(value)


def coordinate(value: Any, name: str) -> float:
    """A map coordinate [m]: finite, within +-:data:`MAX_COORDINATE`."""
    return num(value, name, MAX_COORDINATE)


def resolution(value: Any, name: str = "resolution") -> float:
    """A grid resolution [m]: finite, in [:data:`MIN_RESOLUTION`, :data:`MAX_COORDINATE`]."""
    res = num(value, name)
    if not MIN_RESOLUTION <= res <= MAX_COORDINATE:
        raise InvalidInput(f"{name} must be in [{MIN_RESOLUTION:g}, {MAX_COORDINATE:g}] m, got {res:g}",
                           field=name)
    return res


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def grid_shape(bounds: tuple[float, float, float, float], res: float, limits: MapLimits) -> tuple[int, int]:
    """(ny, nx) of the grid over ``bounds`` [m] at ``res`` [m]; refused above ``limits.max_cells``."""
    nx = max(1, math.ceil((bounds[2] - bounds[0]) / res))
    ny = max(1, math.ceil((bounds[3] - bounds[1]) / res))
    if nx * ny > limits.max_cells:
        raise InvalidInput(
            f"map too large for resolution {res:g} m ({nx}x{ny} cells, at most {limits.max_cells})",
            field="resolution",
        )
    return ny, nx


def check_cells(width: int, height: int, limits: MapLimits, field: str = "image") -> None:
    """Refuse a grid of ``width`` x ``height`` cells above ``limits.max_cells``."""
    if width <= 0 or height <= 0:
        raise InvalidInput(f"the map image is empty ({width}x{height})", field=field)
    if width * height > limits.max_cells:
        raise InvalidInput(
            f"the map image has {width}x{height} = {width * height} cells, at most {limits.max_cells}",
            field=field,
        )


def check_document(d: Any, limits: MapLimits) -> None:
    """Cheap size checks of a JSON map document (counts only; the full validation builds the map).

    Raises
    ------
    InvalidInput
        Too many obstacles (field ``obstacles``) or vertices (``obstacles``, or ``obstacles[i]`` for one
        polygon).  Malformed parts are left to the builder.
    """
    if not isinstance(d, dict):
        return
    obstacles = d.get("obstacles", [])
    if not isinstance(obstacles, list):
        return
    if len(obstacles) > limits.max_obstacles:
        raise InvalidInput(
            f"map has {len(obstacles)} obstacles, at most {limits.max_obstacles}", field="obstacles"
        )
    total = 0
    for i, ob in enumerate(obstacles):
        poly = ob.get("polygon") if isinstance(ob, dict) else None
        if isinstance(poly, list):
            if len(poly) > limits.max_polygon_vertices:
                raise InvalidInput(
                    f"obstacles[{i}].polygon has {len(poly)} vertices, at most {limits.max_polygon_vertices}",
                    field=f"obstacles[{i}]",
                )
            total += len(poly)
    if total > limits.max_vertices:
        raise InvalidInput(f"map has {total} polygon vertices, at most {limits.max_vertices}",
                           field="obstacles")


def image_size(source: bytes | str | os.PathLike, name: str = "the uploaded image") -> tuple[int, int]:
    """(width, height) of an image from its header only (no pixel is decoded).

    ``source`` is the file's bytes or its path; ``name`` is the user's name for it in the error.
    """
    from PIL import Image, UnidentifiedImageError

    fp = io.BytesIO(source) if isinstance(source, bytes) else source
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the caller checks the size
            with Image.open(fp) as im:
                return im.size
    except Image.DecompressionBombError as exc:  # PIL's guard (Image.MAX_IMAGE_PIXELS) refused the header
        raise InvalidInput(f"map image {name} has more than {2 * (Image.MAX_IMAGE_PIXELS or 0)} cells, "
                           "far above the cap", field="image") from exc
    except (UnidentifiedImageError, SyntaxError, ValueError, EOFError) as exc:
        raise InvalidInput(f"map image {name} is not a readable image ({type(exc).__name__})",
                           field="image") from exc
    except OSError as exc:
        raise InvalidInput(f"cannot read map image {name} ({exc.strerror or type(exc).__name__})",
                           field="image") from exc


@dataclass(frozen=True)
class RosMeta:
    """The validated values of a ROS ``map_server`` YAML."""

    image: str  # image file name, as the YAML gives it
    resolution: float  # [m] cell size
    origin: tuple[float, float]  # [m] lower-left corner of the image (yaw must be 0)
    occupied_thresh: float  # [-] occupancy probability above which a cell is occupied
    free_thresh: float  # [-] below which it is free (between: unknown, blocks)
    negate: bool  # whether white is occupied
    mode: str  # trinary | scale | raw
    footprint: dict | None  # the footprint (planner.maps.map JSON form), or None


def ros_meta(meta: Any) -> RosMeta:
    """Validate a loaded ROS map YAML; every refusal names its key."""
    if not isinstance(meta, dict):
        raise InvalidInput("the map YAML must be a mapping", field="yaml")
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise InvalidInput(f"the map YAML lacks '{key}'", field=key)
    image = meta["image"]
    if not isinstance(image, str) or not image.strip():
        raise InvalidInput("image must be a file name", field="image")
    res = resolution(meta["resolution"])
    origin = meta["origin"]
    if not isinstance(origin, list) or not 2 <= len(origin) <= 3:
        raise InvalidInput("origin must be [x, y, yaw]", field="origin")
    ox, oy = coordinate(origin[0], "origin"), coordinate(origin[1], "origin")
    yaw = num(origin[2], "origin") if len(origin) > 2 else 0.0
    if abs(yaw) > 1e-12:
        raise InvalidInput("rotated map origins (yaw != 0) are not supported", field="origin")
    occ_th = num(meta.get("occupied_thresh", 0.65), "occupied_thresh")
    free_th = num(meta.get("free_thresh", 0.196), "free_thresh")
    if not 0.0 <= free_th <= occ_th <= 1.0:
        raise InvalidInput("need 0 <= free_thresh <= occupied_thresh <= 1", field="free_thresh")
    negate = meta.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):  # ROS: 0 or 1 (a YAML bool is one of them)
        raise InvalidInput(f"negate must be 0 or 1, got {_short(negate)}", field="negate")
    mode = meta.get("mode", "trinary")
    if mode not in ROS_MODES:
        raise InvalidInput(f"mode must be one of {', '.join(ROS_MODES)}, got {_short(mode)}", field="mode")
    fp = meta.get("footprint")
    if fp is not None and not isinstance(fp, dict):
        raise InvalidInput("footprint must be a mapping", field="footprint")
    return RosMeta(image.strip(), res, (ox, oy), occ_th, free_th, bool(negate), mode, fp)
