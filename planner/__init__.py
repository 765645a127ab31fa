"""Reference-cart planner: Reeds-Shepp paths (OMPL) timed with Ruckig.

Pure calculators behind a thin facade (:func:`planner.api.plan`).  The package depends on
numpy, scipy, ompl and ruckig only; it never imports ``tracker``, ``service`` or ``clients``.
"""
