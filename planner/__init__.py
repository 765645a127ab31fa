"""Reference-cart planner: cost-aware Hybrid-A* or OMPL paths, timed with Ruckig.

Pure calculators behind a thin facade (:func:`planner.api.plan`), in subpackages: ``paths`` (Reeds-Shepp
words, the lattice and OMPL searches, shortcuts), ``smoothing`` (curvature-continuous pieces),
``timing`` (jerk-limited profiles), ``reference`` (the trajectories, their JSON codec, holds) and
``maps`` (maps, footprints, limits).  The package depends on numpy, scipy, ompl, ruckig, PyYAML and
Pillow (ROS maps; matplotlib for :mod:`planner.plot` only) and on :mod:`control` (the cart's
kinematics); it never imports ``tracker``, ``service``, ``clients`` or ``traffic``.
"""
