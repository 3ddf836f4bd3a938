"""A training objective by name: a measurement-consistency or competitor loss, plus EI.

:mod:`learn.losses` holds the paper's own terms (GDD, MC, SURE, EI), :mod:`learn.competitors` the losses of
the methods it compares with (importing :mod:`learn.losses`); this module imports both, so neither
needs the other's registry.
"""

from __future__ import annotations

from . import competitors
from ..choices import LOSSES
from ..errors import PansharpError
from ..transforms.groups import Group
from .losses import CompositeLoss, EILoss, GDDLoss, Loss



def build_loss(name: str, group: str | None, range_fraction: float = 0.1, ei_weight: float = 1.0,
               bands: int = 4) -> CompositeLoss:
    """``name`` ∈ :data:`LOSSES`, plus EI under ``group`` (None or ``"none"`` for no EI).
    ``bands`` sizes the networks some losses own (PanGan's discriminators)."""
    makers = {"gdd": lambda: GDDLoss("tv"), "mc": lambda: GDDLoss("mse"),
              "spectral": lambda: GDDLoss("none"),
              "zpnn": competitors.ZPNNLoss, "ssq": competitors.SSQLoss,
              "pangan": lambda: competitors.PanGanLoss(bands),
              "wald": competitors.WaldLoss, "supervised": competitors.SupervisedLoss}
    if name not in makers:
        raise PansharpError(f"unknown loss {name!r}; choose from {', '.join(LOSSES)}")
    parts: list[Loss] = [makers[name]()]
    if group not in (None, "none"):
        parts.append(EILoss(Group(group, range_fraction), ei_weight))
    return CompositeLoss(parts)
