"""Tests of pansharp_cli.io.blockcache: cached windowed reads equal the file's own reads."""

import numpy as np
import pytest
import rasterio
from rasterio.windows import Window

from pansharp_cli.errors import PansharpError
from pansharp_cli.io.blockcache import MIN_CHUNK, BlockCache, chunk_shape

from conftest import write_tif


def _random_windows(rng, h, w, n):
    for _ in range(n):
        r0, c0 = int(rng.integers(0, h - 1)), int(rng.integers(0, w - 1))
        yield Window(c0, r0, int(rng.integers(1, w - c0 + 1)), int(rng.integers(1, h - r0 + 1)))


@pytest.mark.parametrize("layout", [dict(tiled=True, blockxsize=64, blockysize=32, compress="deflate"),
                                    dict(compress="lzw"),  # striped: one-row blocks or a few rows
                                    dict()])
def test_reads_equal_the_files_reads_for_any_window_and_bands(tmp_path, layout):
    rng = np.random.default_rng(3)
    arr = rng.integers(0, 4096, (3, 300, 517)).astype(np.uint16)
    path = write_tif(tmp_path / "a.tif", arr, **layout)
    with rasterio.open(path) as ds:
        for indexes in (None, [3, 1]):
            cache = BlockCache(ds, path, indexes, limit_bytes=2**20)
            for win in _random_windows(rng, 300, 517, 40):
                got = cache.read(win)
                assert got.dtype == arr.dtype and np.array_equal(got, ds.read(indexes, window=win)), win
            got[...] = 0  # a caller's change to what it got never reaches the cache
            assert np.array_equal(cache.read(Window(0, 0, 517, 300)), ds.read(indexes))


def test_overlapping_windows_decode_each_chunk_once_and_the_limit_holds(tmp_path):
    arr = np.arange(2 * 512 * 512, dtype=np.float32).reshape(2, 512, 512)
    path = write_tif(tmp_path / "a.tif", arr, tiled=True, blockxsize=128, blockysize=128, compress="deflate")
    assert chunk_shape((128, 128), (512, 512)) == (MIN_CHUNK, MIN_CHUNK)
    assert chunk_shape((1, 517), (300, 517)) == (MIN_CHUNK, 517)  # a striped file's chunk spans rows
    def core_with_halo(r, c):  # a 256² core with a 20-pixel halo, clipped at the raster's edge
        r0, c0 = max(0, r - 20), max(0, c - 20)
        return Window(c0, r0, min(512, c + 276) - c0, min(512, r + 276) - r0)
    halo = [core_with_halo(r, c) for r in (0, 256) for c in (0, 256)]
    with rasterio.open(path) as ds:
        chunk_bytes = 2 * MIN_CHUNK * MIN_CHUNK * 4
        cache = BlockCache(ds, path, None, limit_bytes=4 * chunk_bytes)  # the whole file
        for _ in range(2):  # two passes, as a statistics pass then the fusing
            for win in halo:
                assert np.array_equal(cache.read(win), ds.read(window=win))
        assert cache.decoded == 4
        small = BlockCache(ds, path, None, limit_bytes=chunk_bytes)  # one chunk at a time
        for win in halo:
            assert np.array_equal(small.read(win), ds.read(window=win))
        assert small.decoded > 4 and small.cached_bytes <= chunk_bytes
        none = BlockCache(ds, path, None, limit_bytes=0)  # nothing kept, still right
        assert np.array_equal(none.read(halo[3]), ds.read(window=halo[3])) and none.cached_bytes == 0


def test_held_chunks_live_in_one_buffer_of_at_most_the_limit_made_once(tmp_path):
    # chunks kept one array each, evicted and made again row after row, left the C heap fragmented
    # between a scan's large transient buffers: score's peak RSS grew with the scene (0.85 GB at
    # 4096², 1.28–1.33 GB at 8192²; 0.63–0.67 / 0.69 GB with the pool, 2026-12-24)
    arr = np.arange(3 * 700 * 600, dtype=np.uint16).reshape(3, 700, 600)
    path = write_tif(tmp_path / "a.tif", arr, tiled=True, blockxsize=128, blockysize=128, compress="deflate")
    with rasterio.open(path) as ds:
        limit = 5 * 3 * MIN_CHUNK * MIN_CHUNK * 2 + 1000  # five whole chunks (and not a sixth)
        cache = BlockCache(ds, path, None, limit_bytes=limit)
        rng = np.random.default_rng(1)
        cache.read(Window(0, 0, 10, 10))
        pool = cache._pool
        assert pool is not None and pool.nbytes <= limit and pool.shape[0] == 5
        for win in _random_windows(rng, 700, 600, 30):
            assert np.array_equal(cache.read(win), ds.read(window=win))
            assert cache._pool is pool and len(cache._chunks) <= 5 and cache.cached_bytes <= limit
        assert cache.decoded > 9  # the file has 9 chunks: some were evicted and decoded again
        slots = [slot for slot, _ in cache._chunks.values()]
        assert len(set(slots)) == len(slots)  # no two held chunks share a slot


def test_a_window_outside_the_raster_is_read_by_the_file_itself(tmp_path):
    arr = np.ones((1, 64, 64), np.uint16)
    path = write_tif(tmp_path / "a.tif", arr)
    with rasterio.open(path) as ds:
        cache = BlockCache(ds, path, None, limit_bytes=2**20)
        outside = Window(40, 40, 40, 40)
        assert np.array_equal(cache.read(outside), ds.read(window=outside))
        assert cache.decoded == 0


def test_a_failed_read_names_the_file(tmp_path):
    arr = np.random.default_rng(0).integers(0, 4096, (1, 512, 512)).astype(np.uint16)
    path = write_tif(tmp_path / "a.tif", arr, tiled=True, blockxsize=256, blockysize=256, compress="deflate")
    data = bytearray(path.read_bytes())
    data[len(data) // 2: len(data) // 2 + 4096] = b"\xff" * 4096  # a corrupt tile in the middle
    path.write_bytes(bytes(data))
    with rasterio.open(path) as ds:
        with pytest.raises(PansharpError, match=r"a.tif: read failed"):
            BlockCache(ds, path, None, limit_bytes=2**20).read(Window(0, 0, 512, 512))


def test_a_scene_reader_keeps_only_what_a_scans_halos_read_again(tmp_path):
    # For windows of `scan_rows` pan rows: a window's rows and two chunks' more per file, at most
    # READ_CACHE_MB together; the reads are the file's either way.
    from pansharp_cli.io.pairing import SceneReader, pair_scene
    from pansharp_cli.io.rasters import READ_CACHE_MB

    from conftest import write_synthetic_scene

    files = write_synthetic_scene(tmp_path / "sn", size=192, seed=4, key="s")
    pair = pair_scene(files["ms"], files["pan"])
    with SceneReader(pair, 64) as scan, SceneReader(pair, 10**9) as capped:
        pan, ms = scan._pan_blocks, scan._ms_blocks
        assert pan.limit == pan.row_bytes * (64 + 2 * pan.chunk[0])
        assert ms.limit == ms.row_bytes * (16 + 2 * ms.chunk[0])
        assert capped._pan_blocks.limit + capped._ms_blocks.limit <= READ_CACHE_MB * 2**20
        with rasterio.open(files["pan"]) as ds:
            raw = ds.read()
        for reader in (scan, capped):
            a, _ = reader.read_pan(Window(0, 0, 192, 192))
            b, _ = reader.read_pan(Window(10, 10, 100, 100))
            assert np.array_equal(a[:, 10:110, 10:110], b)
            assert np.array_equal(a, pair.pan_radiometry.to_unit(raw))


def test_a_spilled_scene_is_decoded_once_over_two_passes_and_reads_back_the_same(tmp_path, monkeypatch):
    rng = np.random.default_rng(5)
    arr = rng.integers(0, 4096, (3, 600, 700)).astype(np.uint16)
    path = write_tif(tmp_path / "a.tif", arr, tiled=True, blockxsize=128, blockysize=128, compress="deflate")
    spill_dir = tmp_path / "spill"
    spill_dir.mkdir()
    with rasterio.open(path) as ds:
        chunks = 3 * 3  # 256² chunks over 600 × 700 (the last row and column clipped)
        for indexes in (None, [3, 1]):
            cache = BlockCache(ds, path, indexes, limit_bytes=0)  # nothing kept in memory
            assert cache.spill(spill_dir)
            assert list(spill_dir.iterdir()) == []  # anonymous: nothing a killed run leaves behind
            wins = list(_random_windows(rng, 600, 700, 30))
            for _ in range(2):  # a statistics pass, then the fusing
                for win in wins:
                    assert np.array_equal(cache.read(win), ds.read(indexes, window=win)), win
            assert cache.decoded <= chunks
            full = cache.read(Window(0, 0, 700, 600))
            assert np.array_equal(full, ds.read(indexes)) and cache.decoded == chunks
            cache.close()
            assert np.array_equal(cache.read(Window(0, 0, 700, 600)), ds.read(indexes))  # decoded again, unspilled
            assert cache.decoded == 2 * chunks
        # Too little free space: no spill file, and reads decode as before.
        import shutil
        from collections import namedtuple
        usage = namedtuple("usage", "total used free")
        monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(1, 0, 4 * 3 * 600 * 700 * 2 - 1))
        assert not BlockCache(ds, path, None, 0).spill(spill_dir)
        # A write to the spill file that fails (a disk filled since): spilling stops, values stay right.
        cache = BlockCache(ds, path, None, 0)
        monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(1, 0, 2**40))
        assert cache.spill(spill_dir)
        import os
        def full_disk(*a):
            raise OSError(28, "No space left on device")
        monkeypatch.setattr(os, "pwrite", full_disk)
        assert np.array_equal(cache.read(Window(0, 0, 700, 600)), ds.read())
        monkeypatch.undo()
        assert np.array_equal(cache.read(Window(0, 0, 700, 600)), ds.read())  # decoded again: nothing spilled
        assert cache.decoded == 2 * chunks
