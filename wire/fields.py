"""Field decoders shared by the payload codecs: every number is checked finite, every string bounded,
and JSON is parsed without NaN/Infinity constants (a non-finite number never enters or leaves).

Hostile input never escapes as anything but :class:`ProtocolError`: :func:`load` checks the size
before parsing (``max_bytes``), turns a nesting too deep for the parser (``RecursionError``) and an
integer too long to read (``ValueError``) into a ProtocolError, and the number readers refuse an
integer too large for a float (``OverflowError``)."""

from __future__ import annotations

import json
import math
from typing import Any

from wire.errors import ProtocolError

#: largest side of a matrix gain on the wire (the LQ law's state weight Q is 3x3)
MAX_GAIN_DIM = 3
#: [bytes] default size cap of :func:`load` (a reference with a long trajectory table fits)
MAX_JSON_BYTES = 4 * 1024 * 1024


def _float(val: Any, name: str) -> float:
    """``float(val)`` of an int or float; an int too large for a float is a ProtocolError."""
    try:
        return float(val)
    except OverflowError:
        raise ProtocolError(name, "must be a finite number (too large)") from None


def obj(d: Any, what: str) -> dict:
    if not isinstance(d, dict):
        raise ProtocolError("", f"{what} must be a JSON object, got {type(d).__name__}")
    return d


def num(d: dict, key: str, *, prefix: str = "", required: bool = True, default: float | None = None,
         minimum: float | None = None, exclusive_min: bool = False) -> float | None:
    name = prefix + key
    if key not in d or d[key] is None:
        if required and default is None:
            raise ProtocolError(name, "is required" if key not in d else "must be a number, got null")
        return default
    val = d[key]
    if isinstance(val, bool) or not isinstance(val, int | float):
        raise ProtocolError(name, f"must be a number, got {type(val).__name__}")
    val = _float(val, name)
    if not math.isfinite(val):
        raise ProtocolError(name, "must be finite")
    if minimum is not None and (val < minimum or (exclusive_min and val == minimum)):
        raise ProtocolError(name, f"must be {'>' if exclusive_min else '>='} {minimum}, got {val}")
    return val


def string(d: dict, key: str, *, required: bool = True, nullable: bool = False,
         choices: frozenset[str] | None = None) -> str | None:
    if key not in d:
        if required:
            raise ProtocolError(key, "is required")
        return None
    val = d[key]
    if val is None:
        if nullable:
            return None
        raise ProtocolError(key, "must be a string, got null")
    if not isinstance(val, str) or not val:
        raise ProtocolError(key, "must be a non-empty string")
    if choices is not None and val not in choices:
        raise ProtocolError(key, f"must be one of {sorted(choices)}, got {val!r}")
    return val


def vec(d: dict, key: str, n: int, *, nullable: bool = False, required: bool = True,
         positive: bool = False) -> tuple[float, ...] | None:
    if key not in d or d[key] is None:
        if key in d and nullable:
            return None
        if not required:
            return None
        raise ProtocolError(key, "is required" if key not in d else "must not be null")
    val = d[key]
    if not isinstance(val, list | tuple) or len(val) != n:
        raise ProtocolError(key, f"must be an array of {n} numbers")
    out = []
    for i, v in enumerate(val):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ProtocolError(f"{key}[{i}]", "must be a finite number")
        v = _float(v, f"{key}[{i}]")
        if not math.isfinite(v):
            raise ProtocolError(f"{key}[{i}]", "must be a finite number")
        if positive and v <= 0:
            raise ProtocolError(f"{key}[{i}]", f"must be > 0, got {v}")
        out.append(v)
    return tuple(out)


def finite(v: Any, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ProtocolError(name, f"must be a finite number, got {type(v).__name__}")
    f = _float(v, name)
    if not math.isfinite(f):
        raise ProtocolError(name, f"must be a finite number, got {f!r}")
    return f


def decode_gain(val: Any, name: str = "gain") -> float | list[float] | list[list[float]]:
    """A law gain from JSON: a finite number, or a small numeric matrix.

    A matrix is a list of 1..:data:`MAX_GAIN_DIM` rows of equal length 1..:data:`MAX_GAIN_DIM`
    (``[[1, 0], [0, 2]]``), or a flat list of 1..:data:`MAX_GAIN_DIM` numbers (a diagonal).  Which
    gains are matrices, and of what size, is the law's business (``control.laws.make_law``).

    Raises
    ------
    ProtocolError
        ``name`` (or ``name[i]``, ``name[i][j]``) is not a number, is not finite, or the rows are ragged.
    """
    if not isinstance(val, list | tuple):
        return finite(val, name)
    if not 1 <= len(val) <= MAX_GAIN_DIM:
        raise ProtocolError(name, f"a matrix gain has 1 to {MAX_GAIN_DIM} rows, got {len(val)}")
    if not all(isinstance(row, list | tuple) for row in val):
        return [finite(v, f"{name}[{i}]") for i, v in enumerate(val)]
    width = len(val[0])
    out = []
    for i, row in enumerate(val):
        if not 1 <= len(row) <= MAX_GAIN_DIM or len(row) != width:
            raise ProtocolError(f"{name}[{i}]", f"the rows of a matrix gain have one length (1 to "
                                               f"{MAX_GAIN_DIM}): row 0 has {width}, this one {len(row)}")
        out.append([finite(v, f"{name}[{i}][{j}]") for j, v in enumerate(row)])
    return out


#: [-] a list longer than this is written in slices of this many items (:func:`dumps`)
DUMPS_CHUNK = 1024
COMPACT = (",", ":")  # the wire's JSON separators (item, key)


def dumps(obj: Any, separators: tuple[str, str] = COMPACT) -> str:
    """``json.dumps(obj, separators=separators, allow_nan=False)``, the same text, written in pieces.

    One ``json.dumps`` call holds the GIL for its whole run: a reference of several MB written at once
    stalls every other thread of the process (the service's event loop) for as long.  Here objects are
    written key by key and long lists in slices of :data:`DUMPS_CHUNK` items, so no call holds it long.
    Raises ValueError on NaN or Inf (as ``json.dumps`` with ``allow_nan=False``).
    """
    item, key = separators
    if isinstance(obj, list | tuple):
        if len(obj) > DUMPS_CHUNK:
            parts = (json.dumps(obj[i:i + DUMPS_CHUNK], separators=separators, allow_nan=False)[1:-1]
                     for i in range(0, len(obj), DUMPS_CHUNK))
            return "[" + item.join(parts) + "]"
        if any(isinstance(v, dict | list | tuple) for v in obj):
            return "[" + item.join(dumps(v, separators) for v in obj) + "]"
    elif isinstance(obj, dict) and all(isinstance(k, str) for k in obj):
        return "{" + item.join(json.dumps(k) + key + dumps(v, separators) for k, v in obj.items()) + "}"
    return json.dumps(obj, separators=separators, allow_nan=False)


def encode(d: dict, pieces: bool = False) -> bytes:
    """UTF-8 JSON bytes of ``d`` with the wire's separators; ProtocolError on NaN/Inf.  ``pieces``: written
    by :func:`dumps` (a large payload: the reference), else in one call (the small ones, faster)."""
    try:
        text = dumps(d) if pieces else json.dumps(d, separators=COMPACT, allow_nan=False)
    except ValueError as exc:  # NaN or Inf somewhere
        raise ProtocolError("", f"non-finite number in payload: {exc}") from exc
    return text.encode()


def load(data: bytes | bytearray | memoryview | str, max_bytes: int = MAX_JSON_BYTES) -> Any:
    """Parse a JSON payload of at most ``max_bytes`` [bytes] (checked before parsing).

    Raises
    ------
    ProtocolError
        Too large, not UTF-8 JSON, nested too deep, an integer too long, or NaN/Infinity.
    """
    if len(data) > max_bytes:  # str: characters, each at least one byte
        raise ProtocolError("", f"payload of {len(data)} bytes is over the limit of {max_bytes}")
    try:
        if isinstance(data, bytes | bytearray | memoryview):
            data = bytes(data).decode("utf-8")
        return json.loads(data, parse_constant=_reject_constant)
    except ProtocolError:
        raise
    except RecursionError:
        raise ProtocolError("", "JSON nested too deep") from None
    except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError, and an int of > 4300 digits
        raise ProtocolError("", f"not UTF-8 JSON: {exc}") from None


def _reject_constant(name: str) -> float:
    raise ProtocolError("", f"non-finite number {name} is not allowed")
