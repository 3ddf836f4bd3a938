"""The one place that walks grids: covering cells (the last ones clipped), whole tiles, and
windows with a halo aligned to the resolution ratio, for bounded-memory scene processing.
Inference, scoring, preparation, adaptation, block reads and the network's own cache tiles
all walk their grids here.

Convention: window origins and halos are multiples of the ratio ``r`` in pan pixels, so the
LR window ``[row0/r, ceil(row1/r))`` decimates exactly like the whole image (index-0 phase).
A halo at least as wide as every operator's support makes the result independent of the
window size; at the scene border the halo is clipped, and operators pad at the true edge,
exactly as on the whole image.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

from rasterio.windows import Window

from ..errors import PansharpError


@dataclass(frozen=True)
class SceneWindow:
    """One processing window.

    ``core``: the pan-grid region this window produces. ``read``: ``core`` plus the halo,
    clipped to the scene (pan grid). ``read_lr``: the LR-grid window covering ``read``.
    ``inner``: (row, col) slices of ``core`` inside the arrays read for ``read``;
    ``inner_lr``: the same for the LR core inside ``read_lr``.
    """

    core: Window
    read: Window
    read_lr: Window
    inner: tuple[slice, slice]
    inner_lr: tuple[slice, slice]


def round_up(n: int, multiple: int) -> int:
    return int(math.ceil(n / multiple) * multiple)


def spans(length: int, size: int) -> list[tuple[int, int]]:
    """``[start, stop)`` spans of ``size`` covering ``[0, length)`` in order, the last one clipped."""
    if size <= 0:
        raise PansharpError(f"a grid step must be positive, got {size}")
    return [(a, min(a + size, length)) for a in range(0, length, size)]


def cells(height: int, width: int, size: int) -> Iterator[tuple[tuple[int, int], tuple[int, int]]]:
    """Row-major cells ``((r0, r1), (c0, c1))`` of ``size``² covering a ``height × width`` grid
    (the last row and column of cells clipped)."""
    cols = spans(width, size)
    for rows in spans(height, size):
        for c in cols:
            yield rows, c


def with_halo(start: int, stop: int, halo: int, length: int) -> tuple[int, int]:
    """``[start, stop)`` widened by ``halo`` on both sides, clipped to ``[0, length)``."""
    return max(0, start - halo), min(length, stop + halo)


def whole_tiles(height: int, width: int, side: int, offset: int = 0) -> list[tuple[int, int]]:
    """Row-major origins ``(y, x)`` of the ``side``² tiles of stride ``side`` from ``(offset,
    offset)`` that lie wholly inside a ``height × width`` grid (none when it is smaller)."""
    if side <= 0:
        raise PansharpError(f"a tile side must be positive, got {side}")
    return [(y, x) for y in range(offset, height - side + 1, side) for x in range(offset, width - side + 1, side)]


def iter_blocks(height: int, width: int, size: int) -> Iterator[Window]:
    """Row-major windows of at most ``size``×``size`` covering a raster."""
    for (r0, r1), (c0, c1) in cells(height, width, size):
        yield Window(c0, r0, c1 - c0, r1 - r0)


def iter_scene_windows(shape: tuple[int, int], ratio: int, size: int, halo: int) -> Iterator[SceneWindow]:
    """Row-major windows over a ``shape = (H, W)`` pan grid.

    Args:
        shape: pan size.
        ratio: resolution ratio ``r``.
        size: core side in pan pixels (rounded up to a multiple of ``r``).
        halo: halo width in pan pixels (rounded up to a multiple of ``r``).
    """
    if size <= 0:
        raise PansharpError(f"window size must be positive, got {size}")
    H, W = shape
    size, halo = round_up(size, ratio), round_up(max(halo, 0), ratio)
    h, w = math.ceil(H / ratio), math.ceil(W / ratio)
    for (r0, r1), (c0, c1) in cells(H, W, size):
        rr0, rr1 = with_halo(r0, r1, halo, H)
        cc0, cc1 = with_halo(c0, c1, halo, W)
        lr0, lr1 = rr0 // ratio, min(h, math.ceil(rr1 / ratio))
        lc0, lc1 = cc0 // ratio, min(w, math.ceil(cc1 / ratio))
        core_lr_r0, core_lr_r1 = r0 // ratio, math.ceil(r1 / ratio)
        core_lr_c0, core_lr_c1 = c0 // ratio, math.ceil(c1 / ratio)
        yield SceneWindow(
            core=Window(c0, r0, c1 - c0, r1 - r0),
            read=Window(cc0, rr0, cc1 - cc0, rr1 - rr0),
            read_lr=Window(lc0, lr0, lc1 - lc0, lr1 - lr0),
            inner=(slice(r0 - rr0, r1 - rr0), slice(c0 - cc0, c1 - cc0)),
            inner_lr=(slice(core_lr_r0 - lr0, core_lr_r1 - lr0), slice(core_lr_c0 - lc0, core_lr_c1 - lc0)),
        )


def count_windows(shape: tuple[int, int], ratio: int, size: int) -> int:
    size = round_up(size, ratio)
    return math.ceil(shape[0] / size) * math.ceil(shape[1] / size)
