"""Plot of a planned trajectory: map, path with cusps, cart outlines, v_r(t) and omega_r(t)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.maps.footprint import Footprint
from planner.maps.map import Map
from planner.reference.sampling import sample_times
from planner.reference.trajectory import ReferenceTrajectory

#: Number of cart outlines drawn along the path.
N_OUTLINES = 12


def plot_trajectory(ref: ReferenceTrajectory, out: str | Path, world: Map | None = None) -> None:
    """Write a PNG of ``ref`` (over ``world`` when given) to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, axv) = plt.subplots(2, 1, figsize=(8, 9), gridspec_kw={"height_ratios": [2.2, 1]})
    footprint = world.footprint if world is not None else Footprint()
    if world is not None:
        xmin, ymin, xmax, ymax = world.bounds
        ax.imshow(
            world.occupied,
            origin="lower",
            extent=(xmin, xmax, ymin, ymax),
            cmap="Greys",
            alpha=0.6,
            interpolation="nearest",
        )
        for poly in world.polygons:
            ax.fill(poly[:, 0], poly[:, 1], color="0.35")
        for cx, cy, r in world.circles:
            ax.add_patch(plt.Circle((cx, cy), r, color="0.35"))
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
    t = sample_times(ref.duration, max(ref.duration / 2000.0, 1e-3)) if ref.duration > 0 else np.zeros(1)
    s = ref.sample(t)
    fwd = np.where(np.asarray(s.v) >= 0, np.asarray(s.x), np.nan)
    ax.plot(s.x, s.y, color="tab:blue", lw=1.0, alpha=0.4)
    ax.plot(fwd, s.y, color="tab:blue", lw=2.0, label="forward")
    rev = np.where(np.asarray(s.v) < 0, np.asarray(s.x), np.nan)
    ax.plot(rev, s.y, color="tab:orange", lw=2.0, label="reverse")
    for tk in np.linspace(0.0, ref.duration, N_OUTLINES):
        p = ref.sample(float(tk))
        o = footprint.outline(p.x, p.y, p.theta)
        ax.plot(o[:, 0], o[:, 1], color="tab:green", lw=0.7)
        ax.plot(
            [p.x, p.x + 0.25 * np.cos(p.theta)],
            [p.y, p.y + 0.25 * np.sin(p.theta)],
            color="tab:green",
            lw=0.7,
        )
    cusps = ref.cusps
    if cusps:
        c = np.array(cusps)
        ax.plot(c[:, 1], c[:, 2], "rx", ms=9, mew=2, label="cusp")
    ax.plot(*ref.start[:2], "ko", label="start")
    ax.plot(*ref.goal[:2], "k*", ms=12, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"Reeds-Shepp path: {ref.length:.2f} m, {len(ref.segments)} segments, {len(cusps)} cusps")
    axv.plot(t, s.v, label="v_r [m/s]")
    axv.plot(t, s.omega, label="θ̇_r [rad/s]")
    axv.set_xlabel("t [s]")
    axv.grid(True, alpha=0.3)
    axv.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
