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

from tracker.fleet.claims import (
    ClaimArbiter,
    ClaimOp,
    ClaimState,
    assignment,
    rendezvous_owner,
    rendezvous_weight,
)
from wire.errors import ProtocolError
from wire.keys import Keys

pytestmark = pytest.mark.system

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
    first = o.epoch("r1")
    acts = o.update(0.10)  # contested while held: a fresh epoch, then settle again
    assert [(x.op, x.robot) for x in acts] == [(ClaimOp.EPOCH, "r1")] and acts[0].epoch > first
    o.update(0.16)
    assert not o.owns("r1")
    o.update(0.21)
    assert o.owns("r1") and not n.owns("r1") and o.epoch("r1") == acts[0].epoch


def test_stall_drops_every_claim() -> None:
    a = ClaimArbiter("a", settle=0.0, stall_limit=0.3)
    a.set_robots(["r1", "r2"])
    a.mark_synced()
    a.update(0.0)
    a.update(0.02)
    assert a.owns("r1") and a.owns("r2")
    acts = a.update(1.0)  # 980 ms without a tick
    assert sorted((x.op, x.robot) for x in acts) == [(ClaimOp.RELEASE, "r1"), (ClaimOp.RELEASE, "r2")]
    assert not a.owns("r1") and a.fenced == 1 and a.stalls == 1
    assert a.update(1.02) == [] and a.update(2.0) == []  # nothing declared before the re-sync
    assert not a.held
    a.mark_synced()  # the fleet's view re-read (tracker.fleet.member)
    assert [x.op for x in a.update(2.02)] == [ClaimOp.DECLARE, ClaimOp.DECLARE]
    assert not a.owns("r1")  # declared afresh, settling
    a.update(2.04)
    assert a.owns("r1")


def test_stall_without_claims_still_waits_for_a_re_sync() -> None:
    """A standby that stalled may have missed references as well: it claims nothing before a re-sync."""
    a = ClaimArbiter("a", settle=0.0, stall_limit=0.3)
    a.set_robots(["r1"], eligible=[])  # no fresh pose yet: nothing claimed
    a.mark_synced()
    a.update(0.0)
    assert a.update(1.0) == [] and a.stalls == 1 and a.fenced == 0 and not a.synced
    a.set_robots(["r1"])
    assert a.update(1.02) == [] and not a.held
    a.mark_synced()
    assert [x.op for x in a.update(1.04)] == [ClaimOp.DECLARE]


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
        self.now = 0.0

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
        # [ms] clocks apart by up to 80 ms, below the settle time (100 ms) that separates two commanding
        # claims of a robot: the documented bound when a claimer never saw the previous claim's record
        # (test_partition_survivor_outranks_the_stale_claim has clocks 3 s apart, with the record seen)
        skew = self.rng.randint(-40, 40)
        arb = ClaimArbiter(t, settle=0.1, clock_ms=lambda: int(1000 * self.now) + skew)
        arb.set_robots(robots)
        # initial sync: the current tokens (as the liveliness query returns them)
        for o in (self.alive if sees is None else sees):
            arb.tracker_up(o)
            for r in self.arbs[o].held:
                arb.claim_up(r, o)
                arb.epoch_seen(r, self.arbs[o].epoch(r))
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
        self.now = now
        due = [p for p in self.pending if p[0] <= now]
        self.pending = [p for p in self.pending if p[0] > now]
        for _, _, to, ev in sorted(due):
            if to in self.alive:
                _apply(self.arbs[to], ev)
        for t in sorted(self.alive):
            for act in self.arbs[t].update(now):
                if act.op is not ClaimOp.EPOCH:
                    ev = ("claim_up" if act.op is ClaimOp.DECLARE else "claim_down", act.robot, t)
                    self._broadcast(now, t, ev)
                if act.op is not ClaimOp.RELEASE:
                    self._broadcast(now, t, ("epoch_seen", act.robot, act.epoch))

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
    driving: dict[str, tuple[str, int]] = {}  # robot -> (tracker, epoch) of its commands so far

    def check_epochs() -> None:  # a robot's commands: a new driver always comes with a newer epoch
        for r in robots:
            for t in bus.owners(r):
                e = bus.arbs[t].epoch(r)
                prev = driving.get(r)
                assert prev is None or e > prev[1] or (t, e) == prev, (r, prev, (t, e))
                driving[r] = (t, e)

    for op, wait in script:
        for _ in range(int(wait / dt)):
            now += dt
            bus.step(now)
            for r in robots:
                assert len(bus.owners(r)) <= 1, (r, bus.owners(r), now)
            check_epochs()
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


# ------------------------------------------------------------------------------------ epochs


def test_epoch_is_a_hybrid_clock() -> None:
    clock = [1_000]
    a = ClaimArbiter("a", clock_ms=lambda: clock[0])
    assert a.next_epoch("r1") == 1_000  # nothing seen: the wall clock [ms]
    a.epoch_seen("r1", 5_000)  # a claim made elsewhere by a clock ahead of this one
    assert a.next_epoch("r1") == 5_001
    clock[0] = 9_000
    assert a.next_epoch("r1") == 9_000 and a.next_epoch("r2") == 9_000
    a.epoch_seen("r1", 10)  # an older record changes nothing
    assert a.next_epoch("r1") == 9_000


def test_partition_survivor_outranks_the_stale_claim() -> None:
    """A holds r1; cut off, B takes r1 over; when the link returns A claims afresh above B's epoch."""
    clock = [0]
    tick = iter(range(10_000))
    owner = rendezvous_owner("r1", ["a", "b"])
    other = "b" if owner == "a" else "a"
    a = ClaimArbiter(owner, settle=0.1, clock_ms=lambda: clock[0])
    b = ClaimArbiter(other, settle=0.1, clock_ms=lambda: clock[0] - 3_000)  # b's clock 3 s behind
    for arb in (a, b):
        arb.set_robots(["r1"])
        arb.mark_synced()
        arb.tracker_up(a.tracker_id)
        arb.tracker_up(b.tracker_id)

    def run(until: float) -> None:
        while (t := next(tick) * 0.02) < until:
            clock[0] = int(1000 * t) + 100_000
            a.update(t)
            b.update(t)

    run(0.2)
    assert a.owns("r1")
    e_a = a.epoch("r1")
    b.claim_up("r1", a.tracker_id)
    b.epoch_seen("r1", e_a)
    # partition: b sees a go (lease expired); a sees nothing change
    b.tracker_down(a.tracker_id)
    b.claim_down("r1", a.tracker_id)
    run(0.5)
    assert b.owns("r1") and a.owns("r1")  # a stale owner on the other side: the robot fences it
    e_b = b.epoch("r1")
    assert e_b > e_a  # b's clock is behind, the record it saw keeps the epoch growing
    # the link returns: each sees the other's member token, claim and record
    a.claim_up("r1", b.tracker_id)
    a.epoch_seen("r1", e_b)
    b.tracker_up(a.tracker_id)
    b.claim_up("r1", a.tracker_id)
    b.epoch_seen("r1", e_a)
    acts = b.update(0.52)
    assert [(x.op, x.robot) for x in acts] == [(ClaimOp.RELEASE, "r1")] and not b.owns("r1")
    a.update(0.52)
    assert not a.owns("r1")  # contested: silent
    a.claim_down("r1", b.tracker_id)
    acts = a.update(0.54)
    assert [x.op for x in acts] == [ClaimOp.EPOCH] and acts[0].epoch > e_b
    a.update(0.60)
    assert not a.owns("r1")
    a.update(0.66)
    assert a.owns("r1") and a.epoch("r1") > e_b > e_a


def test_unreachable_robot_is_released_then_claimed_with_a_newer_epoch() -> None:
    clock = [1_000]
    a = ClaimArbiter("a", settle=0.1, clock_ms=lambda: clock[0])
    a.mark_synced()
    a.set_robots(["r1"])
    a.update(0.0)
    a.update(0.1)
    assert a.owns("r1") and a.epoch("r1") == 1_000
    a.set_robots(["r1"], eligible=[], unreachable=["r1"])  # no pose for long
    assert [(x.op, x.robot) for x in a.update(0.12)] == [(ClaimOp.RELEASE, "r1")]
    assert not a.owns("r1") and a.epoch("r1") is None
    a.set_robots(["r1"], eligible=[])  # not long enough to drop, not fresh enough to claim
    assert a.update(0.14) == []
    a.set_robots(["r1"])
    acts = a.update(0.16)
    assert [x.op for x in acts] == [ClaimOp.DECLARE] and acts[0].epoch == 1_001  # same ms: still newer


def test_claim_epoch_keys_round_trip() -> None:
    keys = Keys("refcart")
    k = keys.claim_epoch("cart7", "trk-2", 1765632000123)
    assert k == "refcart/fleet/epoch/cart7/trk-2/1765632000123"
    assert keys.parse_claim_epoch(k) == ("cart7", "trk-2", 1765632000123)
    for bad in ("refcart/fleet/epoch/cart7/trk-2/-1", "refcart/fleet/epoch/cart7/trk-2/x",
                "refcart/fleet/epoch/cart7/1", "refcart/claim/cart7/trk-2",
                "refcart/fleet/epoch/cart7/trk-2/\u0663"):
        assert keys.parse_claim_epoch(bad) is None, bad
    with pytest.raises(ProtocolError):
        keys.claim_epoch("cart7", "t", -1)
    assert keys.all_claim_epochs() == "refcart/fleet/epoch/*/*/*"
    assert keys.goals("trk-2") == "refcart/tracker/trk-2/goals" and keys.goals() == "refcart/tracker/*/goals"
