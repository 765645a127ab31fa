"""Hot-path codecs of the per-robot keys: pose decode, command and telemetry encode, no dataclass.

The tracker decodes every pose and encodes a command for every driven cart at every tick; the
dataclasses of :mod:`wire.payloads` (validation by field, ``asdict``) cost several times more.
These functions produce and accept the same payloads:

- :func:`decode_pose` returns the six numbers :meth:`wire.payloads.Pose.decode` would hold, as
  floats, and raises :class:`ProtocolError` where it raises.  One difference, on the schema's side:
  ``"v": null`` / ``"omega": null`` are refused (the schema says number) where ``Pose.from_dict``
  reads them as 0.  A number too large for a float (a 400-digit integer) is a ProtocolError.
- :func:`decode_cmd` reads the fields of a command a robot obeys (the sim's decoder).
- Both are typed :mod:`msgspec` decoders behind a size cap (``MAX_POSE_BYTES``, ``MAX_CMD_BYTES``):
  no recursion into known fields, no overflow, a RecursionError from a deeply nested unknown field
  is a ProtocolError too.  About 0.25 µs a pose, ten times ``json.loads``.
- :class:`CmdEncoder` writes the JSON that :meth:`wire.payloads.Cmd.encode` writes (same keys, same
  order, the same ``repr`` of each float), from arrays, with the goal id's JSON cached by the caller
  (:func:`goal_id_json`).  A non-finite number raises :class:`ProtocolError`: nothing is encoded.
- :func:`encode_telemetry` (and :func:`telemetry_json`, numbers checked by the caller) writes the
  JSON values :meth:`wire.payloads.Telemetry.encode` writes, from
  plain values, with :mod:`msgspec` (five times faster; the same numbers, not byte for byte: msgspec
  writes ``1e-05`` as ``0.00001``); a non-finite number is refused before encoding.

``tests/wire/test_codecs.py`` holds them equal to the dataclass codecs and valid against the JSON
Schemas.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import msgspec
import numpy as np
from numpy.typing import ArrayLike

from wire.errors import ProtocolError

__all__ = ["MAX_CMD_BYTES", "MAX_POSE_BYTES", "POSE_FIELDS", "CmdEncoder", "CmdMsg", "decode_cmd",
           "decode_pose", "encode_telemetry", "goal_id_json", "telemetry_json"]

#: the numbers of a pose, in the order :func:`decode_pose` returns them
POSE_FIELDS = ("t", "x", "y", "theta", "v", "omega")
MAX_POSE_BYTES = 4096  # [bytes] a pose is ~150 bytes; anything larger is refused unread
MAX_CMD_BYTES = 4096  # [bytes] a command is ~250 bytes
_ENCODE = msgspec.json.Encoder().encode


class _PoseMsg(msgspec.Struct):
    """The numbers of a pose payload (typed decode: no recursion into the known fields, no overflow)."""

    t: float  # [s] UNIX stamp
    x: float  # [m]
    y: float  # [m]
    theta: float  # [rad]
    v: float = 0.0  # [m/s]
    omega: float = 0.0  # [rad/s]


class CmdMsg(msgspec.Struct, frozen=True):
    """The fields of a ``cmd`` payload a base driver reads (see :func:`decode_cmd`)."""

    t: float  # [s] UNIX stamp at which the command was computed
    wheel_right: float  # [rad/s] q1'
    wheel_left: float  # [rad/s] q2'
    seq: int = 0  # [-] per-robot sequence number
    tracker: str = ""  # [-] sending tracker ("" when absent)
    goal_id: str | None = None  # [-]
    v: float = 0.0  # [m/s]
    omega: float = 0.0  # [rad/s]
    epoch: int | None = None  # [-] claim epoch (fencing), None when absent


_POSE_DECODER = msgspec.json.Decoder(_PoseMsg)
_CMD_DECODER = msgspec.json.Decoder(CmdMsg)


def _field_of(message: str) -> str:
    """The field a msgspec validation message names (``... - at `$.x```, ``missing required field `t```)."""
    if "$." in message:
        return message.rpartition("$.")[2].rstrip("`").split("[")[0].split(".")[0]
    if "required field `" in message:
        return message.rpartition("required field `")[2].rstrip("`")
    return ""


def _typed(decoder: msgspec.json.Decoder, data: bytes | str, cap: int, what: str):
    if len(data) > cap:
        raise ProtocolError("", f"{what} of {len(data)} bytes is over the limit of {cap}")
    try:
        return decoder.decode(data)
    except msgspec.ValidationError as exc:
        raise ProtocolError(_field_of(str(exc)), str(exc)) from None
    except (msgspec.DecodeError, RecursionError, UnicodeDecodeError) as exc:
        raise ProtocolError("", f"not UTF-8 JSON: {exc}") from None


def _check_finite(vals, names) -> None:
    for k, v in zip(names, vals, strict=True):
        if not math.isfinite(v):
            raise ProtocolError(k, "must be a finite number")


def decode_pose(data: bytes | str) -> tuple[float, float, float, float, float, float]:
    """``(t [s], x [m], y [m], theta [rad], v [m/s], omega [rad/s])`` of a pose payload.

    ``v`` and ``omega`` default to 0 when absent.  Decoded by a typed :mod:`msgspec` decoder after
    a size check (:data:`MAX_POSE_BYTES`): hostile input (huge or deeply nested) is a ProtocolError.

    Raises
    ------
    ProtocolError
        Too large, not UTF-8 JSON, not an object, a required field missing, or a value that is not a
        finite number (booleans and null are not numbers).
    """
    m = _typed(_POSE_DECODER, data, MAX_POSE_BYTES, "pose")
    out = (m.t, m.x, m.y, m.theta, m.v, m.omega)
    _check_finite(out, POSE_FIELDS)
    return out


def decode_cmd(data: bytes | str) -> CmdMsg:
    """The fields of a ``cmd`` payload a robot obeys, checked (typed :mod:`msgspec` decode).

    ``t``, ``wheel_right`` and ``wheel_left`` are required and finite; the others default when
    absent (:class:`wire.payloads.Cmd` is the full validation).  Size cap :data:`MAX_CMD_BYTES`.

    Raises
    ------
    ProtocolError
        Too large, not JSON, a wrong type, a number out of range or not finite, a negative ``seq``.
    """
    m = _typed(_CMD_DECODER, data, MAX_CMD_BYTES, "cmd")
    _check_finite((m.t, m.wheel_right, m.wheel_left, m.v, m.omega),
                  ("t", "wheel_right", "wheel_left", "v", "omega"))
    if m.seq < 0:
        raise ProtocolError("seq", "must be a non-negative integer")
    if m.epoch is not None and m.epoch < 0:
        raise ProtocolError("epoch", "must be a non-negative integer")
    return m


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
                    wheel_right: ArrayLike, wheel_left: ArrayLike,
                    epoch: ArrayLike | None = None) -> list[bytes]:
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
        epoch : array_like of int, shape (M,), optional
            [-] claim epoch of each command (>= 0; a negative entry is written as null);
            None: null for every command (not a fleet command).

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
        if epoch is None:
            eps = ["null"] * seq.size
        else:
            ep = np.asarray(epoch, dtype=np.int64).reshape(seq.shape)
            eps = [str(x) if x >= 0 else "null" for x in ep.tolist()]
        head = f'{{"t":{t!r},"seq":'
        tid = self._tid
        vs, ws, qr, ql = (col.tolist() for col in cols)
        return [(f'{head}{k},"tracker":{tid},"goal_id":{g},"v":{a!r},"omega":{b!r},'
                 f'"wheel_right":{c!r},"wheel_left":{e!r},"epoch":{p}}}').encode()
                for k, g, a, b, c, e, p in zip(seq.tolist(), goal_json, vs, ws, qr, ql, eps, strict=True)]

    def encode(self, t: float, seq: int, goal_id: str | None, v: float, omega: float, wheel_right: float,
               wheel_left: float, epoch: int | None = None) -> bytes:
        """One payload (see :meth:`encode_many`; ``epoch`` None: null)."""
        return self.encode_many(t, [seq], [goal_id_json(goal_id)], [v], [omega], [wheel_right],
                                [wheel_left], None if epoch is None else [epoch])[0]


def encode_telemetry(t: float, robot: str, tracker: str, goal_id: str | None, state: str,
                     pose: Sequence[float], reference: Sequence[float] | None, error: Sequence[float] | None,
                     cmd: Sequence[float], progress: dict | None, held: dict | None = None) -> bytes:
    """The ``telemetry`` payload (fields as :class:`wire.payloads.Telemetry`, units there).

    Raises
    ------
    ProtocolError
        A non-finite number somewhere (nothing is encoded).
    """
    d = {"t": t, "robot": robot, "tracker": tracker, "goal_id": goal_id, "state": state,
         "pose": list(pose), "reference": None if reference is None else list(reference),
         "error": None if error is None else list(error), "cmd": list(cmd), "progress": progress,
         "held": held}
    nums = [t, *pose, *cmd, *(reference or ()), *(error or ())]
    for extra in (progress, held):
        if extra:
            nums.extend(v for v in extra.values() if type(v) is float or type(v) is int)
    try:
        ok = all(map(math.isfinite, nums))
    except (TypeError, OverflowError):
        ok = False
    if not ok:  # msgspec would write NaN as null: refused here, nothing encoded
        raise ProtocolError("", "non-finite number in payload")
    return _ENCODE(d)


def telemetry_json(d: dict) -> bytes:
    """The ``telemetry`` payload of ``d`` (the dict :func:`encode_telemetry` builds), numbers already
    checked finite by the caller (``tracker.payloads.telemetry_frame`` checks a whole frame at once)."""
    return _ENCODE(d)
