"""Hot-path codecs of the per-robot keys: pose decode, command and telemetry encode, no dataclass.

The tracker decodes every pose and encodes a command for every driven cart at every tick; the
dataclasses of :mod:`wire.protocol` (validation by field, ``asdict``) cost several times more.
These functions produce and accept the same payloads:

- :func:`decode_pose` returns the six numbers :meth:`wire.protocol.Pose.decode` would hold, as
  floats, and raises :class:`ProtocolError` where it raises.  One difference, on the schema's side:
  ``"v": null`` / ``"omega": null`` are refused (the schema says number) where ``Pose.from_dict``
  reads them as 0.  A number too large for a float (a 400-digit integer) is a ProtocolError.
- :class:`CmdEncoder` writes the JSON that :meth:`wire.protocol.Cmd.encode` writes (same keys, same
  order, the same ``repr`` of each float), from arrays, with the goal id's JSON cached by the caller
  (:func:`goal_id_json`).  A non-finite number raises :class:`ProtocolError`: nothing is encoded.
- :func:`encode_telemetry` is :meth:`wire.protocol.Telemetry.encode` from plain values.

``tests/wire/test_codecs.py`` holds them equal to the dataclass codecs and valid against the JSON
Schemas.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from wire.errors import ProtocolError

__all__ = ["POSE_FIELDS", "CmdEncoder", "decode_pose", "encode_telemetry", "goal_id_json"]

#: the numbers of a pose, in the order :func:`decode_pose` returns them
POSE_FIELDS = ("t", "x", "y", "theta", "v", "omega")
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def decode_pose(data: bytes | str) -> tuple[float, float, float, float, float, float]:
    """``(t [s], x [m], y [m], theta [rad], v [m/s], omega [rad/s])`` of a pose payload.

    ``v`` and ``omega`` default to 0 when absent.

    Raises
    ------
    ProtocolError
        Not UTF-8 JSON, not an object, a required field missing, or a value that is not a finite
        number (booleans and null are not numbers).
    """
    try:
        d = json.loads(data.decode() if isinstance(data, bytes) else data)  # str: no encoding detection
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:  # RecursionError: too deep
        raise ProtocolError("", f"not UTF-8 JSON: {exc}") from None
    if type(d) is not dict:
        raise ProtocolError("", "pose must be a JSON object")
    try:
        vals = (d["t"], d["x"], d["y"], d["theta"], d.get("v", 0.0), d.get("omega", 0.0))
    except KeyError as exc:
        raise ProtocolError(exc.args[0], "is required") from None
    out = []
    for k, v in zip(POSE_FIELDS, vals, strict=True):
        tv = type(v)
        if tv is int:  # bool is not int here (type is bool)
            try:
                v = float(v)
            except OverflowError:
                raise ProtocolError(k, "must be a finite number") from None
        elif tv is not float or not math.isfinite(v):
            raise ProtocolError(k, "must be a finite number")
        out.append(v)
    return tuple(out)  # type: ignore[return-value]


def goal_id_json(goal_id: str | None) -> str:
    """The JSON of a goal id (``"null"`` for None), cached per goal by the encoder's caller."""
    return json.dumps(goal_id)


class CmdEncoder:
    """Encode ``cmd`` payloads of one tracker.

    Parameters
    ----------
    tracker_id : str
        The sending tracker (its JSON is computed once).
    """

    def __init__(self, tracker_id: str):
        self.tracker_id = tracker_id
        self._tid = json.dumps(tracker_id)

    def encode_many(self, t: float, seq: ArrayLike, goal_json: Sequence[str], v: ArrayLike, omega: ArrayLike,
                    wheel_right: ArrayLike, wheel_left: ArrayLike) -> list[bytes]:
        """One payload per command, all stamped ``t`` [s].

        Parameters
        ----------
        t : float
            [s] UNIX stamp.
        seq : array_like of int, shape (M,)
            Sequence numbers (>= 0).
        goal_json : sequence of str, length M
            :func:`goal_id_json` of each command's goal id.
        v, omega, wheel_right, wheel_left : array_like, shape (M,)
            [m/s], [rad/s], [rad/s], [rad/s].

        Raises
        ------
        ProtocolError
            A non-finite number, or a negative sequence number (nothing is encoded).
        """
        t = float(t)
        cols = [np.asarray(a, dtype=float) for a in (v, omega, wheel_right, wheel_left)]
        seq = np.asarray(seq, dtype=np.int64)
        if not math.isfinite(t):
            raise ProtocolError("t", "must be finite")
        for name, a in zip(("v", "omega", "wheel_right", "wheel_left"), cols, strict=True):
            if not np.isfinite(a).all():
                raise ProtocolError(name, "must be finite")
        if seq.size and seq.min() < 0:
            raise ProtocolError("seq", "must be a non-negative integer")
        head = f'{{"t":{t!r},"seq":'
        tid = self._tid
        vs, ws, qr, ql = (col.tolist() for col in cols)
        return [(f'{head}{k},"tracker":{tid},"goal_id":{g},"v":{a!r},"omega":{b!r},'
                 f'"wheel_right":{c!r},"wheel_left":{e!r}}}').encode()
                for k, g, a, b, c, e in zip(seq.tolist(), goal_json, vs, ws, qr, ql, strict=True)]

    def encode(self, t: float, seq: int, goal_id: str | None, v: float, omega: float, wheel_right: float,
               wheel_left: float) -> bytes:
        """One payload (see :meth:`encode_many`)."""
        return self.encode_many(t, [seq], [goal_id_json(goal_id)], [v], [omega], [wheel_right],
                                [wheel_left])[0]


def encode_telemetry(t: float, robot: str, tracker: str, goal_id: str | None, state: str,
                     pose: Sequence[float], reference: Sequence[float] | None, error: Sequence[float] | None,
                     cmd: Sequence[float], progress: dict | None) -> bytes:
    """The ``telemetry`` payload (fields as :class:`wire.protocol.Telemetry`, units there).

    Raises
    ------
    ProtocolError
        A non-finite number somewhere (nothing is encoded).
    """
    d = {"t": t, "robot": robot, "tracker": tracker, "goal_id": goal_id, "state": state,
         "pose": list(pose), "reference": None if reference is None else list(reference),
         "error": None if error is None else list(error), "cmd": list(cmd), "progress": progress}
    try:
        return _JSON.encode(d).encode()
    except ValueError as exc:
        raise ProtocolError("", f"non-finite number in payload: {exc}") from None
