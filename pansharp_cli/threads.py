"""How many CPU threads a run may use: read from the allocation it was given, applied to torch.

Why: torch starts one thread per core of the *machine*; under a Slurm task with
``--cpus-per-task``, a Kubernetes CPU limit (a cgroup quota) or a Dask worker pinned to some cores,
several such processes on one node oversubscribe it (issue 35).

Convention: the count is the first of these that is set (:func:`resolve`):

1. ``--threads N`` (the command's option; ``requested``);
2. the ``PANSHARP_THREADS`` environment variable, then ``OMP_NUM_THREADS`` (what torch itself reads);
3. ``SLURM_CPUS_PER_TASK`` (Slurm sets it for ``--cpus-per-task``);
4. the cgroup CPU quota: cgroup v2's ``cpu.max`` (``quota period``, ``max`` for none) or v1's
   ``cpu.cfs_quota_us`` / ``cpu.cfs_period_us`` (``-1`` for none), of the process's own cgroup
   and every parent's (the smallest), as ``floor(quota / period)`` and at least 1 (a quota of
   1.5 CPUs runs 1 thread: a second would be throttled, not faster);
5. the CPU affinity mask (``os.sched_getaffinity``: what ``taskset``, ``numactl``, Slurm's task
   binding or Dask's worker pinning leave the process);
6. the machine's CPU count.

The allocation's own limits (3 and 4) are never taken above the affinity mask: a quota of 8 CPUs on
a process pinned to 4 runs 4. What the user asks for (1 and 2) is taken as given. A value that is
not a positive integer is refused, naming its source.

:func:`apply` gives the count to torch (``torch.set_num_threads`` where torch is imported already,
else ``OMP_NUM_THREADS`` in the environment, which torch reads when it loads) and to numpy's BLAS
(``threadpoolctl``: the MTF estimate's products run in numpy since issue 33), and remembers it
(:func:`current`; :meth:`Allocation.note` is what ``infer`` says, nothing where the run simply has
every CPU of the machine): the windowed fusing and the scene's sample use a second thread for reading and
writing only when the count is above 1; ``score -j N`` gives each of its N processes an equal share;
the fused GeoTIFF records the count and its source (tag ``PANSHARP_THREADS``). GDAL runs no threads
of its own unless asked (``--co NUM_THREADS=…``; ``GDAL_NUM_THREADS`` is not set).
"""

from __future__ import annotations

import math
import os
import sys
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from .errors import UsageError

ENV = "PANSHARP_THREADS"
OMP = "OMP_NUM_THREADS"
SLURM = "SLURM_CPUS_PER_TASK"
CGROUP_ROOT = Path("/sys/fs/cgroup")
PROC_CGROUP = Path("/proc/self/cgroup")


@dataclass(frozen=True)
class Allocation:
    """``threads`` (≥ 1) and where that number came from (``source``, words for a note)."""

    threads: int
    source: str

    def describe(self) -> str:
        """``"2 (SLURM_CPUS_PER_TASK)"``: the count and its source, as recorded in outputs."""
        return f"{self.threads} ({self.source})"

    def note(self) -> list[str]:
        """The note a run gives: none where it simply runs on every CPU of the machine (no
        setting and no allocation limits it), else ``"1 CPU thread (SLURM_CPUS_PER_TASK)"``."""
        if self.source in ("CPU affinity mask", "the machine's CPUs") and self.threads >= (os.cpu_count() or 1):
            return []
        return [f"{self.threads} CPU thread{'s' if self.threads > 1 else ''} ({self.source})"]


def _positive(text: str, source: str) -> int:
    try:
        n = int(str(text).strip())
    except ValueError:
        n = 0
    if n < 1:
        raise UsageError(f"{source}={text!r}: the number of threads must be a positive integer")
    return n


def _cgroup_dirs(proc_cgroup: Path, root: Path) -> list[tuple[str, Path]]:
    """The process's cgroup folders with a CPU controller, ``(version, folder)``, own first and
    then each parent up to the mount point (a container whose namespace hides the path has its
    own cgroup at the mount point itself)."""
    try:
        lines = proc_cgroup.read_text().splitlines()
    except OSError:
        return []
    found: list[tuple[str, Path]] = []
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, path = parts
        if controllers == "":  # cgroup v2: "0::/path"
            version, mount = "v2", root
        elif "cpu" in controllers.split(","):  # v1: "4:cpu,cpuacct:/path"
            version = "v1"
            mount = next((root / m for m in ("cpu,cpuacct", "cpuacct,cpu", "cpu") if (root / m).is_dir()), None)
            if mount is None:
                continue
        else:
            continue
        rel = Path(path.lstrip("/"))
        start = mount / rel if (mount / rel).is_dir() else mount
        d = start
        while True:
            found.append((version, d))
            if d == mount or mount not in d.parents:
                break
            d = d.parent
    return found


def _quota(version: str, folder: Path) -> float | None:
    """CPUs the cgroup ``folder`` may use (quota / period), ``None`` where it sets no limit."""
    try:
        if version == "v2":
            f = folder / "cpu.max"
            if not f.is_file():
                return None
            quota, *period = f.read_text().split()
            if quota == "max":
                return None
            q, p = int(quota), int(period[0]) if period else 100_000
        else:
            qf, pf = folder / "cpu.cfs_quota_us", folder / "cpu.cfs_period_us"
            if not qf.is_file():
                return None
            q = int(qf.read_text().strip())
            if q <= 0:
                return None
            p = int(pf.read_text().strip()) if pf.is_file() else 100_000
    except (OSError, ValueError, IndexError):
        return None
    return q / p if p > 0 else None


def cgroup_cpus(proc_cgroup: Path = PROC_CGROUP, cgroup_root: Path = CGROUP_ROOT) -> tuple[int, str] | None:
    """The cgroup CPU quota as whole CPUs (``floor``, at least 1) and the file it came from, or
    ``None`` where no cgroup of the process sets one (the smallest of its own and its parents')."""
    best: tuple[float, str] | None = None
    for version, folder in _cgroup_dirs(Path(proc_cgroup), Path(cgroup_root)):
        cpus = _quota(version, folder)
        if cpus is not None and (best is None or cpus < best[0]):
            name = "cpu.max" if version == "v2" else "cpu.cfs_quota_us"
            best = (cpus, f"cgroup {version} quota {cpus:g} CPUs, {folder / name}")
    if best is None:
        return None
    return max(1, math.floor(best[0] + 1e-9)), best[1]


def affinity_cpus() -> int | None:
    """CPUs in the process's affinity mask, ``None`` where the system cannot say."""
    try:
        return len(os.sched_getaffinity(0)) or None
    except (AttributeError, OSError):
        return None


def resolve(requested: int | None = None, env: dict[str, str] | None = None,
            proc_cgroup: Path = PROC_CGROUP, cgroup_root: Path = CGROUP_ROOT,
            affinity: int | None | bool = True, machine: int | None = None) -> Allocation:
    """The thread count for this process (module docstring for the order).

    ``env`` defaults to ``os.environ``; ``affinity`` is the mask's CPU count (``True``: read it,
    ``None``: unknown); ``machine`` the CPU count (default ``os.cpu_count()``). Raises
    :class:`UsageError` for a value that is not a positive integer.
    """
    env = os.environ if env is None else env
    if requested is not None:
        return Allocation(_positive(str(requested), "--threads"), "--threads")
    for name in (ENV, OMP):
        value = env.get(name, "").strip()
        if value and not (name == OMP and _WROTE_OMP is not None and value == _WROTE_OMP):  # not apply()'s own
            return Allocation(_positive(value, name), name)
    mask = affinity_cpus() if affinity is True else affinity
    capped = (lambda n, why: Allocation(mask, f"{why}; the CPU affinity mask holds {mask}")
              if mask is not None and mask < n else Allocation(n, why))
    if env.get(SLURM, "").strip():
        return capped(_positive(env[SLURM], SLURM), SLURM)
    quota = cgroup_cpus(proc_cgroup, cgroup_root)
    if quota is not None:
        return capped(*quota)
    if mask is not None:
        return Allocation(mask, "CPU affinity mask")
    return Allocation(max(1, machine or os.cpu_count() or 1), "the machine's CPUs")


_CURRENT: Allocation | None = None
_WROTE_OMP: str | None = None  # the OMP_NUM_THREADS apply() wrote (not the user's own)


def apply(alloc: Allocation) -> Allocation:
    """Use ``alloc`` in this process (module docstring): torch's intra-op threads and
    :func:`current`. Returns ``alloc``."""
    global _CURRENT, _WROTE_OMP
    _CURRENT = alloc
    if "torch" in sys.modules:
        import torch

        if torch.get_num_threads() != alloc.threads:
            torch.set_num_threads(alloc.threads)
    else:
        os.environ[OMP] = _WROTE_OMP = str(alloc.threads)
    from threadpoolctl import threadpool_limits

    threadpool_limits(alloc.threads, user_api="blas")
    return alloc


def shared(alloc: Allocation, processes: int) -> Allocation:
    """``alloc`` divided among ``processes`` processes of one node (each at least 1 thread):
    what each of ``score -j N``'s workers, or each ``torchrun`` process of a node, runs. What the
    user asked for with ``--threads`` is per process and kept."""
    if processes <= 1 or alloc.source == "--threads":
        return alloc
    return Allocation(max(1, alloc.threads // processes), f"{alloc.source}, shared by {processes} processes")


def current() -> Allocation | None:
    """The allocation :func:`apply` was last given, ``None`` before."""
    return _CURRENT


def io_thread() -> bool:
    """Whether windowed work may use a second thread for reading and writing beside its own:
    not when the allocation (if one was applied) is a single thread."""
    return _CURRENT is None or _CURRENT.threads > 1


class Inline(Executor):
    """An executor that runs each task at once on the calling thread (what a one-thread
    allocation uses instead of an I/O thread): same results and errors, no overlap."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        f: Future = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as e:  # handed to the caller by result(), as a thread's would be
            f.set_exception(e)
        return f


def io_executor() -> Executor:
    """One I/O thread (``ThreadPoolExecutor(1)``), or :class:`Inline` where :func:`io_thread` is
    false. Use as a context manager."""
    return ThreadPoolExecutor(1) if io_thread() else Inline()
