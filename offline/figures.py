"""Plots of simulated runs and the paper's Figs 3-7 (matplotlib, Agg backend).

The figure scenarios are ``examples/scenarios/fig3.json`` ... ``fig7.json``; each figure shows the
cart's path with its outline (body and wheels) drawn at regular times, the reference cart (or target
point), and the error state against time.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from control.catalogue import make_law  # noqa: E402
from offline.scenario import Scenario, load_scenario, run_scenario  # noqa: E402
from offline.simulate import SimResult  # noqa: E402

__all__ = ["FIGURES", "SCENARIO_DIR", "draw_cart", "make_figures", "plot_run"]

#: the scenarios shipped with the repository
SCENARIO_DIR = Path(__file__).resolve().parents[1] / "examples" / "scenarios"
#: figure name -> caption (from the paper) and a short description
FIGURES: dict[str, str] = {
    "fig3": "Fig. 3: stabilisation of the point M0 with law (13), d = 0",
    "fig4": "Fig. 4: stabilisation of the point Md (d \u2260 0) with law (14)",
    "fig5": "Fig. 5: tracking of a reference cart with the LQ law (25)",
    "fig6": "Fig. 6: parking by periodic reference motion with law (28)",
    "fig7": "Fig. 7: tracking with law (28), v_r constant, large initial orientation error",
}
#: number of cart outlines drawn along a path
N_OUTLINES = 9
DPI = 100


def draw_cart(
    ax: Axes,
    x: float,
    y: float,
    theta: float,
    half_axle: float,
    wheel_radius: float,
    d: float = 0.0,
    color: str = "C0",
    alpha: float = 1.0,
    linestyle: str = "-",
) -> None:
    """Draw a cart outline: body, the two wheels, and the controlled point N.

    ``(x, y, theta)`` is the mid-axle pose [m, m, rad]; ``half_axle`` R and ``wheel_radius`` r [m].
    """
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    # body: from 0.6 R behind the axle to 1.6 R ahead, 0.8 R wide each side (inside the wheels)
    L0, L1, W = -0.6 * half_axle, 1.6 * half_axle, 0.75 * half_axle
    body = np.array([[L0, -W], [L1, -W], [L1 + 0.3 * half_axle, 0.0], [L1, W], [L0, W]])
    pts = body @ rot.T + [x, y]
    ax.add_patch(Polygon(pts, closed=True, fill=False, ec=color, lw=1.0, alpha=alpha, ls=linestyle))
    wl = max(wheel_radius, 0.25 * half_axle)  # wheel half length, visible even for small wheels
    ww = 0.12 * half_axle
    for side in (1.0, -1.0):
        wheel = np.array([[-wl, -ww], [wl, -ww], [wl, ww], [-wl, ww]]) + [0.0, side * 1.05 * half_axle]
        wp = wheel @ rot.T + [x, y]
        ax.add_patch(Polygon(wp, closed=True, fill=True, fc=color, ec=color, lw=0.5, alpha=alpha))
    if d != 0.0:
        ax.plot([x + d * c], [y + d * s], marker="o", ms=2.5, color=color, alpha=alpha)


def _outline_indices(result: SimResult, point: bool, stop: int | None = None) -> np.ndarray:
    """Indices of the outlines: equal arc length for a point law, equal time over the transient otherwise."""
    x, y = result["x"][:, 0], result["y"][:, 0]
    last = len(x) - 1 if stop is None else stop
    if point:
        s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x[: last + 1]), np.diff(y[: last + 1])))])
        idx = np.searchsorted(s, np.linspace(0.0, s[-1], N_OUTLINES))
    else:
        err = np.hypot(result["e_x"][:, 0], result["e_y"][:, 0]) + np.abs(result["e_theta"][:, 0])
        big = np.nonzero(err[: last + 1] > 0.02 * max(err[0], 1e-12))[0]
        settle = int(big[-1]) if len(big) else last
        last = min(last, max(int(1.3 * settle), N_OUTLINES))
        idx = np.linspace(0, last, N_OUTLINES)
    return np.unique(np.clip(np.round(idx).astype(int), 0, len(x) - 1))


def plot_run(
    result: SimResult,
    path: str | os.PathLike[str],
    sc: Scenario,
    title: str | None = None,
    compare: tuple[str, SimResult] | None = None,
) -> None:
    """Plot a run (path with cart outlines, reference, errors and commands against time) to PNG.

    ``compare = (label, other_run)`` overlays the path of another run of the same scenario.
    """
    t = result.t
    x, y, th = result["x"][:, 0], result["y"][:, 0], result["theta"][:, 0]
    fig, (ax, axe) = plt.subplots(1, 2, figsize=(11, 4.6), gridspec_kw={"width_ratios": [1.25, 1.0]})
    R, r, d = sc.cart.half_axle, sc.cart.wheel_radius, sc.law.d
    stop_k = None
    if result.stop_time is not None and np.isfinite(result.stop_time[0]):
        stop_k = int(np.searchsorted(t, result.stop_time[0]))
    idx = _outline_indices(result, sc.reference_kind == "point", stop_k)
    # a tracking path is drawn over its transient only (the rest follows the reference exactly)
    shown = len(t) if sc.reference_kind in ("point", "park") else min(len(t), int(idx[-1] * 1.15) + 2)
    if sc.reference_kind == "point":
        tgt = sc.reference
        ax.plot([tgt.x], [tgt.y], marker="+", ms=14, mew=2, color="k", label="target O")
    else:
        xr, yr, thr = result["x_r"][:, 0], result["y_r"][:, 0], result["theta_r"][:, 0]
        ax.plot(xr[:shown], yr[:shown], "--", color="0.45", lw=1.2, label="reference cart")
        ref_idx = idx if sc.reference_kind != "park" else idx[:1]
        for k in ref_idx:
            draw_cart(ax, xr[k], yr[k], thr[k], R, r, d, color="0.55", alpha=0.7, linestyle="--")
        if sc.reference_kind == "park":
            gx, gy, gth = sc.reference.goal
            ax.plot([gx], [gy], marker="x", ms=10, mew=2, color="C3", label="goal")
    ax.plot(x[:shown], y[:shown], color="C0", lw=1.6, label="cart (mid-axle M)")
    if compare is not None:
        label, other = compare
        ax.plot(other["x"][:shown, 0], other["y"][:shown, 0], color="C1", lw=1.2, ls="-.", label=label)
    if d != 0.0:
        nx, ny = x + d * np.cos(th), y + d * np.sin(th)
        ax.plot(nx[:shown], ny[:shown], color="C2", lw=1.0, label="controlled point N")
    for j, k in enumerate(idx):
        draw_cart(ax, x[k], y[k], th[k], R, r, d, color="C0", alpha=0.35 + 0.65 * j / max(1, len(idx) - 1))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"path ({sc.law.name}, t = 0 \u2026 {t[shown - 1]:g} s)", fontsize=10)

    te = t if stop_k is None else t[: stop_k + 1]
    axe.plot(te, result["e_x"][: len(te), 0], label="e_x [m]")
    axe.plot(te, result["e_y"][: len(te), 0], label="e_y [m]")
    if sc.reference_kind == "point":
        axe.plot(t, np.unwrap(th), label="\u03b8 [rad]")
    else:
        axe.plot(te, result["e_theta"][: len(te), 0], label="e_\u03b8 [rad]")
    if sc.reference_kind == "park":
        gx, gy, gth = sc.reference.goal
        axe.plot(t, np.hypot(x - gx, y - gy), color="C3", lw=1.2, label="|M \u2212 goal| [m]")
    axe.plot(t, result["v"][:, 0], ":", lw=1.0, label="v [m/s]")
    if stop_k is not None:
        axe.axvline(t[stop_k], color="C3", lw=0.8, ls="--", label="stopped")
    axe.set_xlabel("t [s]")
    axe.grid(True, alpha=0.3)
    axe.legend(loc="best", fontsize=8)
    axe.set_title("error state and command", fontsize=10)
    fig.suptitle(title or "refcart simulation", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def make_figures(
    out_dir: str | os.PathLike[str], scenario_dir: str | os.PathLike[str] | None = None
) -> list[Path]:
    """Simulate ``fig3.json`` ... ``fig7.json`` and write ``fig3.png`` ... ``fig7.png`` into ``out_dir``."""
    src = Path(scenario_dir) if scenario_dir is not None else SCENARIO_DIR
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, caption in FIGURES.items():
        sc = load_scenario(src / f"{name}.json")
        result = run_scenario(sc)
        compare = None
        if name == "fig7" and sc.reference_kind == "constant" and sc.reference.omega == 0.0:
            # Fig. 7 is to be compared with Fig. 5: the linear law (25) from the same start
            lin = replace(sc, law=make_law({"name": "eq25", "gains": {"v_r": sc.reference.v}}))
            compare = ("law (25) from the same start", run_scenario(lin))
        path = out / f"{name}.png"
        plot_run(result, path, sc, title=caption, compare=compare)
        written.append(path)
    return written
