"""The planning map of the service: validated with :mod:`planner.maps`, persisted, versioned.

A map is kept as a file (``map-<version>.json`` or ``map-<version>.yaml`` + its image) in the map
store, so planning workers load it by path once per version and an uploaded map survives a restart.
"""

from __future__ import annotations

import base64
import binascii
import json
import os
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from service.errors import MapInvalid

_IMAGE_EXT = {b"P5": ".pgm", b"P2": ".pgm", b"\x89P": ".png"}


@dataclass(frozen=True)
class MapState:
    format: str  # "none" | "json" | "ros"
    version: int
    path: Path | None  # file the planner loads (JSON or YAML)
    updated_at: float | None
    summary: dict[str, Any] | None


def _summary(m: Any) -> dict[str, Any]:
    return {
        "bounds": [float(b) for b in m.bounds],
        "resolution": float(m.resolution),
        "polygons": len(m.polygons),
        "circles": len(m.circles),
        "occupied_cells": int(m.occupied.sum()),
        "footprint": m.footprint.to_dict(),
    }


def _load(path: Path) -> Any:
    """Load with the planner; its InvalidInput becomes a 422 naming the field."""
    from planner.errors import PlannerError
    from planner.maps import load_map

    try:
        return load_map(path)
    except PlannerError as exc:
        field = getattr(exc, "field", None) or "map"
        raise MapInvalid(str(exc), field=f"map.{field}" if field != "map" else "map") from exc


class MapStore:
    """Current map (thread-safe); :meth:`put_json` / :meth:`put_ros` validate before replacing it."""

    def __init__(self, store_dir: Path, initial: Path | None = None) -> None:
        self.dir = Path(store_dir)
        self._lock = threading.Lock()
        self.state = MapState("none", 0, None, None, None)
        meta = self.dir / "meta.json"
        if meta.exists():
            d = json.loads(meta.read_text())
            path = self.dir / d["file"]
            self.state = MapState(
                d["format"], int(d["version"]), path, d["updated_at"], _summary(_load(path))
            )
        elif initial is not None:
            fmt = "ros" if initial.suffix.lower() in (".yaml", ".yml") else "json"
            self.state = MapState(fmt, 1, initial.resolve(), time.time(), _summary(_load(initial)))

    @property
    def ref(self) -> tuple[str, int] | None:
        """``(path, version)`` handed to planning workers, None for free space."""
        s = self.state
        return None if s.path is None else (str(s.path), s.version)

    def document(self) -> dict[str, Any]:
        """The MapOut body."""
        s = self.state
        out: dict[str, Any] = {
            "format": s.format,
            "version": s.version,
            "updated_at": s.updated_at,
            "summary": s.summary,
        }
        if s.format == "json" and s.path is not None:
            out["map"] = json.loads(s.path.read_text())
        elif s.format == "ros" and s.path is not None:
            text = s.path.read_text()
            out["yaml"] = text
            meta = yaml.safe_load(text)
            img = Path(meta["image"])
            img = img if img.is_absolute() else s.path.parent / img
            out["image"] = base64.b64encode(img.read_bytes()).decode()
        return out

    # ----------------------------------------------------------------------------------- updates

    def _commit(self, fmt: str, files: dict[str, bytes], main: str) -> MapState:
        """Write ``files`` into a fresh folder, validate ``main`` with the planner, then switch."""
        self.dir.mkdir(parents=True, exist_ok=True)
        with self._lock:
            version = self.state.version + 1
            tmp = Path(tempfile.mkdtemp(prefix=".incoming-", dir=self.dir))
            try:
                for name, data in files.items():
                    (tmp / name).write_bytes(data)
                summary = _summary(_load(tmp / main))
                final = self.dir / f"v{version}"
                if final.exists():
                    shutil.rmtree(final)
                os.replace(tmp, final)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            now = time.time()
            meta = {"format": fmt, "version": version, "file": f"v{version}/{main}", "updated_at": now}
            (self.dir / "meta.json.tmp").write_text(json.dumps(meta))
            os.replace(self.dir / "meta.json.tmp", self.dir / "meta.json")
            old = self.state
            self.state = MapState(fmt, version, final / main, now, summary)
            if old.path is not None and old.path.parent.parent == self.dir:
                shutil.rmtree(old.path.parent, ignore_errors=True)
            return self.state

    def put_json(self, doc: dict[str, Any]) -> MapState:
        return self._commit("json", {"map.json": json.dumps(doc).encode()}, "map.json")

    def put_ros(self, yaml_text: str, image_b64: str) -> MapState:
        try:
            image = base64.b64decode(image_b64, validate=True)
        except (binascii.Error, ValueError) as exc:
            raise MapInvalid(f"not base64: {exc}", field="image") from exc
        try:
            meta = yaml.safe_load(yaml_text)
        except yaml.YAMLError as exc:
            raise MapInvalid(f"not YAML: {exc}", field="yaml") from exc
        if not isinstance(meta, dict):
            raise MapInvalid("the map YAML must be a mapping", field="yaml")
        ext = _IMAGE_EXT.get(image[:2])
        if ext is None:
            raise MapInvalid("the image must be PGM or PNG", field="image")
        meta["image"] = f"map{ext}"  # the uploaded image, whatever name the YAML gave
        text = yaml.safe_dump(meta, sort_keys=False)
        return self._commit("ros", {"map.yaml": text.encode(), f"map{ext}": image}, "map.yaml")
