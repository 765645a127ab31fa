"""Start poses and ids of simulated carts (used by :mod:`robots.sim`)."""

from __future__ import annotations

import hashlib

import numpy as np

from wire.keys import validate_robot_id

__all__ = ["DEFAULT_SPACING", "POSE_GRID_SIDE", "default_poses", "default_sim_id", "pose_from_id"]

DEFAULT_SPACING = 1.0  # [m] between the default poses of --robots N, and between the slots of pose_from_id
POSE_GRID_SIDE = 32  # [-] pose_from_id places a cart in one of POSE_GRID_SIDE x POSE_GRID_SIDE slots


def default_sim_id() -> str:
    """``sim-<host>-<pid>`` with the host name reduced to protocol id characters."""
    import os
    import socket

    host = "".join(c if c.isalnum() or c in "_.-" else "-" for c in socket.gethostname())[:24] or "host"
    return f"sim-{host}-{os.getpid()}"


def pose_from_id(robot: str, side: int = POSE_GRID_SIDE, spacing: float = DEFAULT_SPACING
                 ) -> tuple[float, float, float]:
    """A start pose derived from the robot id alone: the same id gives the same pose on every host.

    The slot ``k = SHA-256(id) mod side^2`` (the digest's first 8 bytes, big-endian) of a ``side`` x
    ``side`` grid centred on the origin: ``x = spacing (k mod side - side/2)``, ``y = spacing
    (k div side - side/2)``, heading +x.  For carts that cannot be numbered (containers of
    ``docker compose --scale sim=N`` named after their hostnames).  Distinct ids usually get
    distinct slots, not always: with the 1024 default slots, 5 carts all differ with probability
    0.990, 10 carts with 0.957; give a ``--pose`` where that matters.

    Returns
    -------
    tuple of float
        ``(x [m], y [m], theta [rad])``.
    """
    validate_robot_id(robot)
    k = int.from_bytes(hashlib.sha256(robot.encode()).digest()[:8], "big") % (side * side)
    return spacing * (k % side - side // 2), spacing * (k // side - side // 2), 0.0


def default_poses(n: int, spacing: float = DEFAULT_SPACING) -> np.ndarray:
    """Distinct start poses of ``cart1..cartN``: a row along y, ``spacing`` apart, heading +x.

    Returns
    -------
    ndarray, shape (n, 3)
        ``(x [m], y [m], theta [rad])`` per cart.
    """
    poses = np.zeros((n, 3))
    poses[:, 1] = spacing * np.arange(n)
    return poses
