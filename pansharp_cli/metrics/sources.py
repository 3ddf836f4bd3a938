"""Rasters read window by window for :mod:`metrics.tiled`: in memory or from files, with the scene's
padding rule applied by index past its edges.

Convention: ``reflect`` mirrors about the edge pixel (index −k reads k, as
``torch.nn.functional.pad``), ``circular`` wraps (−k reads H − k); positions beyond one
reflection are clamped, which no in-scene output of a kernel narrower than the scene reads.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from rasterio.windows import Window

from .fullres import extend_index
from ..io.rasters import Radiometry, read_window

ReadFn = Callable[[int, int, int, int], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Source:
    """A raster read by window: ``read(r0, r1, c0, c1)`` → ``(C, r1−r0, c1−c0)`` float64 on [0, 1]
    and its ``(r1−r0, c1−c0)`` validity, for ``0 ≤ r0 < r1 ≤ height`` (columns alike)."""

    height: int
    width: int
    bands: int
    read: ReadFn


def array_source(a: np.ndarray, valid: np.ndarray | None = None) -> Source:
    """A :class:`Source` over an in-memory ``(C, H, W)`` array (tests, the Python API)."""
    ok = np.ones(a.shape[1:], bool) if valid is None else valid
    data = np.where(ok, a, 0).astype(np.float64)
    return Source(a.shape[1], a.shape[2], a.shape[0],
                  lambda r0, r1, c0, c1: (data[:, r0:r1, c0:c1], ok[r0:r1, c0:c1]))


def _extend(idx: np.ndarray, n: int, padding: str) -> np.ndarray:
    return extend_index(torch.from_numpy(idx), n, padding).numpy()


def _runs(sorted_idx: np.ndarray) -> list[tuple[int, int]]:
    breaks = np.flatnonzero(np.diff(sorted_idx) != 1) + 1
    return [(int(s[0]), int(s[-1]) + 1) for s in np.split(sorted_idx, breaks)]


def read_extended(src: Source, r0: int, r1: int, c0: int, c1: int, padding: str
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows ``[r0, r1)`` × cols ``[c0, c1)``, which may pass the edges, under the padding rule.

    Returns ``(data (C, n, m), valid (n, m), inside (n, m))``: outside positions hold the
    pixel the rule maps them to (and its validity); ``inside`` marks the scene's own pixels.
    """
    rows, cols = np.arange(r0, r1), np.arange(c0, c1)
    mr, mc = _extend(rows, src.height, padding), _extend(cols, src.width, padding)
    ur, uc = np.unique(mr), np.unique(mc)
    data = np.zeros((src.bands, len(ur), len(uc)))
    valid = np.zeros((len(ur), len(uc)), bool)
    ir = 0
    for a, b in _runs(ur):
        ic = 0
        for c, d in _runs(uc):
            arr, ok = src.read(a, b, c, d)
            data[:, ir: ir + b - a, ic: ic + d - c] = arr
            valid[ir: ir + b - a, ic: ic + d - c] = ok
            ic += d - c
        ir += b - a
    pr, pc = np.searchsorted(ur, mr), np.searchsorted(uc, mc)
    inside = ((rows >= 0) & (rows < src.height))[:, None] & ((cols >= 0) & (cols < src.width))[None]
    return data[:, pr][:, :, pc], valid[pr][:, pc], inside


def read_clipped(src: Source, r0: int, r1: int, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``[r0, r1)`` × cols ``[c0, c1)``; positions outside the source are 0 and invalid."""
    data = np.zeros((src.bands, r1 - r0, c1 - c0))
    valid = np.zeros((r1 - r0, c1 - c0), bool)
    a, b, c, d = max(r0, 0), min(r1, src.height), max(c0, 0), min(c1, src.width)
    if a < b and c < d:
        arr, ok = src.read(a, b, c, d)
        data[:, a - r0: b - r0, c - c0: d - c0] = arr
        valid[a - r0: b - r0, c - c0: d - c0] = ok
    return data, valid


def file_source(ds, path: Path, rad: Radiometry, rows: tuple[int, int], cols: tuple[int, int],
                 offset: tuple[int, int], bands: list[int] | None = None) -> Source:
    """A :class:`Source` over the pan-grid range ``rows × cols`` of an open file whose
    pixel ``(i, j)`` is pan pixel ``(i − offset[0], j − offset[1])``."""
    nodata = ds.nodata

    def read(r0: int, r1: int, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray]:
        win = Window(cols[0] + c0 + offset[1], rows[0] + r0 + offset[0], c1 - c0, r1 - r0)
        a = read_window(ds, win, path, bands)
        valid = np.isfinite(a).all(0) if np.issubdtype(a.dtype, np.floating) else np.ones(a.shape[1:], bool)
        if nodata is not None and not math.isnan(nodata):
            valid &= ~(a == nodata).any(0)
        x = rad.to_unit(a).astype(np.float64)
        x[:, ~valid] = 0
        return x, valid

    return Source(rows[1] - rows[0], cols[1] - cols[0], len(bands) if bands else ds.count, read)


def reader_source(read, rows: tuple[int, int], cols: tuple[int, int], bands: int) -> Source:
    """A :class:`Source` over the range ``rows × cols`` of a :class:`pairing.SceneReader` method
    (``read_pan`` on the pan grid, ``read_ms`` on the LR grid), which maps its files to [0, 1]."""
    def window(r0: int, r1: int, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray]:
        a, ok = read(Window(cols[0] + c0, rows[0] + r0, c1 - c0, r1 - r0))
        return a.astype(np.float64), ok

    return Source(rows[1] - rows[0], cols[1] - cols[0], bands, window)
