"""Tests of pansharp_cli.pipelines.info and `pansharp info`: what the tool sees, without torch."""

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from pansharp_cli.cli import app
from pansharp_cli.pipelines import info

from conftest import make_pair, write_tif

runner = CliRunner()


def test_band_weights_find_the_bands_a_pan_is_made_of_and_one_it_does_not_see():
    rng = np.random.default_rng(0)
    ms = rng.uniform(0.1, 0.9, (3, 32, 32)).astype(np.float32)
    ms[1] = 0.5 * ms[0] + 0.5 * rng.uniform(0.1, 0.9, (32, 32))  # a band correlated with the first
    # band 3 is not in the pan; each LR pixel's value over the 4×4 pan pixels around its centre on
    # the center grid (rows 4i−1 … 4i+2), where the MS is read
    pan = np.roll(np.kron(0.6 * ms[0] + 0.4 * ms[1], np.ones((4, 4))), (-1, -1), (0, 1))[None]
    fit = info.band_weights(ms, np.ones((32, 32), bool), pan, np.ones((128, 128), bool), 4)
    assert fit["r2"] == pytest.approx(1, abs=1e-6) and fit["weights"] == pytest.approx([0.6, 0.4, 0], abs=1e-6)
    assert fit["share"][2] == pytest.approx(0, abs=1e-6) and abs(fit["correlation"][2]) < 0.2


def test_info_reports_pairing_radiometry_bands_and_what_applies(tmp_path):
    ms, pan = make_pair(tmp_path / "s", size=64, seed=1)
    rep = info.scene_info(ms, pan)
    assert rep["pairing"]["ratio"] == 4 and rep["pairing"]["ms_on_grid"] and rep["pairing"]["georeferenced"]
    assert rep["ms"]["bands"] == 4 and rep["pan"]["dtype"] == "uint16" and rep["radiometry"]["ms"]["scale"] > 0
    assert rep["sample"]["pan_valid"] == 1 and len(rep["bands"]) == 4 and rep["footprint"]["wgs84"][0] < 180
    assert set(rep["methods"]) == {"interp", "brovey", "gs", "hcs", "mtf-glp-hpm", "mtf-glp-fs", "bdsd-pc", "awlp", "model",
                                   "--adapt"}
    assert rep["methods"]["model"].startswith("applies (the shipped") and any(m["fits"] for m in rep["models"])
    assert rep["methods"]["mtf-glp-hpm"] == ("applies (--fast; the default, no --method, learns a correction of it: "
                                             "--adapt --adapt-base mtf-glp-hpm --adapt-steps 300)")
    alpha = write_tif(tmp_path / "a.tif", np.concatenate([np.full((1, 16, 16), 255, "uint16"),
                                                          np.arange(256, dtype="uint16").reshape(1, 16, 16)]),
                      transform=None, crs=None)
    flat = write_tif(tmp_path / "p.tif", np.kron(np.arange(256).reshape(16, 16), np.ones((4, 4)))[None].astype("uint16"),
                     transform=None, crs=None)
    rep = info.scene_info(alpha, flat)
    assert rep["bands"][0]["constant"] and not rep["bands"][1]["constant"] and rep["footprint"] is None
    # infer refuses a constant band whatever the method: info says so for each, not "applies"
    assert all(why.startswith("no: ") and "band 1 is constant" in why and "-b 2" in why
               for why in rep["methods"].values()), rep["methods"]
    two = write_tif(tmp_path / "b.tif", np.stack([np.arange(256, dtype="uint16").reshape(16, 16) + 7 * k
                                                  for k in range(2)]), transform=None, crs=None)
    rep = info.scene_info(two, flat)
    assert rep["methods"]["model"].startswith("no: the shipped") and "from scratch" in rep["methods"]["--adapt"]
    assert rep["methods"]["hcs"] == "applies"


def test_info_says_nothing_applies_where_infer_refuses_the_scene(tmp_path):
    """A scene with no valid MS pixel (all nodata): `info` says so for every method, as `infer`
    refuses it; the table gives the reason once."""
    ms, pan = make_pair(tmp_path / "s", size=64, ms_nodata=0)
    import rasterio

    with rasterio.open(ms, "r+") as ds:
        ds.write(np.zeros((4, 16, 16), np.uint16))
    rep = info.scene_info(ms, pan)
    assert all(why.startswith("no: ") and "no valid pixel" in why for why in rep["methods"].values())
    r = CliRunner().invoke(app, ["info", str(ms), "--pan", str(pan)], env={"COLUMNS": "300"})
    assert r.exit_code == 0 and "every method" in r.stdout and r.stdout.count("no valid pixel") == 1, r.stdout
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"), "--method", "hcs"])
    assert r.exit_code == 1 and "no valid pixel" in r.stderr


def test_info_imports_no_torch(tmp_path):
    ms, pan = make_pair(tmp_path / "s", size=32)
    code = ("import sys; from pansharp_cli.cli import app; from pansharp_cli.pipelines.info import scene_info; "
            f"scene_info({str(ms)!r}, {str(pan)!r}); print('torch' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == "False", res.stderr


@pytest.mark.parametrize("scene,outside", [("landsat8-reflectance", [4]), ("osman-urban", []),
                                           ("landsat89-dn", []), ("grip-wv2-8band", [7])])
# WV2's pan is 450-800 nm: NIR1 is found outside once the MS is registered (issue 32). NIR2 is too, physically,
# but its NNLS share sits at the 0.05 threshold and moves with the footprints' sub-pixel placement (0.026 with
# the MS resampled onto the center grid, 0.081 on its own grid at (1.30, 1.54)): not asserted
def test_info_on_the_real_pairs_json_and_table(shared_data, scene, outside):
    ms, pan = shared_data / scene / "ms.tif", shared_data / scene / "pan.tif"
    r = runner.invoke(app, ["info", str(ms), "--pan", str(pan), "--json"])
    assert r.exit_code == 0, r.stderr
    rep = json.loads(r.stdout)
    assert [b["band"] for b in rep["bands"] if b["outside_pan"]] == outside
    assert rep["pan_fit"]["r2"] > 0.8 and rep["methods"]["--adapt"].startswith("applies, starting from")
    r = runner.invoke(app, ["info", str(ms), "--pan", str(pan)])
    assert r.exit_code == 0 and "pan fit R²" in r.stdout and "--adapt" in r.stdout


def test_info_names_a_missing_file(tmp_path):
    r = runner.invoke(app, ["info", str(tmp_path / "none.tif")])
    assert r.exit_code != 0 and "none.tif" in r.stderr
