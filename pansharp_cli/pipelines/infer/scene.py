"""One scene of ``pansharp infer``: fuse it window by window into a GeoTIFF.

Memory is bounded by the window size, not the scene: each window is read from disk with a
halo wide enough for every operator (a fuser's :meth:`halo`), fused, cropped to its core and
written. Methods that need scene statistics make a first streaming pass
(:class:`classical.Moments`) before the writing pass, so the result does not depend on the
window size (tested); the reader keeps the decoded rows that the next row of windows' halos
reads again (:mod:`io.blockcache`), not the scene. A fuser (:mod:`methods.fusers`) is a
classical method or a trained network; both take the same path.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ... import __version__
from ...threads import current as threads_now, io_executor
from ...methods.classical import ClassicalOptions
from ...errors import PansharpError, UsageError
from ...physics.bandcheck import check_bands
from ...physics.kernels import MTF
from ...io.layouts import SceneFiles
from ...io.rasters import TAG_PREFIX, bounded_gdal_cache
from ...io.writing import RasterWriter, check_creation_options, check_nodata, output_profile
from ...io.pairing import SceneReader, ScenePair, check_ms_has_data
from ...physics.registration import pair_registered
from ...tiling.windows import SceneWindow, count_windows, iter_scene_windows, round_up
from ...methods.fusers import (ClassicalFuser, Fuser, MakeFuser, ModelFuser, WindowTensors, read_window, scene_halo,
                               scene_moments)

Progress = Callable[[str, int, int], None]  # (stage, windows done, windows total)
DEFAULT_WINDOW = 1024


@dataclass
class FuseReport:
    """What :func:`fuse_scene` did."""

    output: Path
    method: str
    shape: tuple[int, int, int]
    dtype: str
    windows: int
    invalid_pixels: int
    nodata: float | None
    seconds: float
    notes: list[str] = field(default_factory=list)
    adapted: dict | None = None  # what an adaptation did (steps, time, losses, seed, init)
    item: Path | None = None  # the STAC Item written beside the output (--stac)


def input_tags(role: str, path: Path, output: Path) -> dict[str, str]:
    """``ROLE`` (the absolute path), ``ROLE_REL`` (relative to the output's folder, so that a
    delivery moved as a whole still scores) and ``ROLE_FINGERPRINT`` (:func:`fsutil.fingerprint`,
    so that ``score`` can tell when the file is no longer the one fused)."""
    from ...io.fsutil import fingerprint
    from ...io.remote import is_remote

    if is_remote(path):  # read through GDAL: no relative path to keep
        return {role: str(path), f"{role}_FINGERPRINT": fingerprint(path)}
    path = Path(path).resolve()
    tags = {role: str(path), f"{role}_FINGERPRINT": fingerprint(path)}
    try:
        tags[f"{role}_REL"] = os.path.relpath(path, Path(output).resolve().parent)
    except ValueError:  # another drive (Windows): no relative path
        pass
    return tags


def output_tags(pair: ScenePair, fuser: Fuser, mtf: MTF, ref: Path | None, output: Path) -> dict[str, str]:
    """The tags ``infer`` writes; ``score`` reads them back to find the inputs and check them."""
    tags = {
        **fuser.tags(),
        **input_tags("MS", pair.ms_path, output),
        **input_tags("PAN", pair.pan_path, output),
        "RATIO": str(pair.ratio),
        "MTF": json.dumps(mtf.describe(pair.bands)),
        "SCALE": f"{pair.ms_radiometry.scale:g}",
        "RADIOMETRY": pair.ms_radiometry.rule,
        "GEOREFERENCED": "yes" if pair.georeferenced else "no",
        "VERSION": __version__,
    }
    if pair.ms_bands:
        tags["BIDX"] = ",".join(str(b) for b in pair.ms_bands)
    if pair.ms_block > 1:
        tags["MS_BLOCK"] = str(pair.ms_block)
    if pair.align != "geo":
        tags["ALIGN"] = pair.align
    if pair.align == "pixels" or not pair.georeferenced:  # the phase it was placed at, for score to re-read
        tags["MS_PHASE"] = f"{pair.ms_phase[0]:.4f},{pair.ms_phase[1]:.4f}"
    if ref is not None:
        tags |= input_tags("REF", ref, output)
    alloc = threads_now()
    if alloc is not None:  # how it ran, not what it made: not in a batch's run key
        tags["THREADS"] = alloc.describe()
    return {TAG_PREFIX + k: v for k, v in tags.items()}


def _batches(wins: list[SceneWindow], size: int) -> list[list[SceneWindow]]:
    """Consecutive windows with the same read shape and the same core inside it, at most
    ``size`` per group."""
    def key(sw: SceneWindow) -> tuple:
        return (sw.read.height, sw.read.width, sw.read_lr.height, sw.read_lr.width,
                *(sl.indices(n) for sl, n in zip(sw.inner, (sw.read.height, sw.read.width))))

    groups: list[list[SceneWindow]] = []
    for sw in wins:
        last = groups[-1] if groups else None
        if last and len(last) < size and key(last[0]) == key(sw):
            last.append(sw)
        else:
            groups.append([sw])
    return groups


def _stack(ts: list[WindowTensors]) -> WindowTensors:
    """Windows of one shape as one batch (the fields a method reads)."""
    if len(ts) == 1:
        return ts[0]
    ps = None if ts[0].pan_smooth is None else torch.cat([t.pan_smooth for t in ts])
    low = None if ts[0].pan_low is None else torch.cat([t.pan_low for t in ts])
    up = None if ts[0].ms_up is None else torch.cat([t.ms_up for t in ts])
    return WindowTensors(torch.cat([t.ms_lr for t in ts]), up,
                         torch.cat([t.pan for t in ts]), ts[0].valid, ts[0].ms_valid, ts[0].pan_valid, ps,
                         ts[0].grid, low)


def _keep_off_nodata(dn: np.ndarray, valid: np.ndarray, nodata: float) -> None:
    """Move valid values that equal ``nodata`` one step away, so they stay data: one DN for
    integers, the next representable float for floats (a value clipped to 0 beside nodata 0)."""
    if np.issubdtype(dn.dtype, np.floating) and np.isnan(nodata):
        return  # NaN equals nothing
    hit = (dn == nodata) & valid[None]
    if not hit.any():
        return
    if np.issubdtype(dn.dtype, np.integer):
        dn[hit] = nodata + 1 if nodata < np.iinfo(dn.dtype).max else nodata - 1
    else:
        nd = dn.dtype.type(nodata)
        up = np.nextafter(nd, dn.dtype.type(np.inf))
        dn[hit] = up if np.isfinite(up) else np.nextafter(nd, dn.dtype.type(-np.inf))


def output_nodata(nodata: float | None, ms_rad, pan_rad, pan_path: Path) -> tuple[float | None, str | None]:
    """The output's nodata: ``--nodata``, else the MS's, else the pan's when the output's dtype
    (the MS's) can hold it (a uint8 MS beside a uint16 pan whose nodata is 65535: it cannot);
    with a note when the pan's is left out."""
    import math

    if nodata is not None:
        return nodata, None
    if ms_rad.nodata is not None:
        return ms_rad.nodata, None
    value = pan_rad.nodata
    if value is None:
        return None, None
    kind = np.dtype(ms_rad.dtype)
    if np.issubdtype(kind, np.integer):
        info = np.iinfo(kind)
        if not (math.isfinite(value) and value == int(value) and info.min <= value <= info.max):
            return None, (f"the pan's nodata {value:g} ({pan_path.name}) does not fit the {ms_rad.dtype} output "
                          "(the MS's type), so the output has none; --nodata sets one")
    return value, None


def fuse_scene(pair: ScenePair, output: Path, fuser: Fuser | ClassicalOptions, mtf: MTF, *,
               window: int = DEFAULT_WINDOW, overwrite: bool = False,
               creation_options: dict[str, str] | None = None, nodata: float | None = None,
               ref: Path | None = None, progress: Progress | None = None, batch: int = 1,
               tags: dict[str, str] | None = None, shown_as: Path | None = None) -> FuseReport:
    """Fuse an aligned pair into a GeoTIFF on the pan grid, window by window (with ``tags``
    beside :func:`output_tags`; ``shown_as``: the name errors give ``output``, a temporary).

    The output takes the pan's CRS, transform and size, the MS band count, dtype, scale,
    descriptions and nodata (``nodata`` overrides; else the MS's, else the pan's). Invalid
    pixels are written as nodata; if none is defined they are written as 0 and reported.
    Up to ``batch`` consecutive windows of the same shape go through the method together (one
    network call on a GPU); memory grows with ``batch``.
    """
    if mtf.ratio != pair.ratio:
        raise PansharpError(f"MTF ratio {mtf.ratio} differs from the pair's ratio {pair.ratio}")
    mtf.check_fits(pair.pan_shape, pair.bands, pair.pan_path)
    ms_rad = pair.ms_radiometry
    if nodata is not None:
        check_nodata(nodata, ms_rad.dtype, pair.ms_path)
    check_creation_options(creation_options or {}, "GTiff", ms_rad.dtype)
    if isinstance(fuser, ClassicalOptions):
        fuser = ClassicalFuser(fuser, mtf)
    start = time.perf_counter()
    wins = list(iter_scene_windows(pair.pan_shape, pair.ratio, window, scene_halo(fuser, pair)))
    total = count_windows(pair.pan_shape, pair.ratio, window)
    out_nodata, nodata_note = output_nodata(nodata, ms_rad, pair.pan_radiometry, pair.pan_path)
    if out_nodata is None and np.issubdtype(np.dtype(ms_rad.dtype), np.floating):
        out_nodata = float("nan")  # a float output marks pixels without valid input as NaN, tagged nodata
    # The reader keeps in memory what the halos of a row-by-row scan read again, not the scene:
    # keeping all of an 8192² scene (167 MB) for the statistics pass's second reading raised
    # mtf-glp-hpm's peak RSS from 1.17 to 1.89 GB (2026-12-24). A scene read twice spills its
    # decoded blocks to a temporary file instead, read back rather than decoded again.
    rows = window + 2 * scene_halo(fuser, pair)
    with bounded_gdal_cache(), SceneReader(pair, rows, spill=fuser.needs_stats) as reader:
        check_ms_has_data(reader, pair)
        m = None
        if fuser.needs_stats:
            m = scene_moments(reader, pair, fuser, mtf, wins,
                              (lambda k, n: progress("statistics", k, total)) if progress else None)
        try:
            fuser.fit(m, pair.bands)
        except PansharpError as e:  # the method's own words, with the scene they are about
            raise type(e)(f"{pair.ms_path}: {e}") from None
        H, W = pair.pan_shape
        prof = output_profile(W, H, pair.bands, ms_rad.dtype, pair.crs, pair.pan_transform,
                              out_nodata, creation_options)
        invalid = 0
        tags = output_tags(pair, fuser, mtf, ref, output) | (tags or {})
        with RasterWriter(output, prof, overwrite, tags, pair.descriptions, shown_as=shown_as) as w, io_executor() as io:
            # One I/O thread reads (and prepares) the next group and writes the last one while this
            # one is fused (GDAL releases the GIL); it alone touches the datasets, one call at a time
            # (the reader's block cache spares a second decoding of the halos: io/blockcache.py).
            # Preparing on the main thread instead grew the peak RSS with the scene (16384² interp:
            # 0.97 → 1.94 GB over the run, against a flat 0.85–0.92 GB; the allocator's, not
            # Python's: tracemalloc stayed at 0.2 GB; 2026-12-24). Not two threads: GDAL's block cache is shared, and a read on one thread while another wrote
            # lost a window's last band about once in 40 fusions (2026-12-24: tests/
            # test_pipelines_infer.py::test_reads_and_writes_never_overlap).
            def read_group(group):
                return [read_window(reader, sw, pair, fuser) for sw in group]

            def write_group(items):
                for dn, core in items:
                    w.write(dn, core)

            groups = list(_batches(wins, batch))
            ahead = io.submit(read_group, groups[0]) if groups else None
            writing = None
            done = 0
            for k, group in enumerate(groups):
                ts = ahead.result()
                ahead = io.submit(read_group, groups[k + 1]) if k + 1 < len(groups) else None
                fused = fuser.apply(_stack(ts), group[0].inner).numpy()  # the windows' cores
                items = []
                for i, (sw, t) in enumerate(zip(group, ts, strict=True)):
                    rs, cs = sw.inner
                    ok = t.valid[rs, cs].numpy()
                    dn = ms_rad.to_dn(fused[i])
                    if out_nodata is not None:
                        _keep_off_nodata(dn, ok, out_nodata)
                    if not ok.all():
                        invalid += int((~ok).sum())
                        dn[:, ~ok] = out_nodata if out_nodata is not None else 0
                    items.append((dn, sw.core))
                if writing is not None:
                    writing.result()  # its error, if any, stops the run here
                writing = io.submit(write_group, items)
                done += len(group)
                if progress:
                    progress("fusing", done, total)
            if writing is not None:
                writing.result()
            if invalid == H * W:
                raise PansharpError(f"{pair.pan_path}: no valid pixel in the pan over the MS (all nodata or NaN)")
    notes = list(pair.notes) + ([nodata_note] if nodata_note and invalid else [])
    if invalid and out_nodata is None:
        notes.append(f"{invalid} pixels have no valid input and were written as 0 (no nodata value; "
                     "pass --nodata to mark them)")
    adapted = fuser.adapted if isinstance(fuser, ModelFuser) else None
    return FuseReport(Path(output), fuser.name, (pair.bands, H, W), ms_rad.dtype, total, invalid,
                      out_nodata, time.perf_counter() - start, notes, adapted)


def _same_path(a: Path, b: Path) -> bool:
    return os.path.realpath(a) == os.path.realpath(b)


WINDOW_HALO_FACTOR = 2  # the window is at least this many halos wide (a window then reads ≤ 4× its area)


def fuse_files(files: SceneFiles, output: Path, make_fuser: MakeFuser, *, ratio: int | None = None,
               scale: float | None = None, bidx: tuple[int, ...] | None = None, ms_block: int = 1,
               align: str = "geo", ms_phase: str = "auto", window: int = DEFAULT_WINDOW,
               overwrite: bool = False, creation_options: dict[str, str] | None = None,
               nodata: float | None = None, cog: bool = False, preview: Path | None = None,
               progress: Progress | None = None, batch: int = 1, inputs: tuple[Path, ...] = (),
               tags: dict[str, str] | None = None, stac: bool = False, stac_source=None) -> FuseReport:
    """Pair one scene's files, fuse it, and optionally write it as a COG, a quicklook PNG and a
    STAC Item (``tags``: more tags for the output, e.g. a batch's :func:`batch.run_key`).

    ``make_fuser(pair)`` chooses the method for the pair (and checks it fits, e.g. band count).
    With ``cog`` the creation options go to GDAL's COG driver; the tiled GeoTIFF written first
    is a temporary file. Neither ``output`` nor ``preview`` may be one of the scene's files or
    of ``inputs`` (the model's weights, the other scenes of a batch). With ``stac`` the Item
    (:func:`io.stac_out.stage_item`, at ``OUT.json``) is made from the staged output and renamed
    into place right after it, so a failure making it leaves neither; ``stac_source`` is the
    :class:`io.stac_in.StacScene` the files came from, when they did. A ``window`` narrower than
    ``WINDOW_HALO_FACTOR`` halos of the method is raised to that, with a note: below it, the
    halo read around every window would cost more than the window itself.
    """
    from ...io.fsutil import check_not_an_input, check_output_file, check_suffix, commit_file, temp_path_for
    from ...io.outputs import to_cog, write_preview
    from ...io.ownership import check_replaceable

    output = Path(output)
    sources = (files.ms, files.pan, files.ref, *inputs, *((stac_source.item_path,) if stac_source else ()))
    check_not_an_input(output, sources, option="-o")
    check_suffix(output, (".tif", ".tiff"), "-o", "a GeoTIFF" + (" (COG)" if cog else ""))
    check_output_file(output, overwrite)
    check_replaceable(output, overwrite, "geotiff", "-o")
    if stac:
        from ...io.stac_out import item_path_for

        check_not_an_input(item_path_for(output), sources, option="--stac")
        check_output_file(item_path_for(output), overwrite)
        check_replaceable(item_path_for(output), overwrite, "item", "--stac")
    if preview is not None:
        if _same_path(Path(preview), output):
            raise UsageError(f"--preview {preview}: is the output (-o {output}); the quicklook is a PNG of its own: "
                             "name it *.png")
        check_not_an_input(Path(preview), sources, option="--preview")
        check_suffix(Path(preview), (".png",), "--preview", "a PNG quicklook")
        check_output_file(Path(preview), overwrite)
        check_replaceable(Path(preview), overwrite, "png", "--preview")
    if cog:
        check_creation_options(creation_options or {}, "COG")
    pair = pair_registered(files.ms, files.pan, ratio, scale, bidx=bidx, ms_block=ms_block, align=align, ms_phase=ms_phase)
    band_notes = check_bands(pair)  # a constant band is refused before any learning or writing
    fuser, mtf = make_fuser(pair, output)
    notes = ([f"MTF {mtf.origin}"] if mtf.origin else []) + band_notes
    mtf.check_fits(pair.pan_shape, pair.bands, pair.pan_path)
    if isinstance(fuser, ClassicalOptions):
        fuser = ClassicalFuser(fuser, mtf)
    notes += fuser.notes()  # what the fusing does beyond the method (a network's blur to the nominal MTF)
    if isinstance(fuser, ClassicalFuser):
        fuser.opts.check_fits(pair.pan_shape, pair.pan_path)
    least = round_up(WINDOW_HALO_FACTOR * scene_halo(fuser, pair), pair.ratio)
    if window < least:
        notes.append(f"--window {window} is narrower than twice the {scene_halo(fuser, pair)}-pixel halo that "
                     f"{fuser.name} reads around each window; using --window {least}")
        window = least
    # The output is made in temporaries beside it and renamed into place only once the preview
    # too is written: a failure anywhere (a full disk under the PNG) leaves nothing at -o.
    staged = [temp_path_for(output)]
    try:
        report = fuse_scene(pair, staged[0], fuser, mtf, window=window, overwrite=True,
                            creation_options=None if cog else creation_options, nodata=nodata, ref=files.ref,
                            progress=progress, batch=batch, tags=tags, shown_as=output)
        if cog:
            staged.append(temp_path_for(output))
            to_cog(staged[0], staged[1], True, creation_options, shown_as=output)
        if preview is not None:
            write_preview(pair, staged[-1], Path(preview), overwrite)
        item_notes: list[str] = []
        if stac:  # the Item too is made before anything is renamed into place
            from ...io.stac_out import stage_item

            report.item, item_tmp, item_notes = stage_item(output, staged[-1], preview=preview, cog=cog,
                                                           source=stac_source)
            staged.append(item_tmp)
        commit_file(staged[-1 - bool(stac)], output)
        if stac:
            commit_file(staged[-1], report.item)
    finally:
        for tmp in staged:
            tmp.unlink(missing_ok=True)
    report.output = output
    report.notes[:0] = notes
    report.notes += item_notes
    if isinstance(fuser, ModelFuser) and fuser.checkpoint is not None:
        fuser.checkpoint.unlink(missing_ok=True)  # the adaptation is done: its output is written
    return report
