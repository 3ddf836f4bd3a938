"""How the ``pansharp`` process ends: once a command has finished, without the interpreter's teardown.

With torch imported, the interpreter's own teardown (clearing every module and freeing torch's
objects one by one, then libtorch's static destructors) takes 0.4–0.5 s on 2 cores
(``python -c "import torch"`` exits 0.4 s after its import; 2026-12-24, AMD EPYC): a tenth of a
4096² classical fusion's whole run, spent after the output is already in place. :func:`finish`
ends the process at once when nothing is left that the teardown would do for it:

* every ``atexit`` function runs first (they run in the normal teardown too);
* stdout and stderr are flushed;
* only when this is the only thread left (a non-daemon thread would be joined by the normal
  teardown, and a daemon thread's work would be cut either way), no child process of
  ``multiprocessing`` is alive and no ``torch.distributed`` process group is open; else the
  normal ``sys.exit``.

Every file pansharp writes is closed by a ``with`` block (or a context manager such as
:class:`io.writing.RasterWriter`) before the command returns, so nothing is left in a buffer. Only
the console script ends so (:func:`pansharp_cli.cli.main`); the app called in a process (a test's
``CliRunner``, a notebook) raises ``SystemExit`` as Typer's apps do.
"""

from __future__ import annotations

import atexit
import os
import sys
import threading


def exit_code(code: object) -> int:
    """``SystemExit.code`` as the process's status, as ``sys.exit`` maps it: None → 0, an int as
    it is, anything else printed to stderr → 1."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def nothing_left_running() -> bool:
    """True when the normal teardown would wait for nothing: one thread, no child process, no
    open ``torch.distributed`` process group."""
    if threading.active_count() > 1:
        return False
    mp = sys.modules.get("multiprocessing")
    if mp is not None and mp.active_children():
        return False
    dist = sys.modules.get("torch.distributed")
    return not (dist is not None and dist.is_available() and dist.is_initialized())


def finish(code: object) -> None:
    """End the process with ``code`` (a ``SystemExit.code``): at once (``os._exit``) after the
    ``atexit`` functions and a flush of stdout and stderr when :func:`nothing_left_running`, else
    by ``sys.exit``. Never returns."""
    status = exit_code(code)
    if not nothing_left_running():
        sys.exit(status)
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except OSError:  # stdout closed early (`| head`): the normal teardown reports it as Python does
        sys.exit(status)
    os._exit(status)
