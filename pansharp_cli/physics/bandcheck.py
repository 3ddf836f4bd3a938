"""Bands that are not spectral bands the pan can sharpen: constant ones, and ones against the pan.

An alpha or mask channel (255 everywhere) in a delivery passes every check of the pairing, and
a fusion then treats it as a colour: the pan's detail is injected into it, the metrics average
it in. A band whose values fall where the pan's rise (a wrong band order, an index product)
gets detail of the wrong sign. Both are found on a sample of the scene: the windows that the
MTF estimate reads (:func:`io.sampling.sample_windows`, at most 16 of 512² pan pixels), with
the pan averaged over each MS pixel's r×r footprint.

Conventions: a band is constant when its valid sampled values span less than ``CONSTANT`` in
[0, 1] units (the file's value / its scale); it is against the pan when its Pearson correlation
with the averaged pan, over valid pixels, is below ``NEGATIVE``.
"""

from __future__ import annotations

import numpy as np

from ..errors import PansharpError
from ..tiling.grid import Grid

CONSTANT = 1e-6  # spread of values, [0, 1] units
NEGATIVE = -0.2  # Pearson correlation with the pan at the MS scale


def band_stats(windows, ratio: int, phase: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per band: (min, max, correlation with the pan averaged over each LR pixel's r×r footprint, :meth:`tiling.grid.Grid.box_means`) over valid pixels of
    ``windows`` (each ``(ms (C, h, w), ms_valid (h, w), pan (1, H, W), pan_valid (H, W))``,
    numpy arrays or CPU tensors, ``H ≈ r·h``). Returns three ``(C,)`` float64 arrays; the
    correlation is NaN where a band or the pan has no spread; ``phase`` the MS grid's
    (``ScenePair.lr_phase``). No torch: ``pansharp info`` runs it."""
    xs, ys = [], []
    for ms, mv, pan, pv in windows:
        ms, mv, pan, pv = (np.asarray(a) for a in (ms, mv, pan, pv))
        # the pan over each LR pixel's footprint on the grid the MS is read on (tiling.grid),
        # for the LR pixels whose whole footprint lies in the pan window
        ok = pv.astype(np.float64)
        grid = Grid(ratio, phase)
        pan_lr, (i0, j0) = grid.box_means(pan[0].astype(np.float64) * ok)
        frac, _ = grid.box_means(ok)
        h, w = min(pan_lr.shape[0], ms.shape[-2] - i0), min(pan_lr.shape[1], ms.shape[-1] - j0)
        pan_lr, frac = pan_lr[:h, :w], frac[:h, :w]
        keep = mv[i0:i0 + h, j0:j0 + w] & (frac > 0.999)
        xs.append(ms[:, i0:i0 + h, j0:j0 + w][:, keep].astype(np.float64))
        ys.append((pan_lr / np.maximum(frac, 1e-12))[keep])
    if not xs:
        raise PansharpError("no window to check the bands on")
    x, y = np.concatenate(xs, 1), np.concatenate(ys)
    if x.shape[1] < 2:
        c = x.shape[0]
        return np.full(c, np.nan), np.full(c, np.nan), np.full(c, np.nan)
    xc, yc = x - x.mean(1, keepdims=True), y - y.mean()
    den = np.sqrt((xc * xc).sum(1) * (yc * yc).sum())
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(den > 0, (xc @ yc) / np.where(den > 0, den, 1), np.nan)
    return x.min(1), x.max(1), corr


_STATS: dict[tuple, tuple] = {}


def pair_stats(pair) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`band_stats` of :func:`io.sampling.sample_windows` of a pair, once per pair of files
    as they are (cached by their fingerprints and how they are read, as the MTF estimate is)."""
    from ..io.sampling import read_key, sample_windows

    key = read_key(pair)
    if key not in _STATS:
        _STATS[key] = band_stats(sample_windows(pair), pair.ratio, pair.lr_phase)
    return _STATS[key]


def cached() -> dict[str, dict]:
    """This module's cache by name (what :mod:`physics.ahead` carries from its child)."""
    return {"stats": _STATS}


def check_bands(pair, windows=None) -> list[str]:
    """Refuse a pair with a constant MS band, naming the ``-b`` that selects the others; return
    a note for each band against the pan. ``pair`` is a :class:`pairing.ScenePair`; ``windows``
    default to :func:`io.sampling.sample_windows` of it."""
    lo, hi, corr = pair_stats(pair) if windows is None else band_stats(windows, pair.ratio, pair.lr_phase)
    file_bands = list(pair.ms_bands) if pair.ms_bands else list(range(1, pair.bands + 1))
    constant = [b for b, a, z in zip(file_bands, lo, hi, strict=True) if np.isfinite(a) and z - a < CONSTANT]
    if constant:
        rest = [b for b in file_bands if b not in constant]
        names = ", ".join(map(str, constant))
        fix = (f"select the others with -b {','.join(map(str, rest))}" if rest
               else "no band varies: nothing to sharpen")
        raise PansharpError(f"{pair.ms_path}: band{'s' if len(constant) > 1 else ''} {names} "
                            f"{'are' if len(constant) > 1 else 'is'} constant over the sampled scene "
                            f"(value {lo[file_bands.index(constant[0])]:.4g} of the file's scale): not a spectral "
                            f"band (an alpha or mask channel?); {fix}")
    return [f"{pair.ms_path.name}: band {b} correlates negatively with the pan (r = {c:.2f} at the MS scale): "
            "fusion will inject the pan's detail into it with the wrong sign; check the band order, or leave "
            "it out with -b"
            for b, c in zip(file_bands, corr, strict=True) if np.isfinite(c) and c < NEGATIVE]
