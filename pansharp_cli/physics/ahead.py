"""A scene's checks and estimates, worked out ahead in a forked process while this one imports torch.

Why (issue 33, ``docs/measurements/infer-scale.md``): before its first window, a classical ``infer``
of a 4096² scene paid about 1.3 s importing torch and 1.1 s on the pair's checks and estimates
(the pairing, the sample they share, the georeferencing check, the band check, the MTF estimate),
one after the other, though none of the latter needs torch. On a thread beside the import they
gained nothing (the import holds the interpreter's lock: they ran twice as slowly); in a forked
process, on one thread, they run beside it (`benchmarks/vs_gdal.py --stages`, 2026-12-25: 2.90 → 1.79 s to the
first window).

How: :func:`start` forks a child (Linux only; only while torch is not imported, this process runs
no thread of its own, and the run may use two threads or more) that pairs the scene as the
pipeline will (:func:`registration.pair_registered`, the same options), runs
:func:`bandcheck.check_bands` and :func:`mtf_estimate.mtf_for_pair` on one thread, and writes the
caches they filled to a pipe, pickled: objects of this package, from this process's own child,
through a pipe it made (no file a user hands in is ever unpickled). :func:`collect`, once the
imports are done, reads them and adds to this process's caches the entries they lack. The
pipeline then makes the same calls and finds them cached; what the child did not reach or
failed at, the pipeline computes itself, raising any error itself and in its own order. So the
child changes no result and no message: it writes no file, says nothing (its standard streams go
to ``/dev/null``: a shell pipe reading the run's output closes with the parent), and dies with
its parent (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import threading
from pathlib import Path

_PENDING: list[tuple[int, int]] = []  # (the child's pid, the pipe's read end)


def _caches() -> dict[str, dict]:
    from . import bandcheck, mtf_estimate

    return {f"bandcheck.{k}": v for k, v in bandcheck.cached().items()} | {
        f"mtf_estimate.{k}": v for k, v in mtf_estimate.cached().items()}


def possible(threads: int) -> bool:
    """Whether :func:`start` would fork: on Linux, before torch is imported, with no other thread
    running, and ``threads`` (the run's allocation) of 2 or more (with one, the child and the
    import would share it)."""
    return (sys.platform.startswith("linux") and hasattr(os, "fork") and "torch" not in sys.modules
            and threading.active_count() == 1 and threads >= 2 and not _PENDING)


def start(scene: Path, pan: Path | None, settings, threads: int, **pairing) -> bool:
    """Fork the child of the module docstring for the scene ``scene`` (and ``pan``: as
    :func:`io.layouts.resolve_scene` takes them), the MTF ``settings``
    (:class:`kernels.MTFSettings`) and ``pairing`` (:func:`registration.pair_registered`'s
    keyword options, ``ratio`` and ``scale`` among them). Returns whether it forked."""
    if not possible(threads):
        return False
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        os.close(read)
        _child(write, Path(scene), pan, settings, pairing)
    os.close(write)
    _PENDING.append((pid, read))
    return True


def _child(fd: int, scene: Path, pan, settings, pairing: dict) -> None:
    try:
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(s, signal.SIG_DFL)
        _die_with_parent()
        quiet = os.open(os.devnull, os.O_RDWR)  # it says nothing, and holds none of the parent's pipes open
        for std in (0, 1, 2):
            os.dup2(quiet, std)
        from .. import threads
        from ..io.layouts import resolve_scene
        from .bandcheck import check_bands
        from .mtf_estimate import mtf_for_pair
        from .registration import pair_registered

        threads.apply(threads.Allocation(1, "the look-ahead of physics/ahead.py"))  # numpy's BLAS too
        files = resolve_scene(scene, pan)
        pair = pair_registered(files.ms, files.pan, **pairing)
        check_bands(pair)
        mtf_for_pair(settings, pair)
    except BaseException:  # noqa: BLE001 - the pipeline redoes this work and raises its errors itself
        pass
    try:
        data = pickle.dumps(_caches(), protocol=pickle.HIGHEST_PROTOCOL)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
    finally:
        os._exit(0)


def _die_with_parent() -> None:
    """Linux's ``prctl(PR_SET_PDEATHSIG, SIGKILL)``: the child goes when its parent does."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() == 1:  # the parent went before the call
        os._exit(0)


def collect() -> int:
    """Wait for the child :func:`start` forked, if any, and add what it found to this process's
    caches (entries already here are kept). Returns the number of entries added (0: no child, or
    a child that found nothing: its data end short when it was killed, then nothing is added)."""
    if not _PENDING:
        return 0
    pid, fd = _PENDING.pop()
    try:
        with os.fdopen(fd, "rb") as f:
            data = f.read()
    finally:
        try:
            os.waitpid(pid, 0)
        except ChildProcessError:  # reaped already (by a SIGCHLD handler of the embedding program)
            pass
    try:
        found = pickle.loads(data) if data else {}
    except (EOFError, pickle.UnpicklingError):  # cut short: the pipeline computes it all itself
        return 0
    added = 0
    for name, cache in _caches().items():
        for key, value in found.get(name, {}).items():
            if key not in cache:
                cache[key] = value
                added += 1
    return added
