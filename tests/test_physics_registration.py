"""physics.registration (and io.pairing's --ms-phase): where the MS grid of a pair placed by its
pixel grids sits (issue 32): estimated from the pair, named by --ms-phase, and the same fused
pixels as the georeferenced twin."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rasterio
import torch
from typer.testing import CliRunner

from pansharp_cli.cli import app
from pansharp_cli.errors import UsageError
from pansharp_cli.experiments.synthetic import synthetic_hrms
from pansharp_cli.io.pairing import pair_scene
from pansharp_cli.physics.registration import pair_registered
from pansharp_cli.physics import kernels
from pansharp_cli.physics.operators import a_sr_on
from pansharp_cli.tiling.grid import Grid

from conftest import PAN_T, UTM, write_tif

runner = CliRunner()
SCALE = 2047


def _scene(folder, phase, ratio=4, bands=4, size=256, gain=0.3, georef=False, seed=3):
    """An HR scene degraded by a Gaussian MTF onto the LR grid of ``phase`` (pan pixels) and its pan
    (the bands' mean), uint16 at 11 bits; ``georef``: the MS's geotransform says where its grid is."""
    x = torch.from_numpy(np.ascontiguousarray(synthetic_hrms(size, seed=seed, bands=bands))).float()[None]
    sigma = kernels.sigma_from_gain(gain, ratio)
    ms = a_sr_on(x, (sigma,), Grid(ratio, phase))[0].numpy()
    pan = x[0].mean(0, keepdim=True).numpy()
    folder.mkdir(parents=True, exist_ok=True)
    to_dn = lambda a: np.clip(np.round(a * SCALE), 0, SCALE).astype(np.uint16)  # noqa: E731
    if georef:
        ms_t = Grid(ratio, phase).lr_transform(PAN_T)
        write_tif(folder / "ms.tif", to_dn(ms), UTM, ms_t)
        write_tif(folder / "pan.tif", to_dn(pan), UTM, PAN_T)
    else:
        write_tif(folder / "ms.tif", to_dn(ms), None, None)
        write_tif(folder / "pan.tif", to_dn(pan), None, None)
    return folder / "ms.tif", folder / "pan.tif"


@pytest.mark.parametrize("ratio,phase", [(4, (1.5, 1.5)), (4, (2.0, 2.0)), (4, (0.0, 0.0)), (4, (0.7, 2.3)),
                                         (2, (0.5, 0.5)), (2, (1.0, 0.25))])
def test_a_pair_without_georeferencing_is_placed_at_the_phase_it_has(tmp_path, ratio, phase):
    ms, pan = _scene(tmp_path, phase, ratio)
    assert not pair_scene(ms, pan).ms_phase_known  # io leaves it to the estimate
    pair = pair_registered(ms, pan)
    assert np.abs(np.subtract(pair.ms_phase, phase)).max() < 0.1, pair.ms_phase
    assert any("MS grid phase" in n and "estimated from the pair" in n for n in pair.notes), pair.notes
    assert pair.ms_offset == (0, 0) and pair.lr_phase == pair.ms_phase  # read on its own grid, at its phase


def test_ms_phase_names_the_phase_and_is_refused_where_georeferencing_says_it(tmp_path):
    ms, pan = _scene(tmp_path / "a", (1.5, 1.5))
    assert pair_scene(ms, pan, ms_phase="toolbox").ms_phase == (2.0, 2.0)
    assert pair_scene(ms, pan, ms_phase="0.5,1").ms_phase == (0.5, 1.0)
    assert any("from --ms-phase" in n for n in pair_scene(ms, pan, ms_phase="corner").notes)
    gms, gpan = _scene(tmp_path / "b", (1.5, 1.5), georef=True)
    with pytest.raises(UsageError, match="--ms-phase corner: ms.tif is georeferenced.*--align pixels"):
        pair_scene(gms, gpan, ms_phase="corner")
    assert pair_scene(gms, gpan, align="pixels", ms_phase="corner").ms_phase == (1.5, 1.5)


def test_a_pair_that_cannot_tell_its_phase_is_taken_as_corner(tmp_path):
    folder = tmp_path / "flat"
    folder.mkdir()
    write_tif(folder / "ms.tif", np.full((4, 16, 16), 500, np.uint16), None, None)
    write_tif(folder / "pan.tif", np.full((1, 64, 64), 600, np.uint16), None, None)
    pair = pair_registered(folder / "ms.tif", folder / "pan.tif")
    assert pair.ms_phase == (1.5, 1.5)
    assert any("taken as corner, pixel-is-area" in n for n in pair.notes), pair.notes


def _fuse(ms, pan, out, *extra):
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(out), "--method", "gs", "-q", *extra])
    assert r.exit_code == 0, r.stderr
    with rasterio.open(out) as ds:
        return ds.read().astype(np.float64), ds.tags()


def test_the_twin_without_georeferencing_fuses_as_the_georeferenced_pair(tmp_path):
    """A corner-aligned MS (pixel-is-area, the grids sharing a corner), georeferenced and not:
    both read on the MS's own grid at the corner phase (the georeferenced one by its geotransform,
    the other by the estimate, snapped to corner), so the same fused pixels to 1 DN everywhere;
    --align pixels --ms-phase corner too."""
    gms, gpan = _scene(tmp_path / "geo", (1.5, 1.5), georef=True)
    ms, pan = _scene(tmp_path / "plain", (1.5, 1.5), georef=False)
    assert pair_registered(gms, gpan).lr_phase == pair_registered(ms, pan).lr_phase == (1.5, 1.5)
    geo, _ = _fuse(gms, gpan, tmp_path / "geo.tif")
    plain, tags = _fuse(ms, pan, tmp_path / "plain.tif")
    by_pixels, _ = _fuse(gms, gpan, tmp_path / "pixels.tif", "--align", "pixels", "--ms-phase", "corner")
    m = 8
    core = (slice(None), slice(m, -m), slice(m, -m))
    assert np.abs(plain - geo).max() <= 1.0, np.abs(plain - geo).max()
    assert np.abs(by_pixels - geo).max() <= 1.0
    assert tags["PANSHARP_MS_PHASE"].startswith("1.")
    # told the wrong phase, the same arrays fuse further from the georeferenced result
    wrong, _ = _fuse(ms, pan, tmp_path / "wrong.tif", "--ms-phase", "center")
    assert np.abs(wrong - geo)[core].mean() > 2 * np.abs(plain - geo)[core].mean()


def test_a_georeferenced_pair_whose_content_disagrees_is_noted(tmp_path):
    """The georeferencing is kept, but a note says where the content puts the MS: here a
    corner-aligned MS whose geotransform is written one and a half pan pixels off (as centred)."""
    from pansharp_cli.io.pairing import lr_grid_transform

    gms, gpan = _scene(tmp_path / "right", (1.5, 1.5), georef=True)
    right = pair_registered(gms, gpan)
    assert not any("content places the MS" in n for n in right.notes), right.notes
    wrong = tmp_path / "wrong"
    wrong.mkdir()
    with rasterio.open(gms) as ds:
        write_tif(wrong / "ms.tif", ds.read(), UTM, lr_grid_transform(PAN_T, 4))  # says center: 1.5 px off
    doubted = pair_registered(wrong / "ms.tif", gpan)
    assert any("content places the MS (+1.5" in n and "--align pixels" in n for n in doubted.notes), doubted.notes
    assert not any("content places" in n for n in pair_registered(wrong / "ms.tif", gpan, check=False).notes)


def test_landsat8_reflectance_is_placed_by_its_content_one_pan_pixel_off(shared_data):
    """Measured (benchmarks/grid_phase.py): its georeferencing leaves the fit 0.104 unexplained,
    its content 0.011 about one pan pixel away."""
    d = shared_data / "landsat8-reflectance"
    pair = pair_registered(d / "ms.tif", d / "pan.tif")
    assert any("content places the MS (-0.8" in n and ", +0.98) pan px" in n for n in pair.notes), pair.notes


def test_reduced_tiles_of_a_placed_pair_keep_the_ms_as_delivered_and_degrade_the_pan_at_its_phase(tmp_path):
    """prepare --mode reduced of a pair placed at a phase: the reference is the MS file's own
    pixels (not resampled onto the center grid), and the reduced pan is the pan degraded at
    those pixels' centres, so the two stay registered."""
    from pansharp_cli.physics.kernels import MTFSettings

    ms, pan = _scene(tmp_path / "s", (1.5, 1.5))
    out = tmp_path / "red"
    r = runner.invoke(app, ["prepare", str(ms), str(out), "--mode", "reduced", "--pan", str(pan),
                            "--ms-phase", "corner", "--sensor", "generic", "--tile-size", "64", "--test-fraction", "0"])
    assert r.exit_code == 0, r.stderr
    assert "the reference is the MS on its own grid" in r.stderr
    tile = sorted(p for p in out.iterdir() if p.is_dir())[0]
    manifest = json.loads((out / "manifest.json").read_text())
    r0, c0, th, tw = manifest["tiles"][tile.name]["sources"]["window"]
    with rasterio.open(ms) as src, rasterio.open(tile / "ref.tif") as ref:
        delivered = src.read(window=((r0, r0 + th), (c0, c0 + tw))).astype(np.float64) / SCALE
        assert np.abs(ref.read() - delivered).max() < 1e-6  # the delivered pixels themselves
    mtf = MTFSettings(sensor="generic").build(4)
    with rasterio.open(pan) as src, rasterio.open(tile / "pan.tif") as red:
        hr = torch.from_numpy(src.read(window=((4 * r0, 4 * (r0 + th)), (4 * c0, 4 * (c0 + tw)))).astype(np.float64)
                              / SCALE)[None]
        want = a_sr_on(hr, (mtf.pan_sigma(),), Grid(4, (1.5, 1.5)))[0].numpy()
        assert np.abs(red.read() - want).max() < 1e-5


@pytest.mark.parametrize("phase", [(1.5, 1.5), (2.0, 2.0), (0.7, 2.6)])
def test_an_ms_on_its_own_grid_fuses_closer_to_the_scene_than_resampled_onto_the_center_grid(tmp_path, phase):
    """What issue 32 measured on real scenes (README, "Where the MS grid sits"), on a synthetic one
    with its truth: a georeferenced MS off the pan's center grid, read on its own grid with the
    phase in the physics (what pansharp does), against the same MS resampled onto the center
    grid (GDAL cubic, what it did before): GS and interpolation both land closer to the HR scene."""
    from rasterio.windows import Window

    from pansharp_cli.io.pairing import SceneReader
    from pansharp_cli.methods.classical import ClassicalOptions
    from pansharp_cli.methods.fusers import fuse_whole
    from pansharp_cli.metrics import indices
    from pansharp_cli.physics.kernels import MTF

    size, r = 256, 4
    x = synthetic_hrms(size, seed=3, bands=4)
    gms, gpan = _scene(tmp_path / "geo", phase, georef=True)
    own = pair_registered(gms, gpan)
    assert own.lr_phase == phase and own.ms_offset == (0, 0)
    mtf = MTF(ratio=r, gains=(0.3,), pan_gain=0.3)
    m = 12  # away from the edges, where GDAL's resampling leaves nodata
    errors = {}
    for name, pair in (("own", own), ("resampled", own.on_center_grid())):
        with SceneReader(pair) as rd:
            ms, mv = rd.read_ms(Window(0, 0, size // r, size // r))
            pan, pv = rd.read_pan(Window(0, 0, size, size))
        ms, mv = np.nan_to_num(ms), mv | True  # the resampling's border: scored away from it
        for method in ("interp", "gs"):
            fused, _ = fuse_whole(ms, mv, pan, pv, pair.grid, ClassicalOptions(method=method), mtf)
            f = torch.from_numpy(fused[0].numpy()[:, m:-m, m:-m]).double()[None]
            errors[name, method] = float(indices.ergas(f, torch.from_numpy(x[:, m:-m, m:-m]).double()[None], r))
    for method in ("interp", "gs"):
        assert errors["own", method] < 0.97 * errors["resampled", method], errors
