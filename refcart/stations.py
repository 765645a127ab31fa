"""A floor's named stations: the pick/drop poses of a warehouse map, read from a stations file.

A stations file is JSON beside its map (the map format itself takes no extra key)::

    {"map": "warehouse-aisles.json",
     "stations": [{"name": "A0W-S0", "pose": [3.2, 0.45, 0.0]}, ...]}

``map`` (optional) is the planning map, relative to the stations file; ``stations`` lists one or more
stations, each a unique ``name`` and a ``pose`` [m, m, rad] (three finite numbers, theta wrapped to
(-pi, pi]).  ``refcart up --stations FILE`` starts its carts at stations (:func:`start_stations`) and
plans on the file's map unless ``--map`` names another; ``bench/lifelong.py`` sends carts between them.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from control.kinematics import wrap_angle

__all__ = ["Floor", "Station", "StationsInvalid", "load_stations", "start_stations"]

MAX_STATIONS = 10_000  # [-] stations one file may list
MAX_FILE_BYTES = 4 << 20  # [bytes] largest stations file


class StationsInvalid(ValueError):
    """A stations file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Station:
    """One named pose of the floor."""

    name: str
    pose: tuple[float, float, float]  # [m, m, rad] theta in (-pi, pi]


@dataclass(frozen=True)
class Floor:
    """A stations file read: its stations in file order and its map (None when it names none)."""

    stations: tuple[Station, ...]
    map_path: Path | None


def _station(item: object, i: int, where: str) -> Station:
    if not isinstance(item, dict) or set(item) - {"name", "pose"}:
        raise StationsInvalid(f"{where}: stations[{i}] must be an object with name and pose only")
    name, pose = item.get("name"), item.get("pose")
    if not isinstance(name, str) or not name or len(name) > 64:
        raise StationsInvalid(f"{where}: stations[{i}].name must be a string of 1..64 characters")
    ok = isinstance(pose, list) and len(pose) == 3 and all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in pose)
    if not ok:
        raise StationsInvalid(f"{where}: stations[{i}].pose must be [x, y, theta], three finite numbers")
    x, y, th = (float(v) for v in pose)
    return Station(name, (x, y, float(wrap_angle(th))))


def load_stations(path: str | Path) -> Floor:
    """Read a stations file (see the module docstring).

    Raises
    ------
    StationsInvalid
        The file is missing, too large, not JSON, or a field is malformed (the message names it).
    """
    p = Path(path)
    where = str(p)
    try:
        if p.stat().st_size > MAX_FILE_BYTES:
            raise StationsInvalid(f"{where}: larger than {MAX_FILE_BYTES} bytes")
        doc = json.loads(p.read_text())
    except OSError as exc:
        raise StationsInvalid(f"{where}: cannot be read ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise StationsInvalid(f"{where}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or set(doc) - {"map", "stations"}:
        raise StationsInvalid(f"{where}: must be an object with stations (and map) only")
    items = doc.get("stations")
    if not isinstance(items, list) or not 1 <= len(items) <= MAX_STATIONS:
        raise StationsInvalid(f"{where}: stations must be a list of 1..{MAX_STATIONS} stations")
    stations = tuple(_station(item, i, where) for i, item in enumerate(items))
    names = [s.name for s in stations]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise StationsInvalid(f"{where}: station name {dup!r} appears twice")
    map_name = doc.get("map")
    if map_name is not None and (not isinstance(map_name, str) or not map_name):
        raise StationsInvalid(f"{where}: map must be a file name")
    return Floor(stations, None if map_name is None else (p.parent / map_name))


def start_stations(stations: tuple[Station, ...] | list[Station], n: int) -> list[Station]:
    """The stations ``n`` carts start at: cart *i* (0-based) at station ``floor(i * S / n)`` of the ``S``
    in file order, so that a few carts spread over the whole floor and ``S`` carts fill it.

    Raises
    ------
    StationsInvalid
        Fewer stations than carts.
    """
    count = len(stations)
    if n > count:
        raise StationsInvalid(f"{n} carts but only {count} stations to start them at")
    return [stations[i * count // n] for i in range(n)]
