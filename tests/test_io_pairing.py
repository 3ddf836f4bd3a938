"""Tests of pansharp_cli.io.pairing."""


import numpy as np
import pytest
import rasterio
from rasterio.transform import Affine
from rasterio.windows import Window

from pansharp_cli.io import pairing
from pansharp_cli.errors import PansharpError, UsageError
from pansharp_cli.io.pairing import SceneReader, pair_scene
from pansharp_cli.physics.registration import register

from pansharp_cli.io.pairing import lr_grid_transform

from conftest import PAN_T, UTM, make_pair, write_tif


def test_pair_on_the_convention_grid_is_read_directly(pair):
    p = pair_scene(*pair)
    assert p.ratio == 4 and p.ms_offset == (0, 0) and p.lr_shape == (16, 16)
    assert p.crs == UTM and p.pan_transform == PAN_T
    assert p.ms_radiometry.scale == p.pan_radiometry.scale == 2047  # shared 11-bit scale
    with SceneReader(p) as r, rasterio.open(pair[0]) as ds:
        ms, valid = r.read_ms(Window(0, 0, 16, 16))
        assert valid.all()
        np.testing.assert_allclose(ms, ds.read().astype(np.float32) / 2047, rtol=1e-6)


def test_block_aligned_ms_is_read_on_its_own_grid_with_its_phase(tmp_path):
    # A typical delivery: MS pixel i covers pan pixels 4i..4i+3 (grid = pan grid scaled by 4), its
    # centre 1.5 pan pixels past the pan's center grid: read as it is, the 1.5 the grid's phase
    # (issue 32: measured better than resampling it, README "Where the MS grid sits").
    ms, pan = make_pair(tmp_path, ms_transform=PAN_T @ Affine.scale(4))
    p = pair_scene(ms, pan)
    assert p.ms_offset == (0, 0) and p.lr_phase == (1.5, 1.5) and p.grid.phase == (1.5, 1.5)
    assert any("own grid, not resampled" in n for n in p.notes) and not any("resampled onto" in n for n in p.notes)
    assert p.ms_transform == PAN_T @ Affine.scale(4)  # the LR grid at its phase is the file's grid
    with SceneReader(p) as r, rasterio.open(ms) as ds:
        a, valid = r.read_ms(Window(0, 0, 16, 16))
        np.testing.assert_allclose(a, ds.read().astype(np.float32) / 2047, rtol=1e-6)
    assert valid.all()
    # what takes the center grid alone reads it resampled onto it, as before
    c = p.on_center_grid()
    assert c.ms_offset is None and c.lr_phase == (0.0, 0.0)
    with SceneReader(c) as r:
        a, valid = r.read_ms(Window(0, 0, 16, 16))
    assert a.shape == (4, 16, 16) and valid[1:-1, 1:-1].all()


def test_integer_lr_offset_is_read_without_resampling(tmp_path):
    # MS grid extends 2 LR pixels beyond the pan on the top/left, on the same lattice.
    lr = pairing.lr_grid_transform(PAN_T, 4)
    ms, pan = make_pair(tmp_path, size=64, ms_transform=lr @ Affine.translation(-2, -2))
    with rasterio.open(ms) as ds:
        assert ds.width == 16
    # 16 MS pixels starting 2 before the LR grid no longer cover its last 2 columns: resample.
    assert pair_scene(ms, pan).ms_offset is None


def test_real_pair_with_inexact_grids_is_aligned(shared_data):
    p = pair_scene(shared_data / "osman-urban/ms.tif", shared_data / "osman-urban/pan.tif")
    assert p.ratio == 4 and p.pan_shape == (800, 800) and p.lr_shape == (200, 200)
    assert p.crs.to_epsg() == 32649 and p.ms_offset is None
    assert p.ms_radiometry.scale == 2047


@pytest.mark.parametrize("case,message", [
    ("crs", "CRS differ"),
    ("ratio", "not within 2%"),
    ("overlap", "do not overlap"),
    ("one-georef", "only"),
    ("rotated", "rotated"),
])
def test_pairs_a_delivery_can_get_wrong_are_refused(tmp_path, case, message):
    from rasterio.crs import CRS
    lr = pairing.lr_grid_transform(PAN_T, 4)
    kw = {
        "crs": {"ms_crs": CRS.from_epsg(32650)},
        "ratio": {"ms_transform": Affine(1.7, 0, 500000.0, 0, -1.7, 4000000.0)},
        "overlap": {"ms_transform": lr @ Affine.translation(1000, 0)},
        "rotated": {"ms_transform": Affine(2.0, 0.1, 500000.0, 0.1, -2.0, 4000000.0)},
    }.get(case, {})
    ms, pan = make_pair(tmp_path, **kw)
    if case == "one-georef":
        write_tif(ms, np.ones((4, 16, 16), np.uint16), crs=None)
    with pytest.raises(PansharpError, match=message) as e:
        pair_scene(ms, pan)
    assert "ms.tif" in str(e.value)


def test_band_counts_are_checked(tmp_path):
    ms, pan = make_pair(tmp_path)
    write_tif(pan, np.ones((3, 64, 64), np.uint16), transform=PAN_T)
    with pytest.raises(PansharpError, match="pan has 3 bands"):
        pair_scene(ms, pan)
    ms, pan = make_pair(tmp_path / "b", bands=1)  # one band is an MS too (issue 11: 1 to 16 bands)
    assert pair_scene(ms, pan).bands == 1


def test_bidx_selects_bands(pair):
    p = pair_scene(*pair, bidx=(3, 1))
    assert p.bands == 2
    with SceneReader(p) as r, rasterio.open(pair[0]) as ds:
        ms, _ = r.read_ms(Window(0, 0, 16, 16))
        np.testing.assert_allclose(ms[0] * 2047, ds.read(3), atol=1e-3)
    with pytest.raises(PansharpError, match="band 9"):
        pair_scene(*pair, bidx=(9, 1))


def test_files_without_georeferencing_pair_by_shape(tmp_path):
    ms, pan = make_pair(tmp_path, georef=False)
    p = pair_scene(ms, pan)
    assert not p.georeferenced and p.ratio == 4 and any("not georeferenced" in n for n in p.notes)
    ms, pan = make_pair(tmp_path / "b", georef=False)
    write_tif(pan, np.ones((1, 201, 201), np.uint16), crs=None)
    write_tif(ms, np.ones((4, 50, 50), np.uint16), crs=None)  # ratio 4.02, but 201 px need 51 LR px
    with pytest.raises(PansharpError, match="must match exactly"):
        pair_scene(ms, pan)


def test_nodata_and_nan_pixels_are_invalid(tmp_path):
    ms, pan = make_pair(tmp_path, ms_nodata=0)
    with rasterio.open(ms, "r+") as ds:
        a = ds.read()
        a[:, :4, :4] = 0
        ds.write(a)
    with SceneReader(pair_scene(ms, pan)) as r:
        _, valid = r.read_ms(Window(0, 0, 16, 16))
    assert not valid[:4, :4].any() and valid[4:, 4:].all()
    f = tmp_path / "f"
    f.mkdir()
    pan_f = write_tif(f / "pan.tif", np.full((1, 64, 64), 0.5, np.float32), transform=PAN_T)
    arr = np.full((4, 16, 16), 0.4, np.float32)
    arr[2, 5, 5] = np.nan
    ms_f = write_tif(f / "ms.tif", arr, transform=pairing.lr_grid_transform(PAN_T, 4))
    with SceneReader(pair_scene(ms_f, pan_f)) as r:
        _, valid = r.read_ms(Window(0, 0, 16, 16))
    assert valid.sum() == 255 and not valid[5, 5]


def test_a_pair_of_dn_shares_one_scale_whatever_the_dtypes(tmp_path):
    # landsat89-dn: a float32 MS holding DN beside a uint16 pan (values up to ~50,000)
    ms = write_tif(tmp_path / "ms.tif", np.full((3, 16, 16), 26825.0, np.float32), transform=lr_grid_transform(PAN_T, 2))
    pan = write_tif(tmp_path / "pan.tif", np.full((1, 32, 32), 50324, np.uint16), transform=PAN_T)
    p = pair_scene(ms, pan)
    assert p.ratio == 2 and p.ms_radiometry.scale == p.pan_radiometry.scale == 65535
    assert "largest value 50324" in p.ms_radiometry.rule
    # a float64 MS of 11-bit values beside a uint16 11-bit pan: both at 2047
    write_tif(ms, np.full((3, 16, 16), 1500.0, np.float64), transform=lr_grid_transform(PAN_T, 2))
    write_tif(pan, np.full((1, 32, 32), 2000, np.uint16), transform=PAN_T)
    p = pair_scene(ms, pan)
    assert p.ms_radiometry.scale == p.pan_radiometry.scale == 2047


def test_a_pair_of_dn_and_unit_floats_is_refused_naming_scale(tmp_path):
    from pansharp_cli.errors import UsageError

    ms = write_tif(tmp_path / "ms.tif", np.full((4, 16, 16), 0.3, np.float32), transform=lr_grid_transform(PAN_T, 2))
    pan = write_tif(tmp_path / "pan.tif", np.full((1, 32, 32), 3000, np.uint16), transform=PAN_T)
    with pytest.raises(UsageError, match="--scale"):
        pair_scene(ms, pan)
    assert pair_scene(ms, pan, scale=1.0).ms_radiometry.scale == 1.0


def test_a_nearest_upsampled_ms_is_noted_and_read_at_its_true_ratio_with_ms_block(tmp_path):
    # The provider repeated each MS pixel 2x2: the geotransform says ratio 2, the truth is 4.
    rng = np.random.default_rng(0)
    true_ms = rng.uniform(100, 1500, (4, 16, 16)).astype(np.uint16)
    blocky = np.kron(true_ms, np.ones((1, 2, 2), np.uint16))
    # the blocky file's pixels are 2 pan pixels; its blocks are 4: LR pixel i of the true grid
    # is centred on pan pixel 4i when the block grid starts half a true pixel before the pan
    t = lr_grid_transform(PAN_T, 4) @ Affine.scale(0.5)
    ms = write_tif(tmp_path / "ms.tif", blocky, transform=t)
    pan = write_tif(tmp_path / "pan.tif", rng.uniform(100, 1500, (1, 64, 64)).astype(np.uint16), transform=PAN_T)
    plain = pair_scene(ms, pan)
    assert plain.ratio == 2 and any("--ms-block 2" in n for n in plain.notes)
    p = pair_scene(ms, pan, ms_block=2)
    assert p.ratio == 4 and p.lr_shape == (16, 16) and p.ms_offset == (0, 0) and p.ms_block == 2
    assert not any("--ms-block" in n for n in p.notes)
    with SceneReader(p) as r:
        got, valid = r.read_ms(Window(0, 0, 16, 16))
    assert valid.all()
    np.testing.assert_allclose(got * p.ms_radiometry.scale, true_ms, atol=1e-3)


def _contradicting_pair(folder, pan_georef=False):
    """A chip as public datasets ship them: the MS on EPSG:4326 with 2.4-"degree" pixels, the pan
    with no georeferencing (or with UTM's, ``pan_georef``): the geotransforms contradict each other."""
    rng = np.random.default_rng(0)
    ms = rng.uniform(100, 900, (4, 16, 16)).astype("uint16")
    pan = np.kron(ms.mean(0), np.ones((4, 4)))[None].astype("uint16")
    folder.mkdir(parents=True, exist_ok=True)
    msp = write_tif(folder / "ms.tif", ms, "EPSG:4326", Affine(2.4, 0, 10, 0, -2.4, 50))
    pp = write_tif(folder / "pan.tif", pan, UTM if pan_georef else None, PAN_T if pan_georef else None)
    return msp, pp


def test_align_pixels_pairs_contradicting_geotransforms_by_their_grids(tmp_path):
    ms, pan = _contradicting_pair(tmp_path / "a")
    with pytest.raises(PansharpError, match="only ms.tif is georeferenced"):
        pair_scene(ms, pan)
    pair = register(pair_scene(ms, pan, align="pixels"))  # 16×16 MS pixels, too few to estimate its phase: corner
    assert (pair.ratio, pair.ms_offset, pair.georeferenced, pair.crs, pair.align) == (4, (0, 0), False, None, "pixels")
    assert pair.ms_phase == pair.lr_phase == (1.5, 1.5)  # read on its own grid at that phase
    assert any("--align pixels: the MS placed by the pixel grids (ratio 4 from the sizes" in n
               and "EPSG:4326, 2.4 × 2.4 pixels) ignored" in n and "not georeferenced" in n for n in pair.notes)
    assert any("MS grid phase (1.50, 1.50) pan px (corner)" in n and "taken as corner" in n for n in pair.notes)
    ms2, pan2 = _contradicting_pair(tmp_path / "b", pan_georef=True)
    with pytest.raises(PansharpError, match="CRS differ"):
        pair_scene(ms2, pan2)
    kept = pair_scene(ms2, pan2, align="pixels", ratio=4, ms_phase="center")
    assert kept.georeferenced and kept.crs == UTM and kept.pan_transform == PAN_T and kept.ms_offset == (0, 0)
    assert any("from --ratio" in n and "the output takes the pan's georeferencing" in n for n in kept.notes)
    with pytest.raises(PansharpError, match="not within 2% of the requested ratio 2"):
        pair_scene(ms2, pan2, align="pixels", ratio=2)
    odd = write_tif(tmp_path / "odd.tif", np.zeros((1, 65, 64), "uint16"), None)  # 65 rows: 17 MS rows at ratio 4
    with pytest.raises(PansharpError, match="needs grids that match exactly"):
        pair_scene(ms, odd, align="pixels")
    with pytest.raises(UsageError, match="--align 'nearest'"):
        pair_scene(ms, pan, align="nearest")


def test_the_same_geotransform_on_both_files_is_refused_and_align_pixels_fuses_it(tmp_path):
    rng = np.random.default_rng(2)
    ms = rng.uniform(100, 900, (4, 16, 16)).astype("uint16")
    msp = write_tif(tmp_path / "ms.tif", ms, UTM, PAN_T)  # the pan's transform on the MS
    pan = write_tif(tmp_path / "pan.tif", np.kron(ms.mean(0), np.ones((4, 4)))[None].astype("uint16"), UTM, PAN_T)
    with pytest.raises(PansharpError, match="ratio 1.*4.00x the MS's pixels per side.*--align pixels"):
        pair_scene(msp, pan)
    assert register(pair_scene(msp, pan, align="pixels")).ms_phase == (1.5, 1.5)  # too small to tell: corner
    pair = pair_scene(msp, pan, align="pixels", ms_phase="center")
    assert pair.ratio == 4 and pair.pan_transform == PAN_T and pair.ms_offset == (0, 0)
    with SceneReader(pair) as rd:
        a, valid = rd.read_ms(Window(0, 0, 16, 16))
    assert valid.all() and np.allclose(a * pair.ms_radiometry.scale, ms)


def test_a_band_tagged_alpha_is_read_as_a_band(tmp_path):
    """A 4-band uint8 MS as GDAL writes it by default (band 4 tagged alpha) and off the LR grid
    at another scale (so resampled): read as four bands, like its twin tagged MINISBLACK, not masked by band 4."""
    rng = np.random.default_rng(0)
    ms = rng.integers(20, 230, (4, 16, 16)).astype(np.uint8)
    pan = np.kron(ms.mean(0), np.ones((4, 4))).astype(np.uint8)[None]
    t = lr_grid_transform(PAN_T, 4) @ Affine.translation(0.3, 0.2) @ Affine.scale(1.002)
    reads = []
    for name, extra in (("rgba", {}), ("grey", {"photometric": "MINISBLACK"})):
        (tmp_path / name).mkdir()
        msp = write_tif(tmp_path / name / "ms.tif", ms, transform=t, **extra)
        pp = write_tif(tmp_path / name / "pan.tif", pan, transform=PAN_T)
        with rasterio.open(msp) as ds:
            assert (ds.colorinterp[3].name == "alpha") == (name == "rgba")
        p = pair_scene(msp, pp)
        assert p.ms_offset is None  # resampled: the WarpedVRT path, where GDAL applied the alpha
        with SceneReader(p) as reader:
            reads.append(reader.read_ms(Window(0, 0, 16, 16)))
    (a, va), (b, vb) = reads
    assert va.mean() > 0.9 and np.array_equal(va, vb) and np.array_equal(a, b)


def test_files_without_georeferencing_pair_by_the_partial_pixel_rule(tmp_path):
    """A pan whose sides are not multiples of the ratio (101 x 103) beside a ceil(pan / 4) MS
    (26 x 26): the ratio the shapes give, not a refusal by the 2 % size-ratio test; a pan
    coarser than the MS is called so."""
    write_tif(tmp_path / "ms.tif", np.ones((4, 26, 26), np.uint16), crs=None)
    write_tif(tmp_path / "pan.tif", np.ones((1, 101, 103), np.uint16), crs=None)
    p = pair_scene(tmp_path / "ms.tif", tmp_path / "pan.tif")
    assert p.ratio == 4 and p.lr_shape == (26, 26)
    assert pairing._ratio_by_shape((101, 103), (26, 26)) == 4 and pairing._ratio_by_shape((100, 100), (33, 33)) is None
    write_tif(tmp_path / "p1.tif", np.ones((1, 13, 13), np.uint16), crs=None)
    with pytest.raises(PansharpError, match="coarser, not finer"):
        pair_scene(tmp_path / "ms.tif", tmp_path / "p1.tif")
