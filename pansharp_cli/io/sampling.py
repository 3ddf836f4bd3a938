"""The sample of a scene that its checks and estimates read (the band check, the MTF estimate, the
phase of its MS grid): a bounded set of windows, read once per pair of files as they are.

Every command reads it at least twice (:func:`physics.bandcheck.check_bands` and
:func:`physics.mtf_estimate.estimate_phase` / ``estimate_pair`` on the same pair), so the last
sample read is kept (one entry: at most 16 windows of 512² pan pixels and their MS), keyed by
:func:`files_key`, the grid the MS is read on and the sample's size. Callers must not write into
the arrays they get.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

from rasterio.windows import Window

from .. import threads
from .pairing import SceneReader

SAMPLE_SIDE, SAMPLE_COUNT = 512, 16  # the sample of a scene that checks and estimates read: windows, pan pixels


def sample_windows(pair, side: int = SAMPLE_SIDE, count: int = SAMPLE_COUNT) -> list[tuple]:
    """A sample of the scene: the whole scene when it is no larger than ``count`` windows of
    ``side`` pan pixels, else ``count`` windows of ``side`` (aligned to the ratio) on an even
    grid over it; each ``(ms (C, h, w), ms_valid (h, w), pan (1, r·h, r·w), pan_valid)``, numpy,
    read with :class:`SceneReader` ([0, 1] units; two readers, one on a thread: at 4096² 0.3 s
    against 0.5 on one). What the MTF estimate and the band checks read; the last one read is kept (module docstring)."""
    key = (*read_key(pair), side, count)
    if _LAST and _LAST[0] == key:
        return _LAST[1]
    r = pair.ratio
    h, w = pair.lr_shape
    if (r * h) * (r * w) <= count * side * side:
        boxes = [(0, 0, w, h)]  # (x, y, width, height) in LR pixels
    else:
        n = max(1, side // r)
        per_axis = max(1, int(math.sqrt(count)))

        def starts(size: int) -> list[int]:
            last = max(0, size - n)
            return sorted({round(last * i / (per_axis - 1)) for i in range(per_axis)}) if per_axis > 1 else [0]

        boxes = [(x, y, min(n, w), min(n, h)) for y in starts(h) for x in starts(w)]
    def read(part: list[tuple[int, int, int, int]]) -> list[tuple]:
        got = []
        with SceneReader(pair) as reader:
            for x, y, bw, bh in part:
                ms, mv = reader.read_ms(Window(x, y, bw, bh))
                pan, pv = reader.read_pan(Window(x * r, y * r, bw * r, bh * r))
                got.append((ms, mv, pan, pv))
        return got

    if len(boxes) < 2 or not threads.io_thread():
        out = read(boxes)
    else:  # two readers, one a thread, each its own datasets: GDAL decodes without the GIL, on both cores
        with ThreadPoolExecutor(1) as pool:
            odd = pool.submit(read, boxes[1::2])
            even = read(boxes[0::2])
            odd = odd.result()
        out = [None] * len(boxes)
        out[0::2], out[1::2] = even, odd
    _LAST[:] = [key, out]
    return out


_LAST: list = []  # [key, windows] of the last sample read


def read_key(pair) -> tuple:
    """:func:`files_key` and the grid the pair's MS is read on (``ms_phase``, ``lr_phase``): what
    the sample, the band statistics and the MTF estimate of a pair are cached by."""
    return (*files_key(pair), pair.ms_phase, pair.lr_phase)

def files_key(pair) -> tuple:
    """A pair of files as they are (paths, fingerprints) and how they are read: what a sample or
    an estimate of the pair depends on, for the caches of this module and of
    :mod:`physics.mtf_estimate` (its grid's phase aside)."""
    from .fsutil import fingerprint

    return (str(pair.ms_path.resolve()), fingerprint(pair.ms_path), str(pair.pan_path.resolve()),
            fingerprint(pair.pan_path), pair.ratio, pair.ms_bands, pair.ms_block, pair.align, pair.ms_radiometry.scale,
            pair.pan_radiometry.scale)
