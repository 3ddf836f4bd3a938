"""Tests of pansharp_cli.learn.tiles: held-out windows and crops (drawing them from a scene:
tests/test_learn_adapt.py, which has the synthetic scenes)."""

import torch

from pansharp_cli.learn import tiles


def test_held_out_tiles_share_no_pixel_with_the_learning_ones():
    side = 32
    grid = [{"pan": torch.zeros(1, side, side), "origin": (y, x)} for y in range(0, 128, 16) for x in range(0, 128, 16)]
    learn, out = tiles.split_holdout(grid, 10, 2)
    assert out == grid[-2:] and len(learn) == 10
    for t in learn:
        assert all(abs(t["origin"][0] - h["origin"][0]) >= side or abs(t["origin"][1] - h["origin"][1]) >= side
                   for h in out)
    assert tiles.split_holdout(grid, 5, 0) == (grid[:5], [])
    assert tiles.split_holdout(grid[:2], 5, 2)[1] == []  # nothing left to learn from: none held out


def test_a_crop_keeps_the_ms_under_its_pan():
    pan = torch.arange(64.0 * 64).reshape(1, 64, 64)
    ms = torch.nn.functional.avg_pool2d(pan[None], 4)[0].repeat(3, 1, 1)  # each MS pixel: the mean of its 4×4 pan pixels
    tile = {"pan": pan, "ms": ms, "pan_valid": torch.ones(1, 64, 64), "origin": (0, 0)}
    for seed in range(5):
        c = tiles.crop_tile(tile, 32, 4, seed)
        assert c["pan"].shape == (1, 32, 32) and c["ms"].shape == (3, 8, 8) and c["pan_valid"].shape == (1, 32, 32)
        assert torch.allclose(torch.nn.functional.avg_pool2d(c["pan"][None], 4)[0], c["ms"][:1])
    assert tiles.crop_tile(tile, 64, 4, 0) is tile
