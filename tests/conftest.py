"""Shared fixtures: tiny GeoTIFFs written at test time, and the real data when present."""

from __future__ import annotations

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
