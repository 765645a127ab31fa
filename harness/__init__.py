"""The one test harness: processes, ports, deadline waits, Zenoh recorders and the Zenoh hub.

An installed package: the tests and the bench scripts (run as ``python -m bench.<name>``) import it as
``harness``.

- :mod:`.paths`: ``ROOT``, ``ARTIFACTS`` (``tests/artifacts``), :func:`artifact_dir`, :func:`artifact_dir_of`;
- :mod:`.ports`: :func:`free_port`, :func:`free_endpoint` (picked by the OS, never 7447);
- :mod:`.wait`: :func:`wait_until` ``(predicate, timeout, interval, message)``, :class:`WaitTimeout`;
- :mod:`.procs`: :class:`Procs` (a group of child processes: ``refcart``/``python``/``spawn``/``run``,
  logs in files, all stopped by ``close``, SIGKILLed if the test process dies) and :class:`Proc`
  (``wait_ready``, ``signal``, ``stop``, ``kill``, ``wait``, ``text``, ``tail``);
- :mod:`.hub`: :class:`ZenohHub`, a router session in the test process on a free loopback endpoint;
- :mod:`.recorders`: :class:`Recorder` (samples of one key expression with arrival times),
  :class:`Observer` (a fleet prefix's cmd/status/pose/telemetry, and references sent);
- :mod:`.fleet` (import it explicitly): the router/sim/tracker :class:`~.fleet.Stack` of the fleet tests;
- :mod:`.service` (import it explicitly): ``refcart serve`` on a free port, :class:`~.service.Service`;
- :mod:`.floor` (import it explicitly): :func:`~.floor.clear_goal`, a goal clear of the other carts;
- :mod:`.up` (import it explicitly): :func:`~.up.running_up`, ``refcart up`` watched over Zenoh and REST;
- :mod:`.tracks` (import it explicitly): :func:`~.tracks.least_distance` and :func:`~.tracks.close_episodes`
  between recorded tracks, :class:`~.tracks.TrackRecorder` (poses and command stamps, batches decoded);
- :mod:`.jobs` (import it explicitly): module-level worker jobs for pool tests;
- :mod:`.imports` (import it explicitly): the repository's import graph and its cycles;
- :mod:`.latency` (import it explicitly): :class:`~.latency.Prober` and the bound of a latency under load
  against the same machine's baseline.

Fixtures (``tests/conftest.py``): ``zenoh_hub`` (module scope) and ``procs`` (a :class:`Procs` per test,
logs in ``tests/artifacts/<module>/<test>/``, connected to ``zenoh_hub``; ``tests/fleet`` overrides it
without a hub).
"""

from __future__ import annotations

from .hub import ZenohHub
from .paths import ARTIFACTS, ROOT, artifact_dir, artifact_dir_of
from .ports import free_endpoint, free_port
from .procs import READY_TIMEOUT, STOP_TIMEOUT, Proc, Procs, alive, child_env, children_of
from .recorders import Observer, Recorder, Sample
from .wait import WaitTimeout, wait_until

__all__ = [
    "ARTIFACTS",
    "READY_TIMEOUT",
    "ROOT",
    "STOP_TIMEOUT",
    "Observer",
    "Proc",
    "Procs",
    "Recorder",
    "Sample",
    "WaitTimeout",
    "ZenohHub",
    "alive",
    "artifact_dir",
    "children_of",
    "artifact_dir_of",
    "child_env",
    "free_endpoint",
    "free_port",
    "wait_until",
]
