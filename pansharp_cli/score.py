"""The pipeline behind ``pansharp score``: find a fused file's inputs and compute every metric.

Inputs are found, in order: explicit ``--ms/--pan/--ref``; the ``PANSHARP_*`` tags ``infer``
wrote; a ``prepare`` folder given by ``--tiles``, matched by key (the fused file's name),
which also gives the reference and the MTF of the simulation. The MTF used to degrade the pan
for ``D_s`` comes from ``--sigma/--sensor`` if given, else the tags, else the manifest, else
the paper's Gaussian with σ = ratio.

Convention: the whole scene is scored in memory, in float64 on [0, 1] data: the MS and pan by
their pair's scale (:mod:`rasters`), the fused and reference files by their ``PANSHARP_SCALE``
tag, else by the MS's scale (they are in its units); ``--scale`` sets one scale for all. Pixels
that are nodata or NaN in any input are masked.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from rasterio.windows import Window

from . import metrics, physics
from .errors import PansharpError
from .layouts import tile_folder
from .physics import MTFSettings
from .rasters import (TAG_PREFIX, Radiometry, SceneReader, is_georeferenced, open_raster, pair_scene, radiometry,
                      read_window)
from .tiles import MANIFEST, read_manifest

METRIC_ORDER = ("qnr", "d_lambda", "d_s", "qnr_paper", "d_lambda_paper", "d_s_paper",
                "psnr", "ssim", "ergas", "sam", "sam_rad", "q")


@dataclass(frozen=True)
class ScoreJob:
    fused: Path
    ms: Path
    pan: Path
    ref: Path | None
    mtf: MTFSettings
    found_by: str
    ratio: int | None = None
    bidx: tuple[int, ...] | None = None
    scale: float | None = None  # --scale: one scale for every file (else each file's rule)
    ms_block: int = 1


def _tags(path: Path) -> dict[str, str]:
    with open_raster(path) as ds:
        return ds.tags()


def _match_tile(tiles: Path, fused: Path) -> Path:
    """The tile folder in a prepare output whose key the fused file's name holds (longest match),
    or the folder the fused file sits in when that is one of the tiles."""
    if fused.resolve().parent.parent == Path(tiles).resolve():
        return fused.resolve().parent
    stem = fused.name
    for suffix in (".tiff", ".tif"):
        if stem.lower().endswith(suffix):
            stem = stem[: -len(suffix)]
    keys = [d.name for d in Path(tiles).iterdir() if d.is_dir() and not d.name.startswith(".")]
    hits = sorted((k for k in keys if k == stem or k in stem), key=len, reverse=True)
    if not hits:
        raise PansharpError(f"{fused}: no tile in {tiles} matches this file's name")
    return Path(tiles) / hits[0]


def _settings_from(d: dict) -> MTFSettings:
    return MTFSettings(d.get("sigma"), d.get("sensor"), d.get("padding", "reflect"))


def resolve_job(fused: Path, ms: Path | None = None, pan: Path | None = None, ref: Path | None = None,
                tiles: Path | None = None, mtf: MTFSettings | None = None, scale: float | None = None,
                ms_block: int | None = None) -> ScoreJob:
    """Work out what ``fused`` is to be scored against (see the module docstring)."""
    fused = Path(fused)
    tags = _tags(fused)
    found_by = "options"
    settings = None
    ratio = None
    tagged = TAG_PREFIX + "MS" in tags and TAG_PREFIX + "PAN" in tags
    if (ms is None or pan is None) and tagged:
        ms = ms or Path(tags[TAG_PREFIX + "MS"])
        pan = pan or Path(tags[TAG_PREFIX + "PAN"])
        found_by = "tags"
    if ref is None and TAG_PREFIX + "REF" in tags:
        ref = Path(tags[TAG_PREFIX + "REF"])
    if tiles is not None and (ms is None or pan is None or ref is None):
        manifest = read_manifest(tiles)
        t = tile_folder(_match_tile(tiles, fused))
        if t is None or t.ms is None or t.pan is None:
            raise PansharpError(f"{fused}: the matching tile in {tiles} lacks lrms.tif or pan.tif")
        if ms is None or pan is None:
            ms, pan = ms or t.ms, pan or t.pan
            found_by = f"tiles ({Path(tiles) / MANIFEST})"
            settings = _settings_from(manifest["parameters"].get("mtf", {}))
            ratio = manifest["parameters"].get("ratio")
        ref = ref or t.ref
    if ms is None or pan is None:
        raise PansharpError(f"{fused}: cannot find its inputs (no PANSHARP tags); pass --ms and --pan, or --tiles DIR")
    if TAG_PREFIX + "MTF" in tags and settings is None:
        d = json.loads(tags[TAG_PREFIX + "MTF"])
        settings, ratio = _settings_from(d), d.get("ratio")
    if mtf is not None:
        settings = mtf
    bidx = tuple(int(b) for b in tags[TAG_PREFIX + "BIDX"].split(",")) if TAG_PREFIX + "BIDX" in tags else None
    block = ms_block if ms_block is not None else int(tags.get(TAG_PREFIX + "MS_BLOCK", 1))
    return ScoreJob(fused, Path(ms), Path(pan), Path(ref) if ref else None, settings or MTFSettings(),
                    found_by, ratio, bidx, scale, block)


@dataclass(frozen=True)
class _Grid:
    georeferenced: bool
    crs: object
    transform: object
    rule: str


def _read_whole(path: Path, ms_radiometry: Radiometry, scale: float | None) -> tuple[np.ndarray, np.ndarray, _Grid]:
    """A whole fused or reference file in [0, 1] float64, its validity ``(H, W)`` and its grid.

    Its scale: ``--scale``, else its own ``PANSHARP_SCALE`` tag (what ``infer`` and ``prepare``
    write), else the MS's scale: a fused image is in the MS's units, and guessing from its own
    values would let one bright pixel change every metric.
    """
    with open_raster(path) as ds:
        if scale is not None or TAG_PREFIX + "SCALE" in ds.tags():
            rad = radiometry(ds, path, scale)
        else:
            rad = Radiometry(ms_radiometry.scale, ds.dtypes[0], ds.nodata,
                             f"the MS's scale ({ms_radiometry.rule}); the file states none")
        a = read_window(ds, None, path)
        valid = ~np.isnan(a).any(0) if np.issubdtype(a.dtype, np.floating) else np.ones(a.shape[1:], bool)
        if ds.nodata is not None and not math.isnan(ds.nodata):
            valid &= ~(a == ds.nodata).any(0)
        grid = _Grid(is_georeferenced(ds), ds.crs, ds.transform, f"scale {rad.scale:g}, {rad.rule}")
        return rad.to_unit(a).astype(np.float64), valid, grid


def _clean(v: float) -> float | None:
    return None if (math.isnan(v) or math.isinf(v)) else float(v)


def score_job(job: ScoreJob) -> dict:
    """Compute every applicable metric for one job; returns the JSON-ready record."""
    pair = pair_scene(job.ms, job.pan, job.ratio, job.scale, bidx=job.bidx, ms_block=job.ms_block)
    mtf = job.mtf.for_pair(pair)
    mtf.check_fits(pair.pan_shape, pair.bands, job.pan)
    H, W = pair.pan_shape
    h, w = pair.lr_shape
    with SceneReader(pair) as reader:
        ms, ms_valid = reader.read_ms(Window(0, 0, w, h))
        pan, pan_valid = reader.read_pan(Window(0, 0, W, H))
    fused, fused_valid, fgrid = _read_whole(job.fused, pair.ms_radiometry, job.scale)
    if fused.shape != (pair.bands, H, W):
        raise PansharpError(f"{job.fused}: shape {fused.shape} does not match the pan grid and MS bands "
                            f"{(pair.bands, H, W)}")
    if pair.georeferenced and (not fgrid.georeferenced or fgrid.crs != pair.crs
                               or not fgrid.transform.almost_equals(pair.pan_transform)):
        raise PansharpError(f"{job.fused}: not on the pan grid of {job.pan} (CRS or geotransform differ)")
    mask_hr = fused_valid & pan_valid
    ref_t = None
    if job.ref is not None:
        ref, ref_valid, _ = _read_whole(job.ref, pair.ms_radiometry, job.scale)
        if ref.shape != fused.shape:
            raise PansharpError(f"{job.ref}: reference shape {ref.shape} differs from the fused {fused.shape}")
        mask_hr &= ref_valid
        ref_t = torch.from_numpy(ref)[None]
    if not mask_hr.any():
        raise PansharpError(f"{job.fused}: no valid pixels to score")
    pan_t = torch.from_numpy(pan.astype(np.float64))[None]
    pan_lr = physics.a_sr(pan_t, mtf.pan_kernel().double(), pair.ratio, mtf.padding)
    pan_bad = physics.a_sr(torch.from_numpy(~pan_valid).double()[None, None], mtf.pan_kernel().double(),
                           pair.ratio, mtf.padding)[0, 0]
    mask_lr = torch.from_numpy(ms_valid) & (pan_bad < 1e-9)
    inputs = metrics.MetricInputs(
        ms=torch.from_numpy(ms.astype(np.float64))[None], pan=pan_t, pan_lr=pan_lr, ratio=pair.ratio,
        ref=ref_t, mask_hr=torch.from_numpy(mask_hr)[None, None], mask_lr=mask_lr[None, None])
    fused_t = torch.from_numpy(fused)[None]
    values, notes = metrics.evaluate_what_fits(fused_t, inputs)
    record: dict = {"path": str(job.fused)}
    for name in METRIC_ORDER:
        if name in values:
            v = float(values[name][0])
            record[name] = _clean(v)
            if record[name] is None and not any(name in n and "not computed" in n for n in notes):
                why = "infinite: identical to the reference" if math.isinf(v) else "undefined: no valid block or pixel"
                notes.append(f"{name} is null ({why})")
    record["inputs"] = {"ms": str(job.ms), "pan": str(job.pan), "ref": str(job.ref) if job.ref else None,
                        "found_by": job.found_by, "ratio": pair.ratio}
    record["conventions"] = {
        **{name: metrics.METRICS[name].convention for name in METRIC_ORDER if name in values},
        "data": f"float64 on [0, 1]: each file divided by its scale (fused: {fgrid.rule}); nodata/NaN masked",
        "pan_lr": f"pan blurred by a Gaussian MTF sigma={mtf.pan_sigma():.4g} px ({mtf.padding} padding), "
                  f"decimated by {pair.ratio} from index 0",
        "ms": "resampled onto the pan-derived LR grid" if pair.ms_offset is None else "read on its own grid",
    }
    if notes:
        record["notes"] = notes
    return record
