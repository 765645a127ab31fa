"""The planning map of the service: checked, persisted, versioned; built only by the planner's workers.

A map is kept as a file (``v<version>/map.json`` or ``v<version>/map.yaml`` + its image) in the map
store, so planning workers load it by path once per version and an uploaded map survives a restart.
Versions increase with every upload staged (a refused upload's number is not reused, so a worker never
mistakes a new map for a cached one).

An upload goes in three steps, so the API process never rasterises anything:

1. :meth:`MapStore.stage_json` / :meth:`MapStore.stage_ros` (cheap, on a thread): the size checks of
   :mod:`planner.maps.limits` that need no rasterisation (obstacle and vertex counts; a ROS YAML's
   values and its image's size read from the image header), then the files are written into the next
   version's folder;
2. the runtime has a planning worker build that folder's map (:meth:`service.planning.PlanPool.validate_map`,
   within the limits and their time budget), which returns its summary;
3. :meth:`MapStore.commit` switches to it (or :meth:`MapStore.discard` removes the folder).

Refusals are :class:`~service.errors.MapInvalid` naming ``map.<field>`` (``image``, ``yaml``, ...) and
never carry a path of this machine.
"""

from __future__ import annotations

import base64
import binascii
import json
import os
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from planner.maps.limits import ROS_KEYS, MapLimits, check_cells, check_document, image_size, ros_meta
from service.errors import MapInvalid

_IMAGE_EXT = {b"P5": ".pgm", b"P2": ".pgm", b"\x89P": ".png"}
_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


@dataclass(frozen=True)
class MapState:
    format: str  # "none" | "json" | "ros"
    version: int
    path: Path | None  # file the planner loads (JSON or YAML)
    updated_at: float | None
    summary: dict[str, Any] | None  # None until a planning worker has built the map


@dataclass(frozen=True)
class Staged:
    """A map written into its version's folder, not yet in use."""

    format: str  # "json" | "ros"
    version: int
    path: Path  # the file the planner loads

    @property
    def ref(self) -> tuple[str, int]:
        return (str(self.path), self.version)


def _invalid(exc: Exception) -> MapInvalid:
    """A planner refusal as MapInvalid naming ``map.<field>``."""
    field = getattr(exc, "field", None) or "map"
    return MapInvalid(str(exc), field="map" if field == "map" else f"map.{field}")


class MapStore:
    """The current map (thread-safe) and its staged successors; see the module docstring."""

    def __init__(self, store_dir: Path, initial: Path | None = None, limits: MapLimits | None = None) -> None:
        self.dir = Path(store_dir)
        self.limits = limits or MapLimits()
        self._lock = threading.Lock()
        self.state = MapState("none", 0, None, None, None)
        meta = self.dir / "meta.json"
        if meta.exists():
            d = json.loads(meta.read_text())
            path = self.dir / d["file"]
            self.state = MapState(d["format"], int(d["version"]), path, d["updated_at"], d.get("summary"))
        elif initial is not None:
            fmt = "ros" if initial.suffix.lower() in (".yaml", ".yml") else "json"
            self.state = MapState(fmt, 1, initial.resolve(), time.time(), None)
        self._last_staged = self.state.version  # a version number is never staged twice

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
            meta = yaml.load(text, Loader=_Loader)  # noqa: S506 - a safe loader
            img = Path(meta["image"])
            img = img if img.is_absolute() else s.path.parent / img
            out["image"] = base64.b64encode(img.read_bytes()).decode()
        return out

    def set_summary(self, summary: dict[str, Any]) -> None:
        """The summary of the current map, once a worker has built it (the initial map at start)."""
        with self._lock:
            s = self.state
            self.state = MapState(s.format, s.version, s.path, s.updated_at, summary)

    # ----------------------------------------------------------------------------------- updates

    def _stage(self, fmt: str, files: dict[str, bytes], main: str) -> Staged:
        """Write ``files`` into the next version's folder (replacing a leftover of a crash)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        with self._lock:
            version = self._last_staged = max(self._last_staged, self.state.version) + 1
            folder = self.dir / f"v{version}"
            if folder.exists():
                shutil.rmtree(folder)
            folder.mkdir()
            for name, data in files.items():
                (folder / name).write_bytes(data)
        return Staged(fmt, version, folder / main)

    def stage_json(self, doc: dict[str, Any]) -> Staged:
        """Size-check a JSON map document (counts only) and stage it; raises MapInvalid."""
        from planner.errors import PlannerError

        try:
            check_document(doc, self.limits)
        except PlannerError as exc:
            raise _invalid(exc) from exc
        return self._stage("json", {"map.json": json.dumps(doc).encode()}, "map.json")

    def stage_ros(self, yaml_text: str, image_b64: str) -> Staged:
        """Check a ROS map (YAML values, image type, image size from its header) and stage it.

        The YAML is rewritten with the keys the planner reads only, its ``image`` naming the uploaded
        image.  Raises MapInvalid (``map.yaml``, ``map.image``, ``map.<key>``).
        """
        from planner.errors import PlannerError

        try:
            image = base64.b64decode(image_b64, validate=True)
        except (binascii.Error, ValueError) as exc:
            raise MapInvalid(f"not base64: {exc}", field="image") from exc
        try:
            meta = yaml.load(yaml_text, Loader=_Loader)  # noqa: S506 - a safe loader
        except yaml.YAMLError as exc:
            raise MapInvalid(f"not YAML ({type(exc).__name__})", field="yaml") from exc
        if not isinstance(meta, dict):
            raise MapInvalid("the map YAML must be a mapping", field="yaml")
        ext = _IMAGE_EXT.get(image[:2])
        if ext is None:
            raise MapInvalid("the image must be PGM or PNG", field="image")
        meta = {k: meta[k] for k in ROS_KEYS if k in meta}
        meta["image"] = f"map{ext}"  # the uploaded image, whatever name the YAML gave
        try:
            ros_meta(meta)
            check_cells(*image_size(image), self.limits)
        except PlannerError as exc:
            raise _invalid(exc) from exc
        text = yaml.safe_dump(meta, sort_keys=False)
        return self._stage("ros", {"map.yaml": text.encode(), f"map{ext}": image}, "map.yaml")

    def discard(self, staged: Staged) -> None:
        """Remove a staged map that was refused."""
        shutil.rmtree(staged.path.parent, ignore_errors=True)

    def commit(self, staged: Staged, summary: dict[str, Any]) -> MapState:
        """Make the staged (and built) map the current one; the previous version's folder goes."""
        with self._lock:
            now = time.time()
            rel = staged.path.relative_to(self.dir).as_posix()
            meta = {"format": staged.format, "version": staged.version, "file": rel, "updated_at": now,
                    "summary": summary}
            (self.dir / "meta.json.tmp").write_text(json.dumps(meta))
            os.replace(self.dir / "meta.json.tmp", self.dir / "meta.json")
            old = self.state
            self.state = MapState(staged.format, staged.version, staged.path, now, summary)
            stale = old.path is not None and old.path.parent.parent == self.dir
            if stale and old.path.parent != staged.path.parent:
                shutil.rmtree(old.path.parent, ignore_errors=True)
            return self.state
