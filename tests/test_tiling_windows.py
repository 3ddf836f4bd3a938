"""Tests of pansharp_cli.tiling.windows."""

import numpy as np
import pytest

from pansharp_cli.errors import PansharpError
from pansharp_cli.tiling.windows import count_windows, iter_scene_windows


@pytest.mark.parametrize("shape,size,halo", [((100, 70), 32, 10), ((64, 64), 64, 0), ((33, 97), 16, 29)])
def test_cores_tile_the_scene_once_and_reads_contain_them(shape, size, halo):
    r = 4
    hits = np.zeros(shape, int)
    wins = list(iter_scene_windows(shape, r, size, halo))
    assert len(wins) == count_windows(shape, r, size)
    for w in wins:
        c, rd, lr = w.core, w.read, w.read_lr
        hits[c.row_off:c.row_off + c.height, c.col_off:c.col_off + c.width] += 1
        assert rd.row_off <= c.row_off and rd.row_off + rd.height >= c.row_off + c.height
        assert rd.row_off % r == 0 and rd.col_off % r == 0  # index-0 decimation phase kept
        assert lr.row_off == rd.row_off // r and lr.height == -(-(rd.row_off + rd.height) // r) - lr.row_off
        rs, cs = w.inner
        assert rs.stop - rs.start == c.height and cs.stop - cs.start == c.width
        # a full halo (rounded up to the ratio) unless clipped by the scene border
        assert c.row_off - rd.row_off >= min(-(-halo // r) * r, c.row_off)
        assert c.col_off - rd.col_off >= min(-(-halo // r) * r, c.col_off)
    assert (hits == 1).all()


def test_the_grid_walkers_cover_each_pixel_once_in_row_major_order():
    from pansharp_cli.tiling.windows import cells, iter_blocks, spans, whole_tiles, with_halo

    assert spans(10, 4) == [(0, 4), (4, 8), (8, 10)] and spans(0, 4) == []
    covered = np.zeros((10, 7), int)
    order = []
    for (r0, r1), (c0, c1) in cells(10, 7, 4):
        covered[r0:r1, c0:c1] += 1
        order.append((r0, c0))
    assert (covered == 1).all() and order == sorted(order)
    assert [(w.row_off, w.col_off, w.height, w.width) for w in iter_blocks(5, 3, 4)] == [(0, 0, 4, 3), (4, 0, 1, 3)]
    assert with_halo(4, 8, 3, 10) == (1, 10) and with_halo(0, 4, 3, 10) == (0, 7)
    assert whole_tiles(10, 9, 4) == [(0, 0), (0, 4), (4, 0), (4, 4)]  # only tiles wholly inside
    assert whole_tiles(10, 9, 4, offset=2) == [(2, 2), (6, 2)] and whole_tiles(3, 9, 4) == []
    with pytest.raises(PansharpError):
        spans(5, 0)
