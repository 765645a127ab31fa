"""Child processes of a test: ``python -m refcart.main ...`` (or any command) with its log in a file.

One :class:`Procs` per test (or per module / session fixture) starts the processes and stops them all
in :meth:`Procs.close`; a :class:`Proc` is one of them.  Every child

- runs with ``cwd`` = the repository (unless given), ``PYTHONUNBUFFERED=1``, the repository first on
  ``PYTHONPATH`` (so ``-m session.router`` works from any ``cwd``) and without a stray ``ZENOH_CONFIG``
  from the test's environment (an ``env`` value of ``None`` removes a variable, any other sets it);
- writes stdout and stderr to ``<logdir>/<name>.log`` (``<name>-2.log``... when a name is reused);
- leads a process group of its own (``start_new_session``), so that escalation to SIGKILL also takes
  its children (OMPL workers of ``refcart serve``...);
- gets SIGKILL when the test process dies, however it dies (``PR_SET_PDEATHSIG``).  The signal follows
  the *thread* that started the child: start processes from the test's main thread.

Stopping (:meth:`Proc.stop`, :meth:`Procs.close`): SIGCONT (a SIGSTOPped child must see the SIGTERM),
SIGTERM, then SIGKILL to the process group after the timeout; :meth:`Procs.close` signals every child
first and waits on one shared deadline, then sweeps each process group for stragglers.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from signal import SIGTERM  # a default argument below (``Proc.signal`` shadows the module there)
from typing import TYPE_CHECKING

from .paths import ARTIFACTS, ROOT
from .wait import wait_until

if TYPE_CHECKING:
    from .hub import ZenohHub

READY_TIMEOUT = 60.0  # [s] process start-up on two shared cores (numpy, scipy, OMPL, zenoh imports)
STOP_TIMEOUT = 10.0  # [s] SIGTERM -> exit, before SIGKILL
RUN_TIMEOUT = 60.0  # [s] a command run to completion
TAIL_LINES = 40  # log lines shown in failure messages

_PR_SET_PDEATHSIG = 1
try:
    _PRCTL: Callable[..., int] | None = ctypes.CDLL(None, use_errno=True).prctl  # resolved before any fork
except (OSError, AttributeError):  # not Linux: no parent-death signal
    _PRCTL = None


def _die_with(parent: int) -> Callable[[], None]:
    """``preexec_fn`` of every child: SIGKILL when ``parent`` dies (also if it died before the prctl)."""

    def preexec() -> None:  # pragma: no cover - runs in the child between fork and exec
        if _PRCTL is not None:
            _PRCTL(_PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() != parent:
            os._exit(1)

    return preexec


def child_env(extra: Mapping[str, str | None] | None = None) -> dict[str, str]:
    """The environment of a child process.

    Parameters
    ----------
    extra : mapping, optional
        Variables to set; a value of ``None`` removes the variable (e.g. ``{"REFCART_URL": None}``).

    Returns
    -------
    dict
        ``os.environ`` without ``ZENOH_CONFIG``, with ``PYTHONUNBUFFERED=1`` and the repository first on
        ``PYTHONPATH``, then ``extra`` applied.
    """
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_CONFIG"}
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    for key, value in (extra or {}).items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def _killpg(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def children_of(pid: int) -> set[int]:
    """PIDs of the direct children of ``pid`` (from /proc, every thread's ``children`` list)."""
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


def alive(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


class Proc:
    """One child process, its command line and its log file.

    Attributes
    ----------
    name : str
        Name given at start (also the log file's stem).
    argv : list of str
        The command line.
    log : Path
        stdout + stderr of the child.
    popen : subprocess.Popen
        The process itself (``pid``, ``poll()``, ``wait()``...).
    """

    def __init__(self, name: str, argv: list[str], log: Path, popen: subprocess.Popen) -> None:
        self.name = name
        self.argv = argv
        self.log = log
        self.popen = popen

    def __repr__(self) -> str:
        return f"Proc({self.name!r}, pid={self.pid}, returncode={self.popen.returncode})"

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        """Exit status (negative: killed by that signal), None while it runs."""
        return self.popen.poll()

    def alive(self) -> bool:
        return self.popen.poll() is None

    def text(self) -> str:
        """The whole log so far ("" if it cannot be read)."""
        try:
            return self.log.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, n: int = TAIL_LINES) -> str:
        """The last ``n`` lines of the log."""
        return "\n".join(self.text().splitlines()[-n:])

    def _describe(self) -> str:
        return f"{self.name} ({' '.join(self.argv[1:])}), log {self.log}:\n{self.tail()}"

    def wait_ready(self, needle: str, timeout: float = READY_TIMEOUT) -> None:
        """Wait until ``needle`` appears in the log.

        Raises
        ------
        AssertionError
            At once if the process exits first, or after ``timeout`` [s]; with the log's tail.
        """

        def ready() -> bool:
            if needle in self.text():
                return True
            if not self.alive():
                raise AssertionError(f"exited ({self.returncode}) before {needle!r}: {self._describe()}")
            return False

        wait_until(ready, timeout, 0.05, lambda: f"{needle!r} from {self._describe()}")

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the process (not its group) if it still runs; do not wait."""
        if self.alive():
            self.popen.send_signal(sig)

    def wait(self, timeout: float) -> int:
        """Wait for the exit status; ``AssertionError`` (with the log's tail) after ``timeout`` [s]."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"still running after {timeout:g} s: {self._describe()}") from None

    def stop(self, sig: int = SIGTERM, timeout: float = STOP_TIMEOUT) -> int:
        """Send ``sig`` (after SIGCONT), wait ``timeout`` [s], then SIGKILL the process group.

        Returns
        -------
        int
            The exit status (negative: the signal that ended it).
        """
        if self.alive():
            self.popen.send_signal(signal.SIGCONT)
            self.popen.send_signal(sig)
        return self._reap(timeout)

    def kill(self) -> int:
        """SIGKILL, and wait for it to be gone; the exit status (-9 unless it had exited already)."""
        return self.stop(signal.SIGKILL)

    def _reap(self, timeout: float) -> int:
        try:
            return self.popen.wait(max(0.0, timeout))
        except subprocess.TimeoutExpired:
            _killpg(self.pid, signal.SIGKILL)
            return self.popen.wait()


class Procs:
    """The child processes of one test (or fixture), all stopped by :meth:`close`.

    Parameters
    ----------
    logdir : str or Path
        Directory of the logs; a relative path is taken under ``tests/artifacts/`` (created).
    hub : ZenohHub, optional
        When given, :meth:`refcart` and :meth:`run` append ``--connect <hub endpoint>`` unless told
        ``connect=False``.
    """

    def __init__(self, logdir: str | Path, hub: ZenohHub | None = None) -> None:
        self.dir = Path(logdir) if Path(logdir).is_absolute() else ARTIFACTS / logdir
        self.dir.mkdir(parents=True, exist_ok=True)
        self.hub = hub
        self.procs: list[Proc] = []
        self._names: dict[str, int] = {}

    def __enter__(self) -> Procs:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _log(self, name: str) -> Path:
        n = self._names[name] = self._names.get(name, 0) + 1
        return self.dir / (f"{name}.log" if n == 1 else f"{name}-{n}.log")

    def spawn(self, name: str, argv: Sequence[str], *, env: Mapping[str, str | None] | None = None,
              cwd: str | Path | None = None) -> Proc:
        """Start ``argv`` (any command) as a managed child.

        Parameters
        ----------
        name : str
            Name of the process and of its log file.
        argv : sequence of str
            Full command line.
        env : mapping, optional
            On top of :func:`child_env` (``None`` values remove variables).
        cwd : str or Path, optional
            Working directory (default: the repository).
        """
        log = self._log(name)
        cmd = [str(a) for a in argv]
        with open(log, "wb") as out:  # the child keeps its own descriptor
            popen = subprocess.Popen(cmd, cwd=str(cwd or ROOT), stdout=out, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=child_env(env),
                                     start_new_session=True, preexec_fn=_die_with(os.getpid()))
        proc = Proc(name, cmd, log, popen)
        self.procs.append(proc)
        return proc

    def python(self, name: str, *args: str, env: Mapping[str, str | None] | None = None,
               cwd: str | Path | None = None) -> Proc:
        """Start ``<this interpreter> <args>``, e.g. ``procs.python("router", "-m", "session.router",
        ...)``."""
        return self.spawn(name, [sys.executable, *args], env=env, cwd=cwd)

    def _refcart_argv(self, argv: Sequence[str], connect: bool) -> list[str]:
        cmd = [sys.executable, "-m", "refcart.main", *argv]
        if connect and self.hub is not None:
            cmd += self.hub.zenoh_args()
        return cmd

    def refcart(self, name: str, *argv: str, connect: bool = True,
                env: Mapping[str, str | None] | None = None, cwd: str | Path | None = None) -> Proc:
        """Start ``refcart <argv>`` (as ``python -m refcart.main``), connected to the hub if there is one."""
        return self.spawn(name, self._refcart_argv(argv, connect), env=env, cwd=cwd)

    def run(self, name: str, *argv: str, timeout: float = RUN_TIMEOUT, connect: bool = True,
            env: Mapping[str, str | None] | None = None,
            cwd: str | Path | None = None) -> subprocess.CompletedProcess:
        """Run ``refcart <argv>`` to completion (text output captured, also written to ``<name>.log``)."""
        cmd = self._refcart_argv(argv, connect)
        res = subprocess.run(cmd, cwd=str(cwd or ROOT), capture_output=True, text=True, timeout=timeout,
                             stdin=subprocess.DEVNULL, env=child_env(env), start_new_session=True,
                             preexec_fn=_die_with(os.getpid()))
        self._log(name).write_text(f"$ {' '.join(cmd)}\n[exit {res.returncode}]\n{res.stdout}\n{res.stderr}")
        return res

    def get(self, name: str) -> Proc:
        """The latest process started under ``name``."""
        for proc in reversed(self.procs):
            if proc.name == name:
                return proc
        raise KeyError(name)

    def close(self, timeout: float = STOP_TIMEOUT) -> None:
        """SIGTERM every child still running (latest first), wait ``timeout`` [s] in all, SIGKILL the rest
        and anything left in their process groups."""
        for proc in reversed(self.procs):
            if proc.alive():
                proc.popen.send_signal(signal.SIGCONT)
                proc.popen.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for proc in reversed(self.procs):
            proc._reap(deadline - time.monotonic())
            _killpg(proc.pid, signal.SIGKILL)  # stragglers of its group (the leader has been reaped)
        self.procs.clear()
