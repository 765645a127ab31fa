"""The benchmarks: scripts run from the repository as ``python -m bench.<name>``, each printing its
figures and writing JSON (``bench/out/``); ``make bench`` runs them all through :mod:`bench.run_all`."""
