"""The public Python API (pansharp_cli/api.py): the CLI's requests and functions, for scripts (issue 34)."""

import subprocess
import sys

import pytest
import rasterio

from pansharp_cli import api
from pansharp_cli.api import (InferRequest, PansharpError, PrepareOptions, PrepareRequest, ScoreRequest, TrainRequest,
                              UsageError, fuse, prepare, score, train)


def test_importing_the_api_imports_no_torch():
    code = "import sys, pansharp_cli.api; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr


def test_every_public_name_is_there():
    for name in api.__all__:
        assert getattr(api, name) is not None, name
    with pytest.raises(AttributeError):
        api.NoSuchThing  # noqa: B018


def test_fuse_then_score_a_pair(pair, tmp_path):
    ms, pan = pair
    out = tmp_path / "fused.tif"
    result = fuse(InferRequest(scene=ms, pan=pan, output=out, method="hcs"))
    assert result.report.output == out and result.report.shape[0] == 4
    with rasterio.open(out) as ds, rasterio.open(pan) as p:
        assert (ds.count, ds.width, ds.height, ds.crs) == (4, p.width, p.height, p.crs)
    with pytest.raises(PansharpError, match="exists"):  # the CLI's refusal, raised
        fuse(InferRequest(scene=ms, pan=pan, output=out, method="hcs"))
    bad = tmp_path / "not-a-raster.tif"
    bad.write_text("no")
    outcomes = list(score(ScoreRequest((str(out), str(bad)))))
    assert [o.path for o in outcomes] == [str(out), str(bad)]
    assert outcomes[0].error is None and 0 < outcomes[0].record["hqnr"] <= 1
    assert outcomes[1].record is None and isinstance(outcomes[1].error, PansharpError)


def test_a_contradiction_is_a_usage_error(pair, tmp_path):
    with pytest.raises(UsageError):
        list(score(ScoreRequest(("x.tif",), sigma=1.0, sensor="QB")))
    with pytest.raises(UsageError):
        list(score(ScoreRequest(())))
    with pytest.raises(UsageError):
        TrainRequest(tiles=tmp_path, steps=1, epochs=1)


def test_prepare_then_train_briefly(synthetic_root, tmp_path):
    tiles = tmp_path / "tiles"
    report = prepare(PrepareRequest(synthetic_root, tiles, PrepareOptions.from_choices(size=32)))
    assert not report.errors and (tiles / "manifest.json").is_file()
    run = train(TrainRequest(tiles=tiles, out=tmp_path / "run", steps=2, settings={"group": "pan-tilt"}))
    assert run.steps == 2 and (tmp_path / "run" / "model.safetensors").is_file()
