"""Near-time-optimal timing (planner.timing.topp) against a time-optimal lower bound computed here, and the
time-counting default reversing mode (quickest)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner.api import plan
from planner.limits import Limits
from planner.paths.cost import CostModel, Reversing, reverse_length
from planner.reference.cc import CCTrajectory
from planner.smoothing.certified import verify
from planner.smoothing.clothoid import Piece, rests
from planner.timing.piece import time_pieces

pytestmark = pytest.mark.unit

#: The benchmark's limits [m/s, m/s^2, m/s^3, rad/s, rad/s^2].
LIMITS = Limits(v_max=1.0, a_max=0.5, j_max=1.0, omega_max=1.2, alpha_max=1.5)
#: [s] what jerk limiting may add: the ramp time 2 a_max / j_max
ALLOWANCE = 2.0 * LIMITS.a_max / LIMITS.j_max
#: A curvature-continuous path the planner made on examples/maps/obstacles-16x12.json (one run, 41 pieces).
PATH = json.loads((Path(__file__).parent / "obstacles_path.json").read_text())


def _pieces() -> list[Piece]:
    return [Piece(k, s, int(d), ln) for k, s, d, ln in PATH["pieces"]]


def lower_bound(pieces: list[Piece], limits: Limits, ds: float = 0.005) -> float:
    """[s] the time-optimal duration along the pieces under v, omega, a, alpha (no jerk bound), by a
    sequential forward-backward pass with the acceleration bounds taken at the current speed on a fine grid
    (independent of the vectorised pass under test; it rounds in the optimistic direction: the curvature
    at a grid node, the bounds at the speed the step starts from)."""
    total = 0.0
    cuts = [i + 1 for i in rests(pieces)]
    for a, b in zip([0, *cuts], [*cuts, len(pieces)], strict=True):
        run = pieces[a:b]
        kap, sh = [], []
        for p in run:
            n = max(2, math.ceil(p.length / ds))
            s = np.linspace(0.0, p.length, n, endpoint=False)
            kap.extend(p.kappa + p.sharpness * s)
            sh.extend([p.sharpness] * n)
        kap.append(run[-1].kappa_end)
        sh.append(run[-1].sharpness)
        h = sum(p.length for p in run) / (len(kap) - 1)
        x_lim = [min(limits.v_max**2, (limits.omega_max / abs(k)) ** 2 if k else math.inf,
                     limits.alpha_max / abs(g) if g else math.inf) for k, g in zip(kap, sh, strict=True)]

        def acc(i, x, sign, kap=kap, sh=sh):
            # the largest s_ddot of this sign with |sh x + kappa s_ddot| <= alpha_max
            k, g = kap[i], sh[i]
            best = limits.a_max
            if k:
                best = min(best, (limits.alpha_max - sign * math.copysign(1.0, k) * g * x) / abs(k))
            return max(best, 0.0)

        fwd = [0.0] * len(kap)
        for i in range(len(kap) - 1):
            fwd[i + 1] = min(x_lim[i + 1], fwd[i] + 2.0 * h * acc(i, fwd[i], 1.0))
        x = fwd[:]
        x[-1] = 0.0
        for i in range(len(kap) - 2, -1, -1):
            x[i] = min(x[i], x[i + 1] + 2.0 * h * acc(i + 1, x[i + 1], -1.0))
        u = np.sqrt(np.maximum(x, 0.0))
        total += float(np.sum(2.0 * h / np.maximum(u[:-1] + u[1:], 1e-12)))
    return total


def test_timing_is_within_ten_percent_of_time_optimal_plus_the_ramp_time():
    pieces = _pieces()
    profiles = time_pieces(pieces, LIMITS)
    ref = CCTrajectory(PATH["start"], PATH["goal"], pieces, profiles, LIMITS, PATH["rho"])
    bound = lower_bound(pieces, LIMITS)
    # positive control: the bound is a real lower bound, the time at v_max alone is below it
    assert ref.length / LIMITS.v_max < bound < ref.duration
    assert ref.duration / (bound + ALLOWANCE) <= 1.10
    verify(ref, LIMITS)  # every sample within the bounds, v_r and omega_r continuous


def test_every_sample_within_bounds_and_acceleration_and_theta_ddot_continuous():
    pieces = _pieces()
    ref = CCTrajectory(PATH["start"], PATH["goal"], pieces, time_pieces(pieces, LIMITS), LIMITS,
                       PATH["rho"])
    dt = 1e-3
    t = np.arange(0.0, ref.duration, dt)
    v, omega, a, alpha = ref.rates(t)
    for vals, lim in ((v, LIMITS.v_max), (omega, LIMITS.omega_max), (a, LIMITS.a_max),
                      (alpha, LIMITS.alpha_max)):
        assert float(np.max(np.abs(vals))) <= lim * (1 + 1e-6)
    # v_r_dot continuous: between samples it changes by at most j_max dt (the jerk bound)
    assert float(np.max(np.abs(np.diff(a)))) <= LIMITS.j_max * dt * (1 + 1e-6) + 1e-9
    # theta_ddot_r jumps only where the sharpness does (a clothoid's ends): elsewhere it changes by at
    # most (|d sharpness v^2 / dt| + |d kappa a / dt|) dt, bounded by the limits
    ends = np.cumsum([p.length for p in pieces])
    s = ref.arc_length(t)
    near_end = np.any(np.abs(s[:-1, None] - ends[None, :]) < 0.05, axis=1)
    sharp = max(abs(p.sharpness) for p in pieces)
    kmax = max(p.kappa_abs_max for p in pieces)
    rate = (2 * sharp * LIMITS.v_max * LIMITS.a_max + sharp * LIMITS.v_max * LIMITS.a_max
            + kmax * LIMITS.j_max)
    jumps = np.abs(np.diff(alpha))[~near_end]
    assert float(np.max(jumps)) <= rate * dt * 1.01 + 1e-9
    # positive control: the raw jumps at the clothoid ends are larger than that bound
    assert float(np.max(np.abs(np.diff(alpha)))) > float(np.max(jumps))


# --------------------------------------------------------------------------------------------- reversing
def test_time_cost_units():
    from planner.geometry import Segment

    segs = [Segment(0.0, -1, 2.0), Segment(0.0, 1, 1.0)]
    model = CostModel.build("quickest", reverse_penalty=3.0, cusp_penalty=0.5)
    # 5 s + (3 - 1) x 2 m / 2 m/s + 0.5 m / 2 m/s
    assert model.time_cost(5.0, segs, 2.0) == pytest.approx(5.0 + 2.0 + 0.25)
    assert CostModel.build("forbidden").time_cost(5.0, segs, 2.0) == math.inf
    assert CostModel.build("quickest", 1.0, 0.0).time_cost(5.0, segs, 2.0) == 5.0


def test_default_reverses_to_a_goal_behind_and_drives_forward_when_a_forward_plan_is_within_the_penalty():
    behind = (-4.0, 0.0, 0.0)  # 4 m straight behind, free space, turning radius 1 m
    exact_reverse = plan((0, 0, 0), behind, limits=LIMITS, turning_radius=1.0, reversing="allowed")
    default = plan((0, 0, 0), behind, limits=LIMITS, turning_radius=1.0)
    assert default.info["reversing"] == Reversing.QUICKEST.value
    assert reverse_length(default.segments) == pytest.approx(4.0)
    assert default.duration <= 1.1 * exact_reverse.duration
    # forward_first, the old default, drives the loop: longer
    loop = plan((0, 0, 0), behind, limits=LIMITS, turning_radius=1.0, reversing="forward_first")
    assert reverse_length(loop.segments) == 0.0 and loop.duration > default.duration + 3.0
    # a goal ahead and to the side: the forward plan is within the penalty, the default goes forward
    ahead = plan((0, 0, 0), (3.0, 1.0, 0.5), limits=LIMITS, turning_radius=1.0)
    assert reverse_length(ahead.segments) == 0.0
    cands = ahead.info["quickest"]["candidates"]
    costs = [c["time_cost"] for c in cands if c["time_cost"] is not None]  # None: not worth timing
    assert cands[0]["forward"] and cands[0]["time_cost"] == min(costs)
    # a much higher penalty makes the loop the cheaper one: the same goal behind goes forward
    heavy = plan((0, 0, 0), behind, limits=LIMITS, turning_radius=1.0, reverse_penalty=5.0)
    assert reverse_length(heavy.segments) == 0.0


@pytest.mark.parametrize("mode, reverses", [("forward_first", False), ("forbidden", False),
                                            ("penalised", True), ("allowed", True)])
def test_explicit_reversing_modes_unchanged(mode, reverses):
    ref = plan((0, 0, 0), (-1.0, 0.0, 0.0), limits=LIMITS, reversing=mode)
    assert ref.info["reversing"] == mode
    assert (reverse_length(ref.segments) > 0.0) is reverses
    assert "quickest" not in ref.info


def test_the_quicker_timing_is_kept_and_a_topp_profile_slower_than_the_zones_is_given_up():
    """``quickest_run`` times the zones first and lets the TOPP timing give up once its speed profile alone
    lasts as long (``beat``): the timing kept is the quicker of the two, as when both are completed (on one
    alpha_max at its floor the TOPP profile's checks took 30 s for a timing the zones beat)."""
    from planner.timing.piece import quickest_run, time_run
    from planner.timing.segment import TimingError
    from planner.timing.topp import time_run_topp

    run = _pieces()
    zoned = sum(p.duration for p in time_run(run, LIMITS))
    fast = sum(p.duration for p in time_run_topp(run, LIMITS))
    kept = sum(p.duration for p in quickest_run(run, LIMITS))
    assert kept == pytest.approx(min(zoned, fast), rel=1e-12) and fast < zoned  # TOPP wins on this path
    with pytest.raises(TimingError, match="not less than"):
        time_run_topp(run, LIMITS, beat=0.5 * fast)  # slower than what is at hand: given up, not checked
    slow = Limits(v_max=1.0, a_max=0.5, j_max=1.0, omega_max=1.2, alpha_max=0.01)  # the floor of alpha_max
    ref = plan((0.0, 0.0, 0.0), (2.0, 1.0, 0.5), limits=slow)
    verify(ref, slow)
