"""Cart parameters: the one home of the wheel radius r, the half axle R and the wheel-speed limit.

The tracker, the simulated carts, the offline simulator and every command-line default read
:data:`DEFAULT_CART`; a robot with other wheels passes its own :class:`CartParams`.  The offline
simulator defaults to :data:`UNLIMITED_CART`, the same wheels without a wheel-speed limit (the
paper's simulations).  The controlled point's offset ``d`` belongs to the law, not to the cart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

__all__ = ["DEFAULT_CART", "UNLIMITED_CART", "CartParams"]


@dataclass(frozen=True)
class CartParams:
    """Geometry and wheel limit of a differential-drive cart (paper §2, map (4)).

    Attributes
    ----------
    wheel_radius : float
        r [m].
    half_axle : float
        R [m], half the distance between the wheels.
    max_wheel_speed : float or None
        [rad/s] limit of |q̇1| and |q̇2|; None means unlimited (the paper's simulations).
    """

    wheel_radius: float = 0.05  # r [m]
    half_axle: float = 0.2  # R [m]
    max_wheel_speed: float | None = 25.0  # [rad/s] (1.25 m/s at r = 0.05 m)

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "half_axle", "max_wheel_speed"):
            v = getattr(self, name)
            if v is None and name == "max_wheel_speed":
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")

    @property
    def v_wheel_max(self) -> float:
        """[m/s] the largest forward speed the wheels allow (inf when unlimited)."""
        return math.inf if self.max_wheel_speed is None else self.max_wheel_speed * self.wheel_radius


#: the cart every refcart process assumes unless told otherwise
DEFAULT_CART = CartParams()
#: DEFAULT_CART's wheels without a wheel-speed limit: the offline simulator's default (paper §6)
UNLIMITED_CART = replace(DEFAULT_CART, max_wheel_speed=None)
