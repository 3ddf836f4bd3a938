"""The degradations of Wald's protocol (``prepare --mode reduced``): pansharp's, and the
toolboxes' (``--protocol toolbox``; Vivone et al., "A new benchmark based on recent advances in
multispectral pansharpening", IEEE GRSM 2021, and its MATLAB toolbox).

* ``tool``: each MS band through its Gaussian MTF (taps to :func:`kernels.kernel_radius`),
  sampled at the LR grid's centres (:func:`operators.a_sr_on`); the pan through its own Gaussian
  MTF, sampled at the MS pixels' centres.
* ``toolbox``: each band's Gaussian matched to its Nyquist gain at 41 taps, sampled at pixel
  ``r/2`` of each block (the grid ``prepare`` gives it); the pan reduced by an anti-aliased bicubic
  (MATLAB ``imresize``'s stretched Keys cubic, :meth:`tiling.grid.Grid.reduce_cubic`) at the MS
  pixels' centres, without its MTF.

Shapes: ``ref (1, C, h, w)`` the MS (the reference), ``pan (1, 1, r·h, r·w)``, masks ``(h, w)``
and ``(r·h, r·w)`` bool (True: valid); outputs numpy ``(C, h', w')`` and ``(1, h, w)`` float32,
NaN where an invalid pixel enters a kernel.
"""

from __future__ import annotations

import numpy as np
import torch

from . import operators as physics
from ..choices import PROTOCOLS
from ..errors import UsageError

DESCRIPTION = {
    "tool": "MS: each band's Gaussian MTF (taps to kernel_radius), sampled at the LR centres; pan: its own Gaussian "
            "MTF, sampled at the MS pixels' centres",
    "toolbox": "the toolboxes' Wald protocol (Vivone et al., IEEE GRSM 2021, and its MATLAB toolbox): MS: each band's "
               "Gaussian matched to its Nyquist gain, 41 taps, sampled at pixel r/2 of each r x r block; pan: bicubic "
               "reduction with anti-aliasing (MATLAB imresize's stretched Keys cubic, a = -0.5), at the MS pixels' "
               "centres, no MTF",
}
TOOLBOX_TAPS = 41


def check(protocol: str, mode: str, lr_phase: str) -> None:
    """Refuse a protocol ``prepare`` cannot apply: :class:`UsageError` naming the option."""
    if protocol not in PROTOCOLS:
        raise UsageError(f"--protocol {protocol!r}: choose from {', '.join(PROTOCOLS)}")
    if protocol == "toolbox" and mode != "reduced":
        raise UsageError(f"--protocol toolbox degrades a real pair for Wald's protocol: it needs --mode reduced, "
                         f"not {mode}")
    if protocol == "toolbox" and lr_phase.strip().lower() != "toolbox":
        raise UsageError(f"--protocol toolbox decimates the MS at pixel r/2 of each block (--lr-phase toolbox); "
                         f"drop --lr-phase {lr_phase} or use --protocol tool")


def degrade(ref: torch.Tensor, pan: torch.Tensor, ms_valid: np.ndarray, pan_valid: np.ndarray, ms_sigmas, mtf,
            lr_grid, pan_grid, protocol: str) -> tuple[np.ndarray, np.ndarray]:
    """One tile degraded by ``protocol`` (module docstring): ``(ms, pan)``; ``lr_grid`` the grid
    the reduced MS is sampled on, ``pan_grid`` the MS's own (where the reduced pan's pixels sit)."""
    radius = TOOLBOX_TAPS // 2 if protocol == "toolbox" else None

    def reduce_pan(x):
        if protocol == "toolbox":
            return pan_grid.reduce_cubic(x)
        return physics.a_sr_on(x, (mtf.pan_sigma(),), pan_grid, mtf.padding)

    ms = physics.a_sr_on(ref, ms_sigmas, lr_grid, mtf.padding, radius)[0].numpy()
    low = reduce_pan(pan)[0].numpy()
    if not (pan_valid.all() and ms_valid.all()):
        bad_ms = physics.a_sr_on(torch.from_numpy(~ms_valid).float()[None, None], ms_sigmas[:1], lr_grid,
                                 mtf.padding, radius)
        bad_pan = reduce_pan(torch.from_numpy(~pan_valid).float()[None, None]).abs()
        ms[:, ~physics.valid_after_blur(bad_ms[0, 0]).numpy()] = np.nan
        low[:, ~physics.valid_after_blur(bad_pan[0, 0]).numpy()] = np.nan
    return ms, low
