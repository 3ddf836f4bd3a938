"""The pipeline behind ``pansharp info``: what the tool sees in a scene before any work.

It pairs the files as ``infer`` would (:func:`io.pairing.pair_scene`: bands, dtypes, radiometry,
ratio, alignment, notes) and reads one window of pixels, the scene's centre (at most
:data:`SAMPLE` pan pixels a side), for the statistics: the valid share of both files, each MS
band's range (a constant band is an alpha or mask channel), and the pan's band weights, the
non-negative least-squares fit of the pan's r×r block means on the MS bands with an intercept,
with its R² and each band's correlation with the pan (no MTF: a quick look at which bands the pan
covers, e.g. Landsat's NIR outside its pan; the tool's own SRF regression blurs the pan first). It never imports torch: the shipped models are
read from their safetensors headers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from rasterio.windows import Window

from ..choices import METHODS, QUICK_STEPS, REAL_DEFAULT
from ..installed import DEFAULT_MODEL_NAME, model_dirs
from ..io.layouts import resolve_scene
from ..io.pairing import SceneReader, ScenePair
from ..physics.registration import pair_registered
from ..io.rasters import open_raster

SAMPLE = 1024  # pan pixels a side of the centre window the statistics read
OUTSIDE = (0.05, 0.6)  # a band under this part of the pan's level and this correlation: outside the pan
CONSTANT = 1e-6  # a band whose range over the window is under this ([0, 1] units) is constant


def file_info(path: Path) -> dict:
    """Driver, size, dtype, CRS, pixel size, nodata, bit depth and band names of a raster."""
    with open_raster(path) as ds:
        return {"path": str(path), "driver": ds.driver, "bands": ds.count, "width": ds.width, "height": ds.height,
                "dtype": ds.dtypes[0], "crs": ds.crs.to_string() if ds.crs else None,
                "pixel_size": [abs(ds.transform.a), abs(ds.transform.e)] if ds.crs else None,
                "nodata": None if ds.nodata is None else ("nan" if np.isnan(ds.nodata) else ds.nodata),
                "nbits": ds.tags(ns="IMAGE_STRUCTURE").get("NBITS"), "descriptions": list(ds.descriptions)}


def _window(pair: ScenePair) -> tuple[Window, Window]:
    """The centre window, on the pan grid and on the LR grid (aligned to the ratio)."""
    r, (H, W) = pair.ratio, pair.pan_shape
    h, w = (min(n, SAMPLE) // r for n in (H, W))
    y, x = ((n // r - m) // 2 for n, m in ((H, h), (W, w)))
    return Window(x * r, y * r, w * r, h * r), Window(x, y, w, h)


def band_weights(ms: np.ndarray, ms_valid: np.ndarray, pan: np.ndarray, pan_valid: np.ndarray,
                 ratio: int, phase: tuple[float, float] = (0.0, 0.0)) -> dict:
    """Non-negative least squares of the pan's means over each LR pixel's ``ratio``² footprint
    (:meth:`tiling.grid.Grid.box_means`, centred on the LR pixel) on the MS bands plus a free
    intercept (SRF weights are not negative), over the pixels valid in both; ``phase`` the MS
    grid's (``ScenePair.lr_phase``), where each footprint lies.

    ``ms`` ``(C, h, w)`` and ``pan`` ``(1, h·r, w·r)`` in [0, 1] units with their valid masks.
    Returns ``weights`` (C), ``intercept``, ``r2``, ``share`` (each band's weight times its mean,
    over the pan's mean: its part of the pan's level) and ``correlation`` (each band's with the
    block means): a band with no share and a low correlation lies outside the pan's response; one
    with no share and a high correlation is carried by a band it correlates with.
    """
    from scipy.optimize import nnls

    from ..tiling.grid import Grid

    c = ms.shape[0]
    grid = Grid(ratio, phase)  # the grid the MS is read on: each LR pixel's r×r footprint of pan
    blocks, (i0, j0) = grid.box_means(pan[0].astype(np.float64))
    whole, _ = grid.box_means(pan_valid.astype(np.float64))
    h, w = min(blocks.shape[0], ms.shape[1] - i0), min(blocks.shape[1], ms.shape[2] - j0)
    ms, ms_valid, blocks = ms[:, i0:i0 + h, j0:j0 + w], ms_valid[i0:i0 + h, j0:j0 + w], blocks[:h, :w]
    ok = ms_valid & (whole[:h, :w] == 1.0)
    n = int(ok.sum())
    if n < c + 2:
        return {"weights": None, "intercept": None, "r2": None, "share": None, "correlation": None, "pixels": n}
    x = ms[:, ok].T.astype(np.float64)
    y = blocks[ok].astype(np.float64)
    coef, _ = nnls(np.concatenate([x, np.ones((n, 1)), -np.ones((n, 1))], 1), y)
    fitted = x @ coef[:c] + coef[c] - coef[c + 1]
    total = float(((y - y.mean()) ** 2).sum())
    share = coef[:c] * x.mean(0) / max(float(y.mean()), 1e-12)
    corr = [float(np.corrcoef(x[:, k], y)[0, 1]) if x[:, k].std() > 0 else None for k in range(c)]
    return {"weights": [float(v) for v in coef[:c]], "intercept": float(coef[c] - coef[c + 1]),
            "r2": 1 - float(((y - fitted) ** 2).sum()) / total if total > 0 else None,
            "share": [float(v) for v in share], "correlation": corr, "pixels": n}


def shipped_models() -> list[dict]:
    """The shipped models' id, bands and ratio, from their safetensors headers (no torch)."""
    from safetensors import safe_open

    out, seen = [], set()
    for d in model_dirs():
        for p in sorted(d.glob("*.safetensors")) if d.is_dir() else []:
            if p.name in seen:
                continue
            seen.add(p.name)
            try:
                with safe_open(str(p), framework="numpy") as f:
                    meta = json.loads((f.metadata() or {}).get("pansharp", "{}"))
            except (OSError, ValueError, RuntimeError):
                continue
            cfg = meta.get("model") or {}
            out.append({"id": p.stem, "bands": cfg.get("bands"), "ratio": cfg.get("ratio"), "path": str(p)})
    return out


def refusal(pair: ScenePair) -> tuple[str | None, list[str]]:
    """Why ``infer`` would refuse the pair whatever the method (no valid MS pixel over the pan, a
    constant band: :func:`io.pairing.check_ms_has_data`, :func:`physics.bandcheck.check_bands`,
    the same checks on the same sample), or None; and the band notes it would print."""
    from ..errors import PansharpError
    from ..io.pairing import check_ms_has_data
    from ..physics.bandcheck import check_bands

    try:
        with SceneReader(pair) as reader:
            check_ms_has_data(reader, pair)
        return None, check_bands(pair)
    except PansharpError as e:
        return str(e), []


def applicable(pair: ScenePair, models: list[dict], refused: str | None = None) -> dict:
    """Which methods and shipped models fit the pair, with the reason when one does not
    (``refused``: why infer refuses the pair with every method, :func:`refusal`)."""
    kind = (pair.bands, pair.ratio)
    fits = [m for m in models if (m["bands"], m["ratio"]) == kind]
    default = next((m for m in models if m["id"] == DEFAULT_MODEL_NAME), None)
    start = next((m for m in fits if m["id"].startswith("base-")), None) or (
        default if default in fits else None)
    rows = {m: "applies" + (" (--fast; the default, no --method, learns a correction of it: --adapt --adapt-base "
                            f"{REAL_DEFAULT} --adapt-steps {QUICK_STEPS})" if m == REAL_DEFAULT else "") for m in METHODS}
    rows["model"] = (f"applies (the shipped {DEFAULT_MODEL_NAME})" if default in fits else
                     f"no: the shipped {DEFAULT_MODEL_NAME} takes {default['bands']} bands at ratio {default['ratio']}, "
                     f"the scene has {pair.bands} at ratio {pair.ratio}" if default else "not installed")
    rows["--adapt"] = f"applies, starting from {start['id']}" if start else (
        "applies, from scratch (no shipped model of this band count and ratio)")
    if refused is not None:
        rows = {m: f"no: {refused}" for m in rows}
    return {"methods": rows, "models": [m | {"fits": (m["bands"], m["ratio"]) == kind} for m in models]}


def scene_info(scene: Path, pan: Path | None = None, ratio: int | None = None, scale: float | None = None,
               bidx: tuple[int, ...] | None = None, ms_block: int = 1, align: str = "geo",
               ms_phase: str = "auto", ms_asset: str | None = None, pan_asset: str | None = None) -> dict:
    """Everything ``pansharp info`` reports on a scene (module docstring), as plain JSON; a STAC
    Item's pan and MS are its assets (:mod:`io.stac_in`, ``ms_asset``/``pan_asset``)."""
    from rasterio.warp import transform_bounds
    from rasterio.transform import array_bounds

    from ..errors import UsageError
    from ..io.stac_in import is_stac_item, read_stac_scene

    if is_stac_item(Path(scene)):
        files = read_stac_scene(Path(scene), pan, ms_asset, pan_asset).files
    elif ms_asset is not None or pan_asset is not None:
        raise UsageError("--ms-asset/--pan-asset: only when SCENE is a STAC Item (.json)")
    else:
        files = resolve_scene(Path(scene), pan)
    pair = pair_registered(files.ms, files.pan, ratio, scale, bidx=bidx, ms_block=ms_block, align=align, ms_phase=ms_phase,
                           check=False)  # no torch for a georeferenced pair: info reads, it does not estimate
    pan_win, lr_win = _window(pair)
    with SceneReader(pair) as reader:
        p, pv = reader.read_pan(pan_win)
        m, mv = reader.read_ms(lr_win)
    refused, band_notes = refusal(pair)
    names = [d or None for d in pair.descriptions]
    fit = band_weights(m, mv, p, pv, pair.ratio, pair.lr_phase)
    bands = []
    for k, name in enumerate(names):
        vals = m[k][mv]
        lo, hi = (float(vals.min()), float(vals.max())) if vals.size else (None, None)
        share, corr = (fit["share"][k], fit["correlation"][k]) if fit["share"] else (None, None)
        bands.append({"band": (pair.ms_bands or range(1, pair.bands + 1))[k], "name": name, "min": lo, "max": hi,
                      "constant": lo is not None and hi - lo < CONSTANT,
                      "weight": fit["weights"][k] if fit["weights"] else None, "share": share, "correlation": corr,
                      "outside_pan": share is not None and share < OUTSIDE[0] and (corr is None or corr < OUTSIDE[1])})
    footprint = None
    if pair.crs is not None:
        b = array_bounds(*pair.pan_shape, pair.pan_transform)  # (west, south, east, north)
        footprint = {"bounds": list(b), "wgs84": [float(v) for v in transform_bounds(pair.crs, "EPSG:4326", *b)]}
    return {"ms": file_info(files.ms), "pan": file_info(files.pan),
            "pairing": {"ratio": pair.ratio, "align": pair.align, "georeferenced": pair.georeferenced,
                        "ms_phase": list(pair.ms_phase),
                        "crs": pair.crs.to_string() if pair.crs else None, "pan_shape": list(pair.pan_shape),
                        "lr_shape": list(pair.lr_shape),
                        "ms_on_grid": pair.ms_offset is not None, "ms_offset": list(pair.ms_offset) if pair.ms_offset else None,
                        "ms_block": pair.ms_block, "bands_used": list(pair.ms_bands) if pair.ms_bands else None},
            "radiometry": {"ms": {"scale": pair.ms_radiometry.scale, "rule": pair.ms_radiometry.rule},
                           "pan": {"scale": pair.pan_radiometry.scale, "rule": pair.pan_radiometry.rule}},
            "sample": {"pan_window": [int(pan_win.col_off), int(pan_win.row_off), int(pan_win.width), int(pan_win.height)],
                       "pan_valid": float(pv.mean()), "ms_valid": float(mv.mean())},
            "footprint": footprint, "bands": bands,
            "pan_fit": {"r2": fit["r2"], "intercept": fit["intercept"], "pixels": fit["pixels"],
                        "convention": "pan r×r block means = Σ weight·MS band + intercept, non-negative least squares, "
                                      "[0, 1] units, no MTF; share = weight·band mean / pan mean; outside the pan: "
                                      f"share < {OUTSIDE[0]} and correlation with the pan < {OUTSIDE[1]}"},
            **applicable(pair, shipped_models(), refused),
            "notes": list(pair.notes) + band_notes + (["ratio 1: the MS has the pan's resolution (a pan-sharpened product?); there "
                                          "is nothing to sharpen (`prepare --mode simulate` makes pairs from such "
                                          "products)"] if pair.ratio == 1 else [])}
