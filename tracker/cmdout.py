"""The tracker's command output: per-robot commands and one command batch per sim, each tick.

:class:`CommandOut` publishes the commands the core computed (``slots.cmd_v``/``cmd_w``): the carts
whose poses come in a sim's batches (:meth:`tracker.ingest.PoseIntake.route`) get one
:class:`wire.batch.CmdBatch` per sim on ``P/batch/<sim>/cmd``, the others their own JSON command on
``P/<robot>/cmd`` (:func:`tracker.payloads.command_payloads`), each with the claim epoch the ownership
policy gives (:meth:`tracker.ownership.Ownership.cmd_epochs`).  A cart's per-robot publisher is asked
for on its first per-robot command; until it exists the command goes out through ``session.put`` with
the same QoS.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from control import kinematics as kin
from tracker.core import TrackerCore
from tracker.ingest import PoseIntake
from tracker.payloads import command_payloads
from wire.batch import CMD_DTYPE, BatchEncoder
from wire.codecs import CmdEncoder
from wire.errors import ProtocolError
from wire.keys import Keys

__all__ = ["CommandOut"]

log = logging.getLogger("refcart.tracker")

_ENCODER_CACHE = 64  # [-] command-batch encoders kept (one per sim and set of driven carts)


class CommandOut:
    """Command publishing of a tracker node (called from its loop thread).

    Parameters
    ----------
    session : zenoh.Session
    keys : Keys
    core : TrackerCore
        Its slot table (commands, ``seq``), robots, params and ownership policy are read.
    intake : PoseIntake
        Which sim serves each cart.
    declare : callable
        ``declare(session, key, kind) -> publisher`` (:func:`session.zconf.declare_publisher`).
    put_opts : dict
        ``session.put`` options of a command before its publisher exists.
    ask : callable
        ``ask(slot, robot)``: have slot's per-robot publisher declared (off the loop thread), then
        handed to :attr:`pubs`.
    """

    def __init__(self, session: Any, keys: Keys, core: TrackerCore, intake: PoseIntake,
                 declare: Callable[..., Any], put_opts: dict[str, Any], ask: Callable[[int, str], None]):
        self.session = session
        self.keys = keys
        self.core = core
        self.policy = core.policy
        self.intake = intake
        self._declare = declare
        self._put_opts = put_opts
        self._ask = ask
        self._encoder = CmdEncoder(core.p.tracker_id)
        self.pubs: dict[int, Any] = {}  # slot -> its per-robot cmd publisher (declared by the node's worker)
        self._asked: set[int] = set()  # slots whose cmd publisher was requested
        self.batch_pubs: dict[str, Any] = {}  # sim -> publisher of its command batches
        self._encoders: dict[tuple[str, bytes], BatchEncoder] = {}
        self._encoders_version = 0  # [-] the slot table's version the encoders' id tables are of

    def send(self, send: np.ndarray, now: float) -> None:
        """Publish the commands of slots ``send`` (shape (M,)) held in the slot table at ``now`` [s]."""
        sim = self.intake.route(send, time.monotonic())
        batched = sim >= 0
        if batched.any():
            self._send_batches(send[batched], sim[batched], now)
            send = send[~batched]
            if not send.size:
                return
        try:
            payloads = command_payloads(self.core, send, now, self._encoder, self.policy.cmd_epochs(send))
        except ProtocolError as exc:  # cannot happen with finite limits; never a crashed loop
            log.error("commands not published: %s", exc)
            return
        pubs, asked = self.pubs, self._asked
        for i, payload in zip(send.tolist(), payloads, strict=True):
            pub = pubs.get(i)
            if pub is not None:
                pub.put(payload)
            else:
                self.session.put(self.keys.cmd(self.core.robots[i]), payload, **self._put_opts)
                if i not in asked:  # batch-served carts never need one: declared on first use
                    asked.add(i)
                    self._ask(i, self.core.robots[i])

    def _send_batches(self, send: np.ndarray, sim: np.ndarray, now: float) -> None:
        """One :class:`wire.batch.CmdBatch` per sim: slots ``send`` (shape (M,)), ``sim`` their sims."""
        s, p = self.core.slots, self.core.p
        v, w = s.cmd_v[send], s.cmd_w[send]
        finite = np.isfinite(v) & np.isfinite(w)
        v, w = np.where(finite, v, 0.0), np.where(finite, w, 0.0)
        q_r, q_l = kin.wheels_from_twist(v, w, p.wheel_radius, p.half_axle)
        epoch = self.policy.cmd_epochs(send)  # the claim epochs of a fleet tracker (0 in a batch: none)
        rec = np.empty(send.size, CMD_DTYPE)
        rec["t"], rec["seq"], rec["v"], rec["omega"] = now, s.seq[send], v, w
        rec["epoch"] = 0 if epoch is None else np.maximum(np.asarray(epoch, dtype=np.int64), 0)
        rec["wheel_right"], rec["wheel_left"] = q_r, q_l
        if self._encoders_version != self.core.slots.version:  # slots changed hands: other ids
            self._encoders.clear()
            self._encoders_version = self.core.slots.version
        order = np.argsort(sim, kind="stable")
        sims = sim[order]
        cuts = np.flatnonzero(np.diff(sims)) + 1
        for part in np.split(order, cuts):
            name = self.intake.sims[int(sim[part[0]])]
            slots = send[part]
            enc_key = (name, slots.tobytes())
            enc = self._encoders.get(enc_key)
            try:
                if enc is None:
                    if len(self._encoders) >= _ENCODER_CACHE:
                        self._encoders.clear()
                    enc = self._encoders[enc_key] = BatchEncoder(
                        "cmd", self.core.p.tracker_id, [self.core.robots[i] for i in slots.tolist()])
                pub = self.batch_pubs.get(name)
                if pub is None:
                    pub = self.batch_pubs[name] = self._declare(self.session, self.keys.batch(name, "cmd"),
                                                                "cmd")
                pub.put(enc.encode(rec[part]))
            except ProtocolError as exc:  # cannot happen with finite limits; never a crashed loop
                log.error("command batch to %s not published: %s", name, exc)

    def release(self, i: int) -> list[Any]:
        """Slot ``i`` was given back: forget its per-robot publisher; returns it to undeclare (if any)."""
        self._asked.discard(i)
        pub = self.pubs.pop(i, None)
        return [] if pub is None else [pub]

    def entities(self) -> list[Any]:
        """Every publisher declared (undeclared by the node on close)."""
        return [*self.batch_pubs.values(), *self.pubs.values()]
