"""Shared fixtures: tiny GeoTIFFs written at test time, and the real data when present."""

from __future__ import annotations

import functools
import http.server
import re
import threading
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.transform import Affine

from pansharp_cli.io.pairing import lr_grid_transform
from pansharp_cli.experiments.synthetic import write_synthetic_scene

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
UTM = CRS.from_epsg(32649)


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data``; the test is skipped (with the reason) where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data not available at {SHARED_DATA} (present in CI and on developer machines)")
    return SHARED_DATA


def write_tif(path: Path, arr: np.ndarray, crs=UTM, transform: Affine | None = None,
              nodata=None, **extra) -> Path:
    """Write ``(bands, h, w)`` with rasterio directly (independent of the code under test)."""
    prof = {"driver": "GTiff", "width": arr.shape[2], "height": arr.shape[1], "count": arr.shape[0],
            "dtype": arr.dtype.name}
    if crs is not None:
        prof["crs"] = crs
    if transform is not None:
        prof["transform"] = transform
    if nodata is not None:
        prof["nodata"] = nodata
    prof.update(extra)
    with rasterio.open(path, "w", **prof) as ds:
        ds.write(arr)
    return path


PAN_T = Affine(0.5, 0, 500000.0, 0, -0.5, 4000000.0)


def make_pair(folder: Path, size: int = 64, ratio: int = 4, bands: int = 4, seed: int = 0,
              dtype="uint16", ms_transform: Affine | None = None, pan_transform: Affine = PAN_T,
              crs=UTM, ms_crs=None, ms_nodata=None, georef=True) -> tuple[Path, Path]:
    """A random-but-smooth MS/pan pair on the convention LR grid (or ``ms_transform``)."""
    rng = np.random.default_rng(seed)
    h = size // ratio
    ms = rng.uniform(200, 1800, (bands, h, h))
    pan = np.kron(ms.mean(0), np.ones((ratio, ratio))) + rng.normal(0, 30, (size, size))
    ms, pan = ms.astype(dtype), np.clip(pan, 0, 2047).astype(dtype)[None]
    folder.mkdir(parents=True, exist_ok=True)
    if georef:
        ms_t = ms_transform if ms_transform is not None else lr_grid_transform(pan_transform, ratio)
        msp = write_tif(folder / "ms.tif", ms, ms_crs or crs, ms_t, nodata=ms_nodata)
        pp = write_tif(folder / "pan.tif", pan, crs, pan_transform)
    else:
        msp = write_tif(folder / "ms.tif", ms, None, None, nodata=ms_nodata)
        pp = write_tif(folder / "pan.tif", pan, None, None)
    return msp, pp


@pytest.fixture
def pair(tmp_path) -> tuple[Path, Path]:
    return make_pair(tmp_path / "scene")


@pytest.fixture
def synthetic_root(tmp_path) -> Path:
    """A SpaceNet classic layout with two small georeferenced synthetic scenes."""
    root = tmp_path / "spacenet"
    write_synthetic_scene(root, size=64, seed=1, key="tileA")
    write_synthetic_scene(root, size=64, seed=2, key="tileB")
    return root


STAC_SCHEMAS = Path(__file__).resolve().parent / "stac_schemas"


@pytest.fixture
def validate_stac():
    """A function that validates a STAC Item (its JSON dict) with pystac, offline: the STAC
    1.1.0 core and GeoJSON schemas ship with pystac-core, those of the eo, raster and projection
    extensions with pystac-ext-*; the processing extension's is vendored in ``tests/stac_schemas``
    (see its README). A schema from anywhere else is an error, never a download."""
    import json

    import pystac.validation as pv
    from pystac.validation.stac_validator import GetSchemaError, JsonSchemaSTACValidator

    class Offline(JsonSchemaSTACValidator):
        def _get_schema(self, schema_uri: str) -> dict:
            uri = schema_uri.rstrip("#")
            if uri not in self.schema_cache:
                raise GetSchemaError(uri, RuntimeError("not available offline"))
            return self.schema_cache[uri]

    v = Offline()
    for f in STAC_SCHEMAS.glob("*.json"):
        schema = json.loads(f.read_text())
        v.schema_cache[schema["$id"].rstrip("#")] = schema
    before = pv.RegisteredValidator.get_validator()
    pv.set_validator(v)
    try:
        yield lambda item: pv.validate_dict(item)
    finally:
        pv.set_validator(before)


class _RangeServer(http.server.SimpleHTTPRequestHandler):
    """Files of one folder with HTTP range requests (which GDAL's /vsicurl/ needs); nothing else."""

    def log_message(self, *args):
        pass

    def do_GET(self):
        f = Path(self.directory) / self.path.lstrip("/")
        if not f.is_file():
            self.send_error(404)
            return
        data = f.read_bytes()
        m = re.match(r"bytes=(\d+)-(\d*)", self.headers.get("Range", ""))
        if m:
            a = int(m[1])
            b = min(int(m[2]) if m[2] else len(data) - 1, len(data) - 1)
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {a}-{b}/{len(data)}")
            body = data[a:b + 1]
        else:
            self.send_response(200)
            body = data
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Accept-Ranges", "bytes")
        self.end_headers()
        self.wfile.write(body)


@pytest.fixture
def http_folder(tmp_path):
    """``(folder, base URL)``: a local HTTP server over ``tmp_path/www`` for the test's length."""
    www = tmp_path / "www"
    www.mkdir()
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_RangeServer, directory=str(www)))
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        yield www, f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        srv.shutdown()
        srv.server_close()
