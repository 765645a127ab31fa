"""Writes the shipped warehouse floor ``examples/maps/warehouse-aisles.json`` and its stations
``examples/maps/warehouse-aisles.stations.json`` (``refcart up --stations``, ``bench/lifelong.py``)::

    .venv/bin/python scripts/warehouse_map.py [--out-dir examples/maps]

The floor (23.8 m x 24.2 m): six racks deep RACK_DEPTH, each split in two blocks of RACK_LENGTH by a
central cross aisle CROSS_AISLE wide, with side aisles SIDE_AISLE wide along both walls; seven aisles
AISLE wide between the racks and the walls.  Stations are pick/drop poses in the aisles, along both
faces of every aisle at STATION_INSET from the face: on the south face every STATION_PITCH heading +x,
on the north face staggered by half a pitch heading -x (carts drive on the right).  An aisle then holds
a cart resting at a station on each face and one cart passing between them, and a cart reaches a free
station between two resting neighbours with an S-turn of the planner's default turning radius.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NAME = "warehouse-aisles"
RACKS = 6  # [-] racks, south to north (seven aisles)
RACK_DEPTH = 1.0  # [m] along y
RACK_LENGTH = 8.0  # [m] one block along x
AISLE = 2.6  # [m] between two racks (or a rack and a wall)
SIDE_AISLE = 2.4  # [m] between a wall and the racks' ends
CROSS_AISLE = 3.0  # [m] between the two blocks of a rack
STATION_INSET = 0.45  # [m] a station's centre from its rack face (footprint radius 0.25 + 0.2)
STATION_PITCH = 1.6  # [m] between two stations of one face
FOOTPRINT = {"radius": 0.25, "margin": 0.05}  # [m] the planner's default footprint


def floor() -> tuple[dict, list[dict]]:
    """The map document and the stations (``{"name", "pose": [x [m], y [m], theta [rad]]}``)."""
    blocks = [(SIDE_AISLE, SIDE_AISLE + RACK_LENGTH),
              (SIDE_AISLE + RACK_LENGTH + CROSS_AISLE, SIDE_AISLE + 2 * RACK_LENGTH + CROSS_AISLE)]
    width = blocks[-1][1] + SIDE_AISLE
    height = (RACKS + 1) * AISLE + RACKS * RACK_DEPTH
    obstacles = []
    for k in range(RACKS):
        y0 = round((k + 1) * AISLE + k * RACK_DEPTH, 6)
        y1 = round(y0 + RACK_DEPTH, 6)
        obstacles += [{"polygon": [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]} for x0, x1 in blocks]
    stations = []
    for k in range(RACKS + 1):
        south = k * (AISLE + RACK_DEPTH)
        north = south + AISLE
        for b, (x0, x1) in enumerate(blocks):
            side = "WE"[b]
            j, x = 0, x0 + STATION_PITCH / 2
            while x <= x1 - STATION_PITCH / 2 + 1e-9:
                stations.append({"name": f"A{k}{side}-S{j}",
                                 "pose": [round(x, 3), round(south + STATION_INSET, 3), 0.0]})
                j, x = j + 1, x + STATION_PITCH
            j, x = 0, x0 + STATION_PITCH
            while x <= x1 - STATION_PITCH + 1e-9:
                stations.append({"name": f"A{k}{side}-N{j}",
                                 "pose": [round(x, 3), round(north - STATION_INSET, 3), round(math.pi, 6)]})
                j, x = j + 1, x + STATION_PITCH
    doc = {"bounds": [0.0, 0.0, round(width, 6), round(height, 6)], "obstacles": obstacles,
           "footprint": FOOTPRINT}
    return doc, stations


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out-dir", type=Path, default=ROOT / "examples" / "maps")
    args = ap.parse_args(argv)
    doc, stations = floor()
    (args.out_dir / f"{NAME}.json").write_text(json.dumps(doc, indent=1) + "\n")
    lines = ",\n".join("  " + json.dumps(s) for s in stations)
    (args.out_dir / f"{NAME}.stations.json").write_text(
        f'{{"map": "{NAME}.json",\n "stations": [\n{lines}\n ]}}\n')
    print(f"{NAME}: {doc['bounds'][2]:g} m x {doc['bounds'][3]:g} m, {len(doc['obstacles'])} rack blocks, "
          f"{len(stations)} stations -> {args.out_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
