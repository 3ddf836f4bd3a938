"""Tests of pansharp_cli.io.sampling: the sample read on two threads equals the windows read one by one."""

import numpy as np
from rasterio.windows import Window

from pansharp_cli.io import sampling
from pansharp_cli.io.pairing import SceneReader, pair_scene

from conftest import make_pair


def test_the_sample_is_each_box_read_in_order_and_kept_for_the_next_caller(tmp_path):
    ms_path, pan_path = make_pair(tmp_path, size=256, ratio=4, bands=3, seed=4)
    pair = pair_scene(ms_path, pan_path)
    side, count = 64, 9  # 256² pan pixels hold more than 9 windows of 64²: an even 3 × 3 grid of them
    got = sampling.sample_windows(pair, side, count)
    assert len(got) == count
    starts = [0, 24, 48]  # LR pixels: the last window ends at the MS's edge (64 LR pixels, 16 a window)
    with SceneReader(pair) as reader:
        for k, (y, x) in enumerate((y, x) for y in starts for x in starts):  # rows of windows, each left to right
            ms, mv = reader.read_ms(Window(x, y, 16, 16))
            pan, pv = reader.read_pan(Window(4 * x, 4 * y, 64, 64))
            for a, b in zip(got[k], (ms, mv, pan, pv)):
                assert np.array_equal(a, b), k
    assert sampling.sample_windows(pair, side, count) is got  # the last sample is kept, not read again
