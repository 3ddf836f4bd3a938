"""When an adaptation stops: the loss of its held-out tiles, and the plateau rule on it."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from .losses import TrainPhysics
from .tiles import tiles_context

HOLDOUT_GAIN = 0.01  # a held-out loss counts as better when it is at least 1 % under the best so far


def plateaued(held: list[float], patience: int, gain: float = HOLDOUT_GAIN) -> bool:
    """True when the last ``patience`` of the held-out losses ``held`` (in order) were none of
    them at least ``gain`` (relative) under the best loss before them."""
    best, since = math.inf, 0
    for v in held:
        if v < best * (1 - gain):
            best, since = v, 0
        else:
            since += 1
    return since >= patience


def held_loss(net: Callable[..., torch.Tensor], held: list[dict], loss, phys: list[TrainPhysics],
              dev: torch.device, seed: int) -> float:
    """The mean loss of the ``held`` tiles, without gradients, under EI transforms and noise drawn
    afresh from ``seed`` at every call (the same draws each time, so two calls differ only by the
    network)."""
    gen = torch.Generator().manual_seed(seed + 3)
    dev_gen = torch.Generator(device=dev).manual_seed(seed + 4)
    total = 0.0
    with torch.no_grad():
        for t in held:
            total += float(sum(loss(tiles_context(net, [t], phys[t["scene"]], gen, dev_gen, dev)).values()))
    return total / len(held)
