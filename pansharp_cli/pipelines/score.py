"""The pipeline behind ``pansharp score``: find a fused file's inputs and compute every metric.

Inputs are found, in order: explicit ``--ms/--pan/--ref``; the ``PANSHARP_*`` tags ``infer``
wrote; a ``prepare`` folder given by ``--tiles``, matched by key (the fused file's name),
which also gives the reference and the MTF of the simulation. The MTF used to degrade the pan
for ``D_s`` comes from ``--sigma/--sensor`` if given, else the tags, else the manifest, else
the pair's own (its sensor's preset or metadata, else the estimate from the pair:
:func:`mtf_estimate.mtf_for_pair`).

Convention: the scene is scored window by window (:mod:`metrics.tiled`, bounded memory), in float64
on [0, 1] data: the MS and pan by their pair's scale (:mod:`io.rasters`), the fused and reference
files by their ``PANSHARP_SCALE`` tag, else by the MS's scale (they are in its units);
``--scale`` sets one scale for all. Pixels that are nodata or NaN in any input are masked. A
georeferenced fused file covering part of the pan grid is scored on the overlap.
"""

from __future__ import annotations

import json
import math
from contextlib import ExitStack
from dataclasses import dataclass, replace
from pathlib import Path

from rasterio.errors import RasterioError

from ..metrics import tiled as assess, sources
from ..errors import PansharpError, UsageError
from .. import threads
from ..io.layouts import tile_folder
from ..physics.mtf_estimate import mtf_for_pair
from ..physics.kernels import MTFSettings
from ..io.rasters import TAG_PREFIX, Radiometry, bounded_gdal_cache, is_georeferenced, open_raster, radiometry
from ..io.pairing import SceneReader
from ..physics.registration import pair_registered
from ..io.layouts import MANIFEST, read_manifest

METRIC_ORDER = assess.METRIC_ORDER
PRODUCTS = {"qnr": ("d_lambda", "d_s"), "qnr_paper": ("d_lambda_paper", "d_s_paper"),
            "hqnr": ("d_lambda_k", "d_s"), "rqnr": ("d_lambda_k", "d_s_r")}  # indices that are products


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
    align: str = "geo"
    ms_phase: str = "auto"  # where an MS placed by its pixel grids sits (--ms-phase, else the fused file's tag)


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


def tagged_input(tags: dict[str, str], role: str, fused: Path) -> Path:
    """The ``role`` input (``MS``, ``PAN``, ``REF``) an ``infer`` output names in its tags: the
    recorded absolute path, else the recorded path relative to the fused file (a delivery moved
    as a whole), whichever still holds the file fused from (its :func:`fsutil.fingerprint`
    matches ``<ROLE>_FINGERPRINT``; files written before fingerprints were recorded are taken as
    they are). A file that is there but differs is refused, naming it: scoring against it would
    give numbers about another image."""
    from ..io.fsutil import fingerprint
    from ..io.remote import is_remote

    option = {"MS": "--ms", "PAN": "--pan", "REF": "--ref"}[role]
    recorded = Path(tags[TAG_PREFIX + role])
    rel = tags.get(TAG_PREFIX + role + "_REL")
    want = tags.get(TAG_PREFIX + role + "_FINGERPRINT")
    candidates = [recorded] + ([Path(fused).parent / rel] if rel else [])
    present = [c for c in candidates if is_remote(c) or c.is_file()]  # a remote file: GDAL will say
    for c in present:
        if want is None or fingerprint(c) == want:
            return c
    if present:
        raise PansharpError(f"{present[0]}: not the file {fused} was fused from (its fingerprint "
                            f"{fingerprint(present[0])} differs from the recorded {want}: replaced or changed "
                            f"since); pass {option} {present[0]} to score against it anyway")
    raise PansharpError(f"{fused}: its {role.lower()} input {recorded} is gone"
                        + (f" (nor is it at {rel} beside the fused file)" if rel else "")
                        + f"; pass {option} with its new path")


def resolve_job(fused: Path, ms: Path | None = None, pan: Path | None = None, ref: Path | None = None,
                tiles: Path | None = None, mtf: MTFSettings | None = None, scale: float | None = None,
                ms_block: int | None = None, padding: str | None = None,
                bidx: tuple[int, ...] | None = None, align: str | None = None,
                ms_phase: str | None = None) -> ScoreJob:
    """Work out what ``fused`` is to be scored against (see the module docstring).

    ``scale`` defaults to the ``--scale`` an ``infer`` output records (its inputs were read at
    it). ``mtf`` (``--sigma``/``--sensor``) replaces the recorded MTF kernels, ``padding`` its border rule
    (any value, ``reflect`` included, overrides a tag), ``bidx`` the MS bands the file was made
    from (default: the ``PANSHARP_BIDX`` tag ``infer -b`` writes, else all), ``align`` how the
    MS sits on the pan (default: the ``PANSHARP_ALIGN`` tag ``infer --align`` writes, else geo),
    ``ms_phase`` where an MS placed by its pixel grids sits (default: the ``PANSHARP_MS_PHASE`` tag).
    """
    fused = Path(fused)
    tags = _tags(fused)
    found_by = "options"
    settings = None
    ratio = None
    tagged = TAG_PREFIX + "MS" in tags and TAG_PREFIX + "PAN" in tags
    if (ms is None or pan is None) and tagged:
        ms = ms or tagged_input(tags, "MS", fused)
        pan = pan or tagged_input(tags, "PAN", fused)
        found_by = "tags"
    if ref is None and TAG_PREFIX + "REF" in tags:
        ref = tagged_input(tags, "REF", fused)
    if tiles is not None and (ms is None or pan is None or ref is None):
        manifest = read_manifest(tiles)
        t = tile_folder(_match_tile(tiles, fused))
        if t is None or t.ms is None or t.pan is None:
            raise PansharpError(f"{fused}: the matching tile in {tiles} lacks lrms.tif or pan.tif")
        if ms is None or pan is None:
            ms, pan = ms or t.ms, pan or t.pan
            found_by = f"tiles ({Path(tiles) / MANIFEST})"
            settings = MTFSettings.from_record(manifest["parameters"].get("mtf", {}))
            ratio = manifest["parameters"].get("ratio")
        ref = ref or t.ref
    if ms is None or pan is None:
        raise PansharpError(f"{fused}: cannot find its inputs (no PANSHARP tags); pass --ms and --pan, or --tiles DIR")
    if TAG_PREFIX + "MTF" in tags and settings is None:
        d = json.loads(tags[TAG_PREFIX + "MTF"])
        settings, ratio = MTFSettings.from_record(d), d.get("ratio")
    settings = settings or MTFSettings()
    if mtf is not None:  # the kernels chosen on the command line, the recorded border rule
        settings = replace(mtf, padding=settings.padding)
    if padding is not None:
        settings = replace(settings, padding=padding)
    if scale is None and tags.get(TAG_PREFIX + "RADIOMETRY", "").startswith("--scale"):
        scale = float(tags[TAG_PREFIX + "SCALE"])  # the scale infer read its inputs at, for all files
    if bidx is None and TAG_PREFIX + "BIDX" in tags:
        bidx = tuple(int(b) for b in tags[TAG_PREFIX + "BIDX"].split(","))
    block = ms_block if ms_block is not None else int(tags.get(TAG_PREFIX + "MS_BLOCK", 1))
    align = align if align is not None else tags.get(TAG_PREFIX + "ALIGN", "geo")
    ms_phase = ms_phase if ms_phase is not None else tags.get(TAG_PREFIX + "MS_PHASE", "auto")
    return ScoreJob(fused, Path(ms), Path(pan), Path(ref) if ref else None, settings,
                    found_by, ratio, bidx, scale, block, align, ms_phase)


@dataclass(frozen=True)
class _Placed:
    """Where the fused file lies on the pan grid, and the part of the pan grid scored.

    ``rows``/``cols``: the scored pan-grid range, aligned to the ratio (so that the LR grid
    decimates it as it does the whole scene); ``offset``: (row, col) of the pan grid's origin
    in the fused file's pixels."""

    rows: tuple[int, int]
    cols: tuple[int, int]
    offset: tuple[int, int]
    partial: bool


def _place(ds, path: Path, pair, pan_path: Path) -> _Placed:
    """Put the fused file on the pan grid: the same grid, or (georeferenced) a part of it."""
    H, W = pair.pan_shape
    r = pair.ratio
    if ds.count != pair.bands:
        raise PansharpError(f"{path}: {ds.count} bands, but the MS as used has {pair.bands}"
                            + (" (pass -b with the bands the file was made from)" if pair.ms_bands is None else ""))
    whole = _Placed((0, H), (0, W), (0, 0), False)
    if not pair.georeferenced:
        if (ds.height, ds.width) != (H, W):
            raise PansharpError(f"{path}: shape {(ds.count, ds.height, ds.width)} does not match the pan grid and "
                                f"MS bands {(pair.bands, H, W)}")
        return whole
    t, pt = ds.transform, pair.pan_transform
    if not is_georeferenced(ds) or ds.crs != pair.crs:
        raise PansharpError(f"{path}: not on the pan grid of {pan_path} (CRS or geotransform differ)")
    same_pixel = math.isclose(t.a, pt.a, rel_tol=1e-6) and math.isclose(t.e, pt.e, rel_tol=1e-6) \
        and abs(t.b) < 1e-12 and abs(t.d) < 1e-12
    col, row = ~pt @ (t.c, t.f)
    if not same_pixel or abs(col - round(col)) > 1e-3 or abs(row - round(row)) > 1e-3:
        raise PansharpError(f"{path}: shape {(ds.count, ds.height, ds.width)} does not match the pan grid of "
                            f"{pan_path} (pixel size or alignment differ)")
    row, col = round(row), round(col)
    if (row, col, ds.height, ds.width) == (0, 0, H, W):
        return whole

    def span(start: int, size: int, n: int) -> tuple[int, int]:
        a, b = max(start, 0), min(start + size, n)
        a = -(-a // r) * r
        b = b if b == n else (b // r) * r
        return a, b

    rows, cols = span(row, ds.height, H), span(col, ds.width, W)
    if rows[1] - rows[0] < r or cols[1] - cols[0] < r:
        raise PansharpError(f"{path}: does not overlap the pan grid of {pan_path} by one MS pixel")
    return _Placed(rows, cols, (-row, -col), True)


def _radiometry_of(ds, path: Path, ms_radiometry: Radiometry, scale: float | None) -> Radiometry:
    """A fused or reference file's scale: ``--scale``, else its own ``PANSHARP_SCALE`` tag (what
    ``infer`` and ``prepare`` write), else the MS's scale: a fused image is in the MS's units,
    and guessing from its own values would let one bright pixel change every metric."""
    if scale is not None or TAG_PREFIX + "SCALE" in ds.tags():
        return radiometry(ds, path, scale)
    return Radiometry(ms_radiometry.scale, ds.dtypes[0], ds.nodata,
                      f"the MS's scale ({ms_radiometry.rule}); the file states none")


def _clean(v: float) -> float | None:
    return None if (math.isnan(v) or math.isinf(v)) else float(v)


def _ref_bands(ds, path: Path, pair) -> list[int] | None:
    """The reference's bands that match the MS as used: all, or the ``-b`` selection of a
    reference with the MS file's band count."""
    if ds.count == pair.bands:
        return None
    if pair.ms_bands and ds.count == pair.source_bands:
        return list(pair.ms_bands)
    raise PansharpError(f"{path}: reference has {ds.count} bands, the fused image {pair.bands}")


def assessment_config(mtf, pair) -> assess.AssessConfig:
    """The metrics' settings for a pair: its MTF's kernels on the grid its MS is read on
    (``pair.grid``; at the center phase the plain Gaussians)."""
    return assess.AssessConfig(pair.ratio, mtf.ms_kernel(pair.bands, pair.grid), mtf.pan_kernel(pair.grid),
                               mtf.padding, phase=pair.lr_phase)


def score_job(job: ScoreJob, progress=None) -> dict:
    """Compute every applicable metric for one job, window by window; returns the JSON-ready record.

    ``progress(done, total)`` is called after each tile of each pass.
    """
    pair = pair_registered(job.ms, job.pan, job.ratio, job.scale, bidx=job.bidx, ms_block=job.ms_block, align=job.align,
                      ms_phase=job.ms_phase)
    mtf = mtf_for_pair(job.mtf, pair)
    mtf.check_fits(pair.pan_shape, pair.bands, job.pan)

    r, H, W = pair.ratio, *pair.pan_shape
    h, w = pair.lr_shape
    notes = list(pair.notes) + ([f"MTF {mtf.origin}"] if mtf.origin else [])
    with ExitStack() as stack:
        stack.enter_context(bounded_gdal_cache())  # else GDAL's cache grows with the scene, to 5 % of RAM
        fds = stack.enter_context(open_raster(job.fused))
        placed = _place(fds, job.fused, pair, job.pan)
        rows, cols = placed.rows, placed.cols
        lr_rows = (rows[0] // r, h if rows[1] == H else rows[1] // r)
        lr_cols = (cols[0] // r, w if cols[1] == W else cols[1] // r)
        if placed.partial:
            mtf.check_fits((rows[1] - rows[0], cols[1] - cols[0]), pair.bands, job.fused)
            notes.append(f"the fused file covers part of the pan grid: scored on the overlap, pan rows "
                         f"{rows[0]}..{rows[1]} and columns {cols[0]}..{cols[1]} of {H}x{W} "
                         f"({(rows[1] - rows[0]) * (cols[1] - cols[0]) / (H * W):.1%}), aligned to the ratio; "
                         f"the MTF pads at the overlap's edges")
        frad = _radiometry_of(fds, job.fused, pair.ms_radiometry, job.scale)
        fused = sources.file_source(fds, job.fused, frad, rows, cols, placed.offset)
        reader = stack.enter_context(SceneReader(pair))
        pan = sources.reader_source(reader.read_pan, rows, cols, 1)
        ms = sources.reader_source(reader.read_ms, lr_rows, lr_cols, pair.bands)
        ref = None
        if job.ref is not None:
            rds = stack.enter_context(open_raster(job.ref))
            if (rds.height, rds.width) != (H, W):
                raise PansharpError(f"{job.ref}: reference shape {(rds.count, rds.height, rds.width)} is not on the "
                                    f"pan grid {(H, W)}")
            bands = _ref_bands(rds, job.ref, pair)
            ref = sources.file_source(rds, job.ref, _radiometry_of(rds, job.ref, pair.ms_radiometry, job.scale),
                               rows, cols, (0, 0), bands)
        cfg = assessment_config(mtf, pair)
        sums, phases = assess.accumulate(pan, ms, fused, ref, cfg, progress)
    values = assess.finalize(sums, pair.bands, r, ref is not None)
    valid, total = float(sums.get("hr.valid")), float(sums.get("hr.total"))
    if valid == 0:
        raise PansharpError(f"{job.fused}: no valid pixels to score")
    record: dict = {"path": str(job.fused)}
    for name in METRIC_ORDER:
        if name in values:
            v = values[name]
            record[name] = _clean(v)
            if record[name] is None:
                why = "infinite: identical to the reference" if math.isinf(v) else assess.why_undefined(sums, name)
                bad = [k for k in PRODUCTS.get(name, ()) if math.isnan(values.get(k, math.nan))]
                if bad:
                    why = f"a product of undefined factors: {', '.join(bad)} {'is' if len(bad) == 1 else 'are'} null"
                notes.append(f"{name} is null ({why})")
    record["inputs"] = {"ms": str(job.ms), "pan": str(job.pan), "ref": str(job.ref) if job.ref else None,
                        "found_by": job.found_by, "ratio": r,
                        "bands": list(pair.ms_bands) if pair.ms_bands else None}
    config = cfg.describe(pair.bands)
    config["q2n_name"] = f"Q{assess.padded_bands(pair.bands)}"
    config["mtf"] = mtf.describe(pair.bands)
    config["reprojection"]["phases"] = [list(p) for p in phases]
    config["data"] = {"fused_scale": frad.scale, "fused_rule": frad.rule, "ms_scale": pair.ms_radiometry.scale,
                      "pan_scale": pair.pan_radiometry.scale, "computed_on": "float64 on [0, 1], not rounded to DN"}
    config["nodata_fraction"] = round(1 - valid / total, 6)
    config["scored_window"] = {"rows": list(rows), "cols": list(cols), "pan_shape": [H, W]}
    config["skipped"] = assess.skipped(sums)
    alloc = threads.current()
    config["threads"] = alloc.describe() if alloc is not None else None
    record["config"] = config
    record["conventions"] = {
        **{name: assess.CONVENTIONS[name] for name in METRIC_ORDER if name in values},
        "data": f"float64 on [0, 1]: each file divided by its scale (fused: scale {frad.scale:g}, {frad.rule}); "
                "nodata/NaN masked",
        "pan_lr": f"pan blurred by a Gaussian MTF sigma={mtf.pan_sigma():.4g} px ({mtf.padding} padding), "
                  f"decimated by {r} from index 0",
        "ms": "resampled onto the pan-derived LR grid" if pair.ms_offset is None else "read on its own grid",
    }
    if notes:
        record["notes"] = notes
    return record


def score_options(sigma: float | str | None = None, sensor: str | None = None, padding: str | None = None,
                  **options) -> dict:
    """The keyword arguments of :func:`score_many` from a command line's choices: ``sigma``
    (pan pixels, or ``"auto"``) or ``sensor`` replace the MTF kernels an output records,
    ``padding`` its border rule; ``options``: ms, pan, ref, tiles, scale, ms_block, bidx, align, ms_phase."""
    if sigma is not None and sensor is not None:
        raise UsageError("give --sigma or --sensor, not both")
    bidx = options.get("bidx")
    if bidx is not None and len(set(bidx)) != len(bidx):
        raise UsageError(f"--bidx {','.join(map(str, bidx))!r} repeats a band")
    auto = sigma == "auto"
    override = MTFSettings(None if auto else sigma, sensor, padding or "reflect", estimate=auto)
    return dict(options, mtf=override if override.given else None, padding=padding)


def check_plot(plot: Path, paths: list[str], kwargs: dict, overwrite: bool) -> None:
    """Refuse a ``--plot`` path before any scoring: one of the inputs, not a PNG, or existing."""
    from ..io.fsutil import check_not_an_input, check_output_file, check_suffix
    from ..io.ownership import check_replaceable

    check_not_an_input(plot, [*map(Path, paths), *input_files(paths, kwargs)], option="--plot")
    check_suffix(plot, (".png",), "--plot", "a PNG chart")
    check_output_file(plot, overwrite)
    check_replaceable(plot, overwrite, "png", "--plot")


def plot_scores(records: list[dict], plot: Path, overwrite: bool) -> None:
    """The chart of ``score --plot`` (:func:`metrics.plot.plot_scores`)."""
    from ..metrics.plot import plot_scores as plot_them

    plot_them(records, plot, overwrite)


def input_files(paths: list[str], kwargs: dict) -> list[Path]:
    """Every file the fused ``paths`` are scored against (MS, pan, reference), for checking that
    an output of ``score`` is none of them. A path whose inputs cannot be resolved adds none: its
    error is reported when it is scored."""
    out = [p for p in (kwargs.get("ms"), kwargs.get("pan"), kwargs.get("ref")) if p is not None]
    for p in paths:
        try:
            job = resolve_job(Path(p), **kwargs)
        except (PansharpError, RasterioError):
            continue
        out += [job.ms, job.pan] + ([job.ref] if job.ref else [])
    return out


def _score_one(item: tuple[str, dict], progress=None) -> dict | BaseException:
    """One file's record, or the data or usage error that stopped it (returned, so that a
    worker process hands it back to be reported in input order)."""
    path, kwargs = item
    try:
        return score_job(resolve_job(Path(path), **kwargs), progress)
    except (PansharpError, RasterioError) as e:
        return e


def cpu_allocation(cpu_threads: int | None = None) -> threads.Allocation:
    """The CPU threads a run of ``score`` takes (:func:`.threads.resolve`; raises its :class:`UsageError`)."""
    return threads.resolve(cpu_threads)


def _init_worker(alloc: threads.Allocation) -> None:
    threads.apply(alloc)


def score_many(paths: list[str], kwargs: dict, jobs: int = 1, progress=None, cpu_threads: int | None = None):
    """Yield each path's record (or its error, see :func:`_score_one`) in input order.

    ``cpu_threads``: the threads to use (None: from the allocation, :mod:`pansharp_cli.threads`;
    recorded in each record's ``config.threads``). ``jobs`` > 1 scores in that many worker
    processes (spawned: no state is shared), each with an equal share of them (``--threads`` is per
    process). ``progress(done, total)`` is called per tile with one job, per file with several.
    """
    alloc = cpu_allocation(cpu_threads)
    if jobs == 1 or len(paths) == 1:
        threads.apply(alloc)
        for p in paths:
            yield _score_one((p, kwargs), progress)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    workers = min(jobs, len(paths))
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_init_worker, initargs=(threads.shared(alloc, workers),)) as pool:
        for i, result in enumerate(pool.map(_score_one, [(p, kwargs) for p in paths])):
            if progress:
                progress(i + 1, len(paths))
            yield result
