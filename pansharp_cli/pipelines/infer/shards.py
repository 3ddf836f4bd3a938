"""Shards of a batch: ``--shard K/N`` or ``--shard auto`` (K and N from a job array's
environment), and which scenes shard K holds."""

from __future__ import annotations

import os
import zlib
from collections.abc import Mapping
from typing import TYPE_CHECKING

from ...errors import UsageError

if TYPE_CHECKING:
    from .batch import ListedScene

SHARD_MAX = 10_000_000  # more shards than any scheduler's array (Slurm's MaxArraySize is at most 4,000,001)
COUNT_VAR = "PANSHARP_SHARD_COUNT"  # the number of tasks where the scheduler does not say it (Kubernetes, AWS Batch)
SLURM = ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_MAX", "SLURM_ARRAY_TASK_STEP",
         "SLURM_ARRAY_TASK_COUNT")
ZERO_BASED = ("JOB_COMPLETION_INDEX", "AWS_BATCH_JOB_ARRAY_INDEX")  # Kubernetes indexed Jobs, AWS Batch arrays


def parse_shard(text: str, env: Mapping[str, str] | None = None) -> tuple[int, int]:
    """``"K/N"`` → ``(K, N)``, ``1 ≤ K ≤ N``, or ``"auto"`` → :func:`shard_from_env` of ``env``
    (default ``os.environ``); raises :class:`UsageError` naming ``--shard``."""
    if text.strip().lower() == "auto":
        return shard_from_env(os.environ if env is None else env)
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise UsageError(f"--shard {text!r}: expected K/N, two whole numbers (shard K of N, K from 1 to N), "
                         "or auto") from None
    return _checked(k, n, f"--shard {text}")


def _checked(k: int, n: int, what: str) -> tuple[int, int]:
    if not 1 <= n <= SHARD_MAX:
        raise UsageError(f"{what}: N must be from 1 to {SHARD_MAX:,} (no job array has more tasks; got {n:,})")
    if not 1 <= k <= n:
        raise UsageError(f"{what}: K must be from 1 to N (got shard {k} of {n})")
    return k, n


def _int(env: Mapping[str, str], name: str) -> int:
    try:
        return int(env[name])
    except ValueError:
        raise UsageError(f"--shard auto: {name}={env[name]!r} is not a whole number") from None


def shard_from_env(env: Mapping[str, str]) -> tuple[int, int]:
    """``(K, N)`` of this task of a job array, from its scheduler's variables:

    - Slurm (``sbatch --array=A-B[:S]``): K = (``SLURM_ARRAY_TASK_ID`` − ``SLURM_ARRAY_TASK_MIN``)
      / ``SLURM_ARRAY_TASK_STEP`` + 1, N = ``SLURM_ARRAY_TASK_COUNT``; an array whose indices are
      not evenly spaced (``--array=1,4,9``) is refused (its tasks cannot be numbered 1 … N here).
    - Kubernetes indexed Jobs (``JOB_COMPLETION_INDEX``, from 0) and AWS Batch array jobs
      (``AWS_BATCH_JOB_ARRAY_INDEX``, from 0): K = index + 1, N = ``PANSHARP_SHARD_COUNT``, which
      the job sets to its completions or array size (neither scheduler tells a task that).

    Raises :class:`UsageError` naming the variables when none is set or they contradict.
    """
    if "SLURM_ARRAY_TASK_ID" in env:
        missing = [v for v in SLURM if v not in env and v != "SLURM_ARRAY_TASK_STEP"]
        if missing:
            raise UsageError(f"--shard auto: SLURM_ARRAY_TASK_ID is set but not {', '.join(missing)}: "
                             "give --shard K/N")
        i, lo, hi, count = (_int(env, v) for v in ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_MIN",
                                                    "SLURM_ARRAY_TASK_MAX", "SLURM_ARRAY_TASK_COUNT"))
        step = _int(env, "SLURM_ARRAY_TASK_STEP") if "SLURM_ARRAY_TASK_STEP" in env else 1
        if step < 1 or (i - lo) % step or (hi - lo) // step + 1 != count or (hi - lo) % step:
            raise UsageError(f"--shard auto: the Slurm array's indices are not {lo}, {lo + step}, … {hi} "
                             f"({count} tasks, step {step}); give --shard K/N for an unevenly spaced array")
        return _checked((i - lo) // step + 1, count, f"--shard auto (SLURM_ARRAY_TASK_ID={i})")
    for name in ZERO_BASED:
        if name in env:
            if COUNT_VAR not in env:
                raise UsageError(f"--shard auto: {name} is set but not {COUNT_VAR}: set it to the number of "
                                 "tasks (the Job's completions, the array's size)")
            return _checked(_int(env, name) + 1, _int(env, COUNT_VAR), f"--shard auto ({name}={env[name]})")
    raise UsageError("--shard auto: no job array found (none of SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX, "
                     "AWS_BATCH_JOB_ARRAY_INDEX is set); give --shard K/N")


def shard_of(key: str, n: int) -> int:
    """The shard (1 … ``n``) a scene belongs to: CRC-32 of its key modulo ``n``, plus 1.

    It depends on the key alone, so a scene stays in its shard however the folder or list
    around it changes (shards started at different times never overlap or leave a gap).
    """
    return zlib.crc32(key.encode("utf-8")) % n + 1


def select_shard(listed: list[ListedScene], k: int, n: int) -> list[ListedScene]:
    """The scenes of shard ``k`` of ``n`` (:func:`shard_of`), in their listed order."""
    return [x for x in listed if shard_of(x.key, n) == k]
