"""A cache of decoded raster blocks, so that overlapping windows decode each block once.

Why: a window with a halo is never aligned to the file's blocks, and GDAL (3.10) decodes a read
that covers whole blocks straight into the caller's buffer without keeping them: the halo's
neighbouring blocks are decoded again by the next window. On a 4096² DEFLATE pan read in 1,024-pixel
windows with a 28-pixel halo, that is 1.45 s against 0.8 s for the file once (benchmarks/vs_gdal.py's
scene, 2026-12-24, issue 33). A scene reader (:class:`io.pairing.SceneReader`) sizes the cache to
what a row-by-row scan reads again; a scene read twice (a statistics pass, then the fusing) spills
(below) rather than decode it twice.

Convention: the cache's unit is a *chunk*, a whole number of the file's blocks at least
:data:`MIN_CHUNK` pixels on each side (a striped file's one-row blocks would otherwise make a
read per row), clipped at the raster's edge; chunks are indexed by ``(row, col)`` of that chunk
grid. Values are returned as a fresh array, exactly as ``ds.read(indexes, window=...)`` would
(the same dtype); the cache holds at most ``limit`` bytes, evicting the least recently used chunk.

Spilling (:meth:`BlockCache.spill`, for a scene read twice: a statistics pass, then the fusing):
every chunk decoded is also written, as it is in memory, to an anonymous temporary file (unlinked
when made, so nothing is left behind even by a killed run), and a chunk evicted then asked for
again is read back from it instead of decoded: a copy from the page cache instead of inflating
DEFLATE (an 8192² uint16 pan: 2.8 s to decode). The file holds the decoded scene (2 bytes a pixel
a band for uint16); it is made only where the temporary folder has four times that free.

Memory: the cache holds the rows a scan's halos read again, not the scene (its reader sizes it),
in one buffer of ``limit`` bytes made at the first read and cut into chunk slots (an edge chunk
fills the top-left of its slot). Held chunks kept one array each instead, evicted and made again
row after row between a scan's large transient buffers, left glibc's heap fragmented: ``pansharp
score``'s peak RSS grew with the scene, 0.83–0.95 GB at 4096² and 1.33 GB at 8192² of which about
0.42 GB was live (``malloc_trim`` from a monitoring thread); with the pool 0.63–0.67 / 0.69 GB
(2026-12-24, ``docs/measurements/score-scale.md``; 8192² perhaps 5–15 % slower).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np
from rasterio.windows import Window

from .rasters import read_window

MIN_CHUNK = 256  # pixels: a chunk spans whole blocks and at least this much on each side


def chunk_shape(block: tuple[int, int], shape: tuple[int, int]) -> tuple[int, int]:
    """The chunk ``(h, w)`` for a file of ``block = (bh, bw)`` blocks and raster ``shape``:
    the least multiple of each block side that is ≥ :data:`MIN_CHUNK`, at most the raster's side."""
    return tuple(min(max(1, -(-MIN_CHUNK // b)) * b, n) for b, n in zip(block, shape))


class BlockCache:
    """Windowed reads of ``indexes`` of ``ds`` through a least-recently-used cache of chunks.

    ``read(window)`` equals ``ds.read(indexes, window=window)`` for a window inside the raster
    (others are read directly). Safe to call from several threads (one lock around the cache;
    the dataset is read under it too, one call at a time). ``limit`` (bytes) may be changed
    before the first read.
    """

    def __init__(self, ds, path: Path, indexes: list[int] | None, limit_bytes: int):
        self._ds, self._path, self._indexes = ds, path, indexes
        self._shape = (ds.height, ds.width)
        self._chunk = chunk_shape(ds.block_shapes[0], self._shape)
        self._dtype = np.dtype(ds.dtypes[0])
        self._bands = len(indexes) if indexes else ds.count
        self.limit = limit_bytes  # may be changed before the first read
        self._pool: np.ndarray | None = None  # (slots, bands, ch, cw), made at the first read
        self._chunks: OrderedDict[tuple[int, int], tuple[int, tuple[int, int]]] = OrderedDict()  # slot, shape
        self._free: list[int] = []
        self._lock = threading.Lock()
        self.decoded = 0  # chunks read from the file (a measure for tests and benchmarks)
        self._spill = None  # the spill file (spill()), and the chunks written to it
        self._spilled: set[tuple[int, int]] = set()

    def spill(self, folder: str | Path | None = None) -> bool:
        """Keep every chunk decoded from now on in an anonymous file in ``folder`` (default: the
        system's temporary folder, ``TMPDIR``), read back instead of decoded again (module
        docstring). Returns whether it does: False where the folder has less than four times the
        decoded scene free."""
        folder = Path(folder) if folder is not None else Path(tempfile.gettempdir())
        if self._spill is None and shutil.disk_usage(folder).free >= 4 * self.row_bytes * self._shape[0]:
            self._spill = tempfile.TemporaryFile(dir=folder)
        return self._spill is not None

    def close(self) -> None:
        """Drop the cached chunks and the spill file."""
        with self._lock:
            self._chunks.clear()
            self._pool, self._free = None, []
            if self._spill is not None:
                self._spill.close()
                self._spill, self._spilled = None, set()

    def _slot(self, key: tuple[int, int]) -> int:  # the spill file's byte offset of chunk ``key``
        (ch, cw), cols = self._chunk, -(-self._shape[1] // self._chunk[1])
        return (key[0] * cols + key[1]) * ch * cw * self._bands * self._dtype.itemsize

    def _keep(self, key: tuple[int, int], a: np.ndarray) -> None:
        """Write chunk ``key`` to the spill file. Where that fails (a disk filled since
        :meth:`spill` looked), spilling stops and later reads decode the file again: the values
        are the same either way."""
        try:
            view, at = memoryview(a).cast("B"), self._slot(key)
            while view:
                n = os.pwrite(self._spill.fileno(), view, at)
                view, at = view[n:], at + n
        except OSError:
            self._spill.close()
            self._spill, self._spilled = None, set()
            return
        self._spilled.add(key)

    def _unspill(self, key: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
        a = np.empty((self._bands, *shape), self._dtype)
        view, at, fd = memoryview(a).cast("B"), self._slot(key), self._spill.fileno()
        while view:
            n = os.preadv(fd, [view], at)
            if n <= 0:
                raise OSError(f"spill file of {self._path}: short read")
            view, at = view[n:], at + n
        return a

    @property
    def shape(self) -> tuple[int, int]:
        """The raster's ``(height, width)``."""
        return self._shape

    @property
    def chunk(self) -> tuple[int, int]:
        """The chunk's ``(h, w)`` (:func:`chunk_shape`)."""
        return self._chunk

    @property
    def row_bytes(self) -> int:
        """Decoded bytes of one raster row, every band read."""
        return self._shape[1] * self._bands * self._dtype.itemsize

    @property
    def cached_bytes(self) -> int:
        """Bytes of the chunks held now (at most ``limit``)."""
        return sum(self._bands * h * w for _, (h, w) in self._chunks.values()) * self._dtype.itemsize

    def _slot_for(self, key: tuple[int, int]) -> int | None:
        """A free slot of the pool for chunk ``key`` (the least recently used chunk evicted if
        none is free); ``None`` where the limit holds no chunk."""
        if self._pool is None:
            (ch, cw), item = self._chunk, self._dtype.itemsize
            slots = self.limit // (self._bands * ch * cw * item)
            self._pool = np.empty((slots, self._bands, ch, cw), self._dtype)
            self._free = list(range(slots - 1, -1, -1))
        if not self._free:
            if not self._chunks:
                return None
            _, (slot, _) = self._chunks.popitem(last=False)
            self._free.append(slot)
        return self._free.pop()

    def _get(self, key: tuple[int, int]) -> np.ndarray:
        held = self._chunks.get(key)
        if held is not None:
            self._chunks.move_to_end(key)
            slot, (h, w) = held
            return self._pool[slot, :, :h, :w]
        (ch, cw), (h, w) = self._chunk, self._shape
        r0, c0 = key[0] * ch, key[1] * cw
        shape = (min(ch, h - r0), min(cw, w - c0))
        if key in self._spilled:
            a = self._unspill(key, shape)
        else:
            a = read_window(self._ds, Window(c0, r0, shape[1], shape[0]), self._path, self._indexes)
            self.decoded += 1
            if self._spill is not None:
                self._keep(key, np.ascontiguousarray(a))
        slot = self._slot_for(key)
        if slot is not None:
            self._pool[slot, :, :shape[0], :shape[1]] = a
            self._chunks[key] = (slot, shape)
        return a

    def read(self, window: Window) -> np.ndarray:
        """``(bands, h, w)`` values of ``window`` (integer offsets and sizes), as the file holds them."""
        r0, c0 = int(window.row_off), int(window.col_off)
        h, w = int(window.height), int(window.width)
        H, W = self._shape
        if r0 < 0 or c0 < 0 or r0 + h > H or c0 + w > W or h <= 0 or w <= 0:
            with self._lock:
                return read_window(self._ds, window, self._path, self._indexes)
        ch, cw = self._chunk
        out = None
        with self._lock:
            for i in range(r0 // ch, (r0 + h - 1) // ch + 1):
                for j in range(c0 // cw, (c0 + w - 1) // cw + 1):
                    a = self._get((i, j))
                    if out is None:
                        out = np.empty((a.shape[0], h, w), a.dtype)
                    y0, x0 = max(r0, i * ch), max(c0, j * cw)
                    y1, x1 = min(r0 + h, (i + 1) * ch), min(c0 + w, (j + 1) * cw)
                    out[:, y0 - r0:y1 - r0, x0 - c0:x1 - c0] = a[:, y0 - i * ch:y1 - i * ch, x0 - j * cw:x1 - j * cw]
        return out
