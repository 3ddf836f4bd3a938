"""Learning-rate schedules of an adaptation: a function of the step alone, so that a resumed
run continues exactly where it stopped (no scheduler state to checkpoint)."""

from __future__ import annotations

import math

SCHEDULES = ("constant", "cosine")
WARMUP = 0.05  # share of the steps of the cosine schedule's linear warm-up
FLOOR = 1 / 50  # the cosine schedule's last learning rate, relative to the peak


def learning_rate(lr: float, schedule: str, step: int, steps: int) -> float:
    """The learning rate of step ``step`` (0-based) of ``steps``: ``lr`` throughout when
    ``constant``; with ``cosine``, a linear warm-up from ``lr/10`` over the first
    :data:`WARMUP` of the steps, then a cosine decay from ``lr`` to ``lr·FLOOR`` at the last step.

    Measured on the real scenes (benchmarks/results/adapt_speed.md): at 150 steps it moves ERGAS
    and SAM by under 2 % either way, so the default stays constant."""
    if schedule == "constant":
        return lr
    if schedule != "cosine":
        raise ValueError(f"unknown schedule {schedule!r}")
    warm = max(1, round(WARMUP * steps))
    if step < warm:
        return lr * (0.1 + 0.9 * step / warm)
    t = min(1.0, (step - warm) / max(1, steps - warm - 1))
    low = lr * FLOOR
    return low + (lr - low) * 0.5 * (1 + math.cos(math.pi * t))
