"""Termination signals as exceptions, so that every command cleans up the way Ctrl-C does.

Batch schedulers and container runtimes stop a job with SIGTERM (Slurm, Kubernetes,
``timeout``), and a closed terminal sends SIGHUP. Python turns only SIGINT into
:class:`KeyboardInterrupt`; the others kill the process without running a ``finally``, so a
temporary file stays behind and a training run loses its last steps. Two ways to handle them:

* :func:`raising` — SIGTERM and SIGHUP raise :class:`Interrupted` (a :class:`KeyboardInterrupt`)
  wherever the program is, like SIGINT does; temporary files and staged folders are removed by
  the ``except BaseException`` of :mod:`io.fsutil`. The CLI runs every command inside it.
* :func:`deferred` — SIGINT, SIGTERM and SIGHUP only record that a stop was asked for; the
  training loop checks at each step boundary and stops there, so its checkpoint holds a state an
  uninterrupted run also passes through. A second signal raises at once.

Convention: the exit code of a run stopped by signal ``s`` is ``128 + s`` (130 for SIGINT, 143
for SIGTERM), as a shell reports for a process killed by it.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

STOP_SIGNALS = tuple(s for s in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
                     if s is not None)


class Interrupted(KeyboardInterrupt):
    """The process was asked to stop by signal ``signum``; ``exit_code`` is ``128 + signum``."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.exit_code = 128 + self.signum
        self.note = ""  # what was kept for a rerun (set by whoever saved it)
        super().__init__(signal.Signals(signum).name)


def exit_code(e: BaseException) -> int:
    """The exit code for an interruption: ``128 + signum``, 130 for a plain KeyboardInterrupt."""
    return getattr(e, "exit_code", 128 + signal.SIGINT)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def _handlers(signums: tuple[int, ...], handler) -> Iterator[None]:
    if not _in_main_thread():  # only the main thread may set handlers; leave the defaults
        yield
        return
    old = {s: signal.signal(s, handler) for s in signums}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _raise(signum, frame) -> None:
    # Ignore repeats while the cleanup that this exception triggers runs.
    for s in STOP_SIGNALS[1:]:
        signal.signal(s, signal.SIG_IGN)
    raise Interrupted(signum)


@contextlib.contextmanager
def raising() -> Iterator[None]:
    """SIGTERM and SIGHUP raise :class:`Interrupted` inside the block (SIGINT already raises)."""
    with _handlers(STOP_SIGNALS[1:], _raise):
        yield


class StopRequest:
    """What :func:`deferred` yields: ``signum`` is the first stop signal received, else None."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum, frame) -> None:
        if self.signum is not None:  # asked twice: stop now
            raise Interrupted(signum)
        self.signum = int(signum)

    def check(self) -> None:
        """Raise :class:`Interrupted` when a stop was asked for (call at a safe point)."""
        if self.signum is not None:
            raise Interrupted(self.signum)


@contextlib.contextmanager
def deferred() -> Iterator[StopRequest]:
    """Record SIGINT/SIGTERM/SIGHUP instead of raising; the caller polls :meth:`StopRequest.check`."""
    stop = StopRequest()
    with _handlers(STOP_SIGNALS, stop):
        yield stop
