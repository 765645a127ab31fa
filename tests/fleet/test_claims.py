"""The pure claim scheme: rendezvous assignment and the exclusive hand-over (no Zenoh here).

A small discrete-time model of the liveliness bus delivers every token change to every other
tracker after a random delay below the settle time; the properties are checked at every step.
"""

from __future__ import annotations

import random
from collections import Counter

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.claims import (
    ClaimArbiter,
    ClaimOp,
    ClaimState,
    assignment,
    rendezvous_owner,
    rendezvous_weight,
)
from wire.keys import Keys

ROBOTS = [f"cart{i}" for i in range(1, 41)]


def test_weight_is_deterministic_and_spread() -> None:
    assert rendezvous_weight("cart1", "t1") == rendezvous_weight("cart1", "t1")
    assert rendezvous_weight("cart1", "t1") != rendezvous_weight("cart1", "t2")
    assert rendezvous_owner("cart1", []) is None
    counts = Counter(assignment([f"r{i}" for i in range(3000)], ["a", "b", "c"]).values())
    assert set(counts) == {"a", "b", "c"}
    assert all(800 <= n <= 1200 for n in counts.values()), counts  # ~1000 each


def test_join_moves_only_robots_to_the_new_tracker() -> None:
    robots = [f"r{i}" for i in range(2000)]
    before = assignment(robots, ["a", "b", "c"])
    after = assignment(robots, ["a", "b", "c", "d"])
    moved = [r for r in robots if before[r] != after[r]]
    assert all(after[r] == "d" for r in moved)
    assert 350 <= len(moved) <= 650  # about a quarter


def test_claim_keys_round_trip() -> None:
    keys = Keys("refcart")
    k = keys.claim("cart7", "trk-2")
    assert k == "refcart/claim/cart7/trk-2"
    assert keys.parse_claim(k) == ("cart7", "trk-2")
    assert keys.parse_claim("refcart/cart7/pose") is None
    assert Keys("other").parse_claim(k) is None
    assert keys.all_claims() == "refcart/claim/*/*"


def test_single_tracker_settles_then_owns() -> None:
    a = ClaimArbiter("a", settle=0.1)
    a.set_robots(["r1"])
    assert a.update(0.0) == []  # not synced: declares nothing
    a.mark_synced()
    acts = a.update(0.02)
    assert [(x.op, x.robot) for x in acts] == [(ClaimOp.DECLARE, "r1")]
    assert a.state("r1") is ClaimState.PENDING and not a.owns("r1")
    a.update(0.10)
    assert not a.owns("r1")
    a.update(0.14)
    assert a.owns("r1") and a.state("r1") is ClaimState.ACTIVE


def test_waits_for_an_existing_claim_to_go() -> None:
    b = ClaimArbiter("b", settle=0.1)
    b.set_robots(ROBOTS)
    b.tracker_up("a")
    b.mark_synced()
    mine = [r for r in ROBOTS if rendezvous_owner(r, ["a", "b"]) == "b"]
    r = mine[0]
    b.claim_up(r, "a")  # the old owner still holds it
    for k in range(20):
        b.update(k * 0.02)
        assert b.state(r) is ClaimState.IDLE
    b.claim_down(r, "a")
    acts = b.update(0.5)
    assert ClaimOp.DECLARE in {x.op for x in acts if x.robot == r}
    b.update(0.62)
    assert b.owns(r)


def test_rival_claim_silences_and_the_non_owner_withdraws() -> None:
    owner = rendezvous_owner("r1", ["a", "b"])
    other = "b" if owner == "a" else "a"
    o, n = ClaimArbiter(owner, settle=0.1), ClaimArbiter(other, settle=0.1)
    for arb in (o, n):
        arb.set_robots(["r1"])
        arb.mark_synced()
    # n does not see o yet: both declare
    o.update(0.0)
    n.update(0.0)
    assert n.state("r1") is ClaimState.PENDING
    # the views converge within the settle time
    o.tracker_up(other)
    o.claim_up("r1", other)
    n.tracker_up(owner)
    n.claim_up("r1", owner)
    assert [(x.op, x.robot) for x in n.update(0.05)] == [(ClaimOp.RELEASE, "r1")]
    o.update(0.05)
    assert not o.owns("r1") and not n.owns("r1")
    o.claim_down("r1", other)
    o.update(0.10)
    o.update(0.16)
    assert o.owns("r1") and not n.owns("r1")


def test_stall_drops_every_claim() -> None:
    a = ClaimArbiter("a", settle=0.0, stall_limit=0.3)
    a.set_robots(["r1", "r2"])
    a.mark_synced()
    a.update(0.0)
    a.update(0.02)
    assert a.owns("r1") and a.owns("r2")
    acts = a.update(1.0)  # 980 ms without a tick
    assert sorted((x.op, x.robot) for x in acts) == [(ClaimOp.RELEASE, "r1"), (ClaimOp.RELEASE, "r2")]
    assert not a.owns("r1") and a.fenced == 1
    a.update(1.02)
    assert not a.owns("r1")  # declared afresh, settling
    a.update(1.04)
    assert a.owns("r1")


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="settle"):
        ClaimArbiter("a", settle=float("nan"))
    with pytest.raises(ValueError, match="stall_limit"):
        ClaimArbiter("a", stall_limit=0.0)


# ------------------------------------------------------------------- bus model (property test)


class Bus:
    """Liveliness view of every tracker; each change reaches each other tracker after a delay."""

    def __init__(self, rng: random.Random, max_delay: float):
        self.rng = rng
        self.max_delay = max_delay
        self.arbs: dict[str, ClaimArbiter] = {}
        self.alive: set[str] = set()
        self.pending: list[tuple[float, int, str, tuple]] = []  # (due, order, to, event)
        self.last_due: dict[tuple[str, str], float] = {}  # per link FIFO, as a Zenoh session path
        self.order = 0

    def _broadcast(self, now: float, src: str, event: tuple) -> None:
        for t, arb in self.arbs.items():
            if t == src:
                _apply(arb, event)  # local view at once
            elif t in self.alive:
                due = max(now + self.rng.uniform(0.0, self.max_delay), self.last_due.get((src, t), 0.0))
                self.last_due[(src, t)] = due
                self.order += 1
                self.pending.append((due, self.order, t, event))

    def join(self, now: float, t: str, robots: list[str], sees: list[str] | None = None) -> None:
        arb = ClaimArbiter(t, settle=0.1)
        arb.set_robots(robots)
        # initial sync: the current tokens (as the liveliness query returns them)
        for o in (self.alive if sees is None else sees):
            arb.tracker_up(o)
            for r in self.arbs[o].held:
                arb.claim_up(r, o)
        arb.mark_synced()
        for o in self.alive - set(self.alive if sees is None else sees):  # learnt later, in order
            due = now + self.max_delay
            self.last_due[(o, t)] = due
            self.pending.append((due, 0, t, ("tracker_up", o)))
        self.arbs[t] = arb
        self.alive.add(t)
        self._broadcast(now, t, ("tracker_up", t))

    def crash(self, now: float, t: str) -> None:
        held = self.arbs[t].held
        self.alive.discard(t)
        self._broadcast(now, t, ("tracker_down", t))
        for r in held:
            self._broadcast(now, t, ("claim_down", r, t))

    def step(self, now: float) -> None:
        due = [p for p in self.pending if p[0] <= now]
        self.pending = [p for p in self.pending if p[0] > now]
        for _, _, to, ev in sorted(due):
            if to in self.alive:
                _apply(self.arbs[to], ev)
        for t in sorted(self.alive):
            for act in self.arbs[t].update(now):
                ev = ("claim_up" if act.op is ClaimOp.DECLARE else "claim_down", act.robot, t)
                self._broadcast(now, t, ev)

    def owners(self, robot: str) -> list[str]:
        return [t for t in self.alive if self.arbs[t].owns(robot)]


def _apply(arb: ClaimArbiter, ev: tuple) -> None:
    kind, *args = ev
    getattr(arb, kind)(*args)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**31), script=st.lists(st.tuples(st.sampled_from(["join", "join2", "crash"]),
                                                             st.floats(0.05, 1.5)), min_size=1, max_size=6))
def test_never_two_owners_and_always_one_eventually(seed: int, script: list[tuple[str, float]]) -> None:
    rng = random.Random(seed)
    robots = ROBOTS[:12]
    bus = Bus(rng, max_delay=0.05)  # propagation below the settle time (0.1 s)
    names = iter(f"t{i}" for i in range(100))
    dt = 0.02
    now = 0.0
    bus.join(now, next(names), robots)
    for op, wait in script:
        for _ in range(int(wait / dt)):
            now += dt
            bus.step(now)
            for r in robots:
                assert len(bus.owners(r)) <= 1, (r, bus.owners(r), now)
        if op == "join2":  # two trackers start within the propagation delay: neither sees the other
            first = next(names)
            bus.join(now, first, robots)
            bus.join(now, next(names), robots, sees=sorted(bus.alive - {first}))
        elif op == "join" or len(bus.alive) == 1:
            bus.join(now, next(names), robots)
        else:
            bus.crash(now, rng.choice(sorted(bus.alive)))
    for _ in range(int(0.5 / dt)):  # quiet period: every robot gets exactly its desired owner
        now += dt
        bus.step(now)
        for r in robots:
            assert len(bus.owners(r)) <= 1
    for r in robots:
        assert bus.owners(r) == [rendezvous_owner(r, bus.alive)], r
