"""The MQTT topics of one VDA 5050 vehicle: ``interface/majorVersion/manufacturer/serialNumber/topic``."""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["INTERFACE", "MANUFACTURER", "TOPICS", "Topics", "major_of"]

#: the first topic level the standard gives as its default
INTERFACE = "uagv"
#: the manufacturer refcart's vehicles report (topic level and header field)
MANUFACTURER = "refcart"

#: the six topics of VDA 5050 2.x (``order`` and ``instantActions`` go to the vehicle, the rest from it)
TOPICS = ("order", "instantActions", "state", "visualization", "connection", "factsheet")
#: a topic level: no MQTT wildcard, no separator, no NUL, 1..128 characters
_LEVEL_RE = re.compile(r"^[^/#+\x00]{1,128}$")


def major_of(version: str) -> str:
    """``"2.0.0"`` -> ``"v2"``: the topic level of a protocol version (raises ValueError on a bad one)."""
    m = re.fullmatch(r"(\d+)\.(\d+)\.(\d+)", version)
    if m is None:
        raise ValueError(f"{version!r} is not a [Major].[Minor].[Patch] version")
    return f"v{m.group(1)}"


@dataclass(frozen=True)
class Topics:
    """Topics of one vehicle.

    Parameters
    ----------
    interface : str
        The first level, ``uagv`` by default in the standard.
    major : str
        ``v2`` for VDA 5050 2.x.
    manufacturer, serial : str
        The vehicle's manufacturer and serial number (each a valid topic level).
    """

    interface: str
    major: str
    manufacturer: str
    serial: str

    def __post_init__(self) -> None:
        for name in ("interface", "major", "manufacturer", "serial"):
            value = getattr(self, name)
            if not isinstance(value, str) or not _LEVEL_RE.match(value):
                raise ValueError(f"{name} {value!r} is not a valid MQTT topic level")

    def topic(self, name: str) -> str:
        """The full topic of ``name`` (one of :data:`TOPICS`)."""
        if name not in TOPICS:
            raise ValueError(f"unknown VDA 5050 topic {name!r}")
        return f"{self.interface}/{self.major}/{self.manufacturer}/{self.serial}/{name}"

    def leaf(self, topic: str) -> str | None:
        """The topic name of a full topic of this vehicle, or None when it is not one of its topics."""
        prefix = f"{self.interface}/{self.major}/{self.manufacturer}/{self.serial}/"
        if not topic.startswith(prefix):
            return None
        name = topic[len(prefix) :]
        return name if name in TOPICS else None
