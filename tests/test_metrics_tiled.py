"""Tests of pansharp_cli.metrics.tiled: tile by tile equals the whole image, for every metric, for any
tile size, padding, ratio, band count and nodata pattern."""

import math

import numpy as np
import pytest
import torch

from pansharp_cli.metrics import tiled as assess, indices as metrics, fullres as metrics_fr, sources

from pansharp_cli.physics import operators as physics, kernels
from pansharp_cli.metrics.q2n import q2n

from test_metrics_q2n import _noisy, _smooth


def _scene(bands, size, ratio, sensor, padding, seed=0, holes=False):
    h, w = size
    ref = _smooth(bands, max(h, w), seed)[..., :h, :w]
    mtf = kernels.MTF(ratio=ratio, sensor=sensor, padding=padding)
    ms = physics.a_sr(ref, mtf.ms_kernel(bands).double(), ratio, padding)
    pan = _noisy(ref.mean(1, keepdim=True), seed + 1, 0.02)
    fused = _noisy(ref, seed + 2, 0.05)
    valid_hr = np.ones((h, w), bool)
    valid_lr = np.ones(ms.shape[-2:], bool)
    if holes:
        valid_hr[h - 30: h - 20, w - 20: w - 10] = False  # fused nodata (outside the one 32-pixel MS block)
        valid_lr[-3:, :4] = False  # MS nodata
    return ref, ms, pan, fused, mtf, valid_hr, valid_lr


def _whole(ref, ms, pan, fused, mtf, valid_hr, valid_lr):
    """Every metric on the whole image with the library's in-memory functions."""
    r, c = mtf.ratio, fused.shape[1]
    zero = lambda t, m: torch.where(torch.from_numpy(m), t, torch.zeros_like(t))  # noqa: E731
    fused, ms = zero(fused, valid_hr), zero(ms, valid_lr)
    pk, mk = mtf.pan_kernel().double(), mtf.ms_kernel(c).double()
    pan_lr = physics.a_sr(pan, pk, r, mtf.padding)
    mh = torch.from_numpy(valid_hr)[None]
    bad_pan = ~physics.valid_after_blur(physics.a_sr(torch.zeros_like(pan), pk, r, mtf.padding)[:, 0])
    bad_hr = (~mh).double()[:, None].expand(-1, c, -1, -1)
    bad_f = ~physics.valid_after_blur(physics.a_sr(bad_hr, mk, r, mtf.padding).amax(1))
    ml = torch.from_numpy(valid_lr)[None] & ~bad_pan
    inputs = metrics.MetricInputs(ms=ms, pan=pan, pan_lr=pan_lr, ratio=r, ref=ref, mask_hr=mh[:, None],
                                  mask_lr=ml[:, None])
    out = {k: float(v[0]) for k, v in metrics.evaluate(fused, inputs).items()}
    mk_lr = ml & ~bad_f
    out["d_lambda_k"] = float(metrics_fr.khan_d_lambda(fused, ms, mk, r, 32 // r, mtf.padding, mk_lr))
    out["d_s_r"] = float(metrics_fr.d_s_r(fused, pan, mh))
    out["d_rho"] = float(metrics_fr.d_rho(fused, pan, r, mh))
    out["d_rho_sc"] = float(metrics_fr.d_rho_sc(fused, pan, r, mh))
    out["q2n"] = float(q2n(ref, fused, 32, mh))
    out["scc"] = float(metrics_fr.scc(fused, ref, mh))
    bad_pan_b = ~physics.valid_after_blur(physics.a_sr(torch.zeros_like(pan).expand(-1, c, -1, -1), mk, r, mtf.padding).amax(1))
    phases = metrics_fr.reprojection_phases(ms, pan, mk, r, 4, mtf.padding, torch.from_numpy(valid_lr)[None] & ~bad_pan_b)
    rep = metrics_fr.degrade_at(fused, mk, r, phases, mtf.padding)
    bad_rep = metrics_fr.degrade_at((~mh).double()[:, None].expand(-1, c, -1, -1), mk, r, phases, mtf.padding)
    mr = torch.from_numpy(valid_lr)[None] & physics.valid_after_blur(bad_rep).all(1)
    out["r_q2n"] = float(q2n(ms, rep, 32, mr))
    out["r_sam"] = float(metrics.sam(rep, ms, mr[:, None]))
    out["r_ergas"] = float(metrics.ergas(rep, ms, r, mr[:, None]))
    out["hqnr"] = (1 - out["d_lambda_k"]) * (1 - out["d_s"])
    out["rqnr"] = (1 - out["d_lambda_k"]) * (1 - out["d_s_r"])
    return out, phases


def _tiled(ref, ms, pan, fused, mtf, valid_hr, valid_lr, tile):
    c = fused.shape[1]
    cfg = assess.AssessConfig(mtf.ratio, mtf.ms_kernel(c), mtf.pan_kernel(), mtf.padding, tile=tile)
    src = lambda t, v=None: assess.array_source(t[0].numpy(), v)  # noqa: E731
    sums, phases = assess.accumulate(src(pan), src(ms, valid_lr), src(fused, valid_hr), src(ref), cfg)
    return assess.finalize(sums, c, mtf.ratio, True), phases, sums


CASES = [
    # bands, (H, W), ratio, sensor, padding, holes, tile
    (4, (200, 200), 4, "WV2", "reflect", False, 128),
    (4, (203, 170), 4, None, "reflect", True, 128),
    (4, (160, 224), 4, "QB", "circular", True, 128),
    (3, (130, 98), 2, None, "reflect", True, 64),
    (8, (160, 144), 4, "WV3", "reflect", False, 128),
    (4, (150, 150), 3, None, "circular", False, 96),
]


@pytest.mark.parametrize("bands,size,ratio,sensor,padding,holes,tile", CASES)
def test_tile_by_tile_equals_the_whole_image(bands, size, ratio, sensor, padding, holes, tile):
    data = _scene(bands, size, ratio, sensor, padding, seed=bands + ratio, holes=holes)
    expected, phases = _whole(*data)
    for t in (tile, 4096):  # several tiles, then one tile holding everything
        got, got_phases, sums = _tiled(*data, t)
        assert got_phases == phases
        for name, v in expected.items():
            assert not math.isnan(v), name
            assert got[name] == pytest.approx(v, rel=1e-9, abs=1e-11), (name, t)


def test_tiles_split_a_scene_whole_blocks_each():
    cfg = assess.AssessConfig(4, torch.ones(4, 3, 3), torch.ones(1, 3, 3), tile=300)
    side = assess.tile_side(cfg, 4)
    assert side % 32 == 0 and side % 128 == 0  # pan blocks and 32-pixel MS blocks at ratio 4
    tiles = list(assess.tiles(1000, 700, (250, 175), side, 4))
    covered = np.zeros((1000, 700), int)
    for t in tiles:
        covered[t.y0: t.y1, t.x0: t.x1] += 1
    assert (covered == 1).all() and tiles[-1].u1 == 250 and tiles[-1].v1 == 175
    cfg3 = assess.AssessConfig(3, torch.ones(4, 3, 3), torch.ones(1, 3, 3))
    assert assess.tile_side(cfg3, 4) % math.lcm(32, 30, 96) == 0


@pytest.mark.parametrize("padding,mode", [("reflect", "reflect"), ("circular", "wrap")])
def test_reading_past_the_edges_follows_the_padding_rule(padding, mode):
    a = np.arange(3 * 9 * 7, dtype=float).reshape(3, 9, 7)
    valid = np.ones((9, 7), bool)
    valid[0, 0] = False
    src = assess.array_source(a, valid)
    data, ok, inside = sources.read_extended(src, -4, 13, -5, 12, padding)
    expected = np.pad(np.where(valid, a, 0), ((0, 0), (4, 4), (5, 5)), mode=mode)
    assert np.array_equal(data, expected)
    assert np.array_equal(ok, np.pad(valid, ((4, 4), (5, 5)), mode=mode))
    assert inside.sum() == 63 and inside[4:13, 5:12].all()


def test_what_is_skipped_is_counted():
    data = list(_scene(4, (128, 128), 4, None, "reflect", seed=3))
    data[3] = data[3].clone()
    data[3][:, 0, :40, :40] = 0.5  # a flat corner: constant D_rho windows
    _, _, sums = _tiled(*data, 128)
    skipped = assess.skipped(sums)
    assert skipped["d_rho_constant_windows"] == 37 * 37


@pytest.mark.parametrize("ratio,phase,tol", [(4, (1.5, 1.5), 1e-9), (4, (0.7, 2.6), 1e-9), (2, (0.5, 0.5), 1e-9),
                                             (4, (0.7, -1.3), 2e-3)])
def test_the_metrics_degrade_on_the_ms_grid_at_its_phase(ratio, phase, tol):
    """An MS on a grid off the center phase (issue 32): the metrics' kernels and decimations at the
    grid's phase (``AssessConfig.phase``, as ``score`` builds it) make the reference itself score a
    perfect consistency with that MS (Khan's D_λ and the reprojection ERGAS at 0) where the center
    grid's config, the phase ignored, does not. A negative phase samples its first LR column
    outside the image, where the metrics reflect the image before the (shifted, asymmetric) blur
    and ``a_sr_on`` after it: the one edge column differs (D_λ 0.001 over the scene)."""
    from pansharp_cli.physics.kernels import shifted_gaussian
    from pansharp_cli.tiling.grid import Grid

    bands, size = 4, (160, 160)
    ref = _smooth(bands, 160, 3)
    mtf = kernels.MTF(ratio=ratio, sensor="QB")
    grid = Grid(ratio, phase)
    ms = physics.a_sr_on(ref, mtf.ms_sigmas(bands), grid)
    pan = ref.mean(1, keepdim=True)
    _, frac = grid.split()
    on = assess.AssessConfig(ratio, shifted_gaussian(mtf.ms_sigmas(bands), frac), shifted_gaussian((mtf.pan_sigma(),), frac),
                             tile=4096, phase=phase)
    off = assess.AssessConfig(ratio, mtf.ms_kernel(bands), mtf.pan_kernel(), tile=4096)
    src = lambda t: assess.array_source(t[0].numpy())  # noqa: E731
    got = {}
    for name, cfg in (("on", on), ("off", off)):
        sums, _ = assess.accumulate(src(pan), src(ms), src(ref), src(ref), cfg)
        got[name] = assess.finalize(sums, bands, ratio, True)
    assert got["on"]["d_lambda_k"] < tol and got["on"]["r_ergas"] < 1e3 * tol, got["on"]
    assert got["off"]["d_lambda_k"] > 30 * max(got["on"]["d_lambda_k"], 1e-9)
    assert got["off"]["r_ergas"] > 5 * got["on"]["r_ergas"]
    assert on.describe(bands)["ms_grid_phase"] == list(phase)
