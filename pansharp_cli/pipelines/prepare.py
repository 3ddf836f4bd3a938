"""The pipeline behind ``pansharp prepare``: training/evaluation tiles from real GeoTIFFs.

Modes:

* ``simulate`` (the paper's protocol, Wald-style): the pan-sharpened product is the reference
  HRMS; it and the pan are resized (antialiased bicubic) to ``size``; the LR-MS is
  ``A_SR(ref)`` (Gaussian MTF, decimation keeping index 0); Poisson noise of gain γ on LR-MS
  and pan.
* ``full``: real MS + pan pairs, aligned onto the LR grid of the pan, cut into tiles with no
  reference, for training on one's own scenes.
* ``reduced`` (Wald's reduced-resolution protocol for real pairs): the aligned MS is the
  reference; the LR-MS is ``A_SR(MS)`` and the pan is degraded by its own MTF to MS scale, so
  that ``score`` reports PSNR, ERGAS and SAM on real scenes of any sensor.

Output layout: ``OUT/<key>/lrms.tif``, ``pan.tif`` (and ``ref.tif`` when simulated), float32 in
[0, 1] (``PANSHARP_SCALE=1``), plus ``OUT/manifest.json`` (every parameter, the tool version,
the source paths, the sha256 of every file, the split). ``OUT`` appears only when complete.
"""

from __future__ import annotations

import json
import math
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from rasterio.transform import Affine
from rasterio.windows import Window

from .. import __version__, threads
from ..physics import operators as physics, wald
from ..choices import PREPARE_MODES as MODES
from ..errors import PansharpError, UsageError
from ..io.fsutil import check_not_an_input, public_message, sha256, staged_dir, write_json
from ..io.ownership import check_prepare_folder
from ..io.layouts import TILE_NAMES, SceneFiles, find_pan_for, find_scenes, unplaced_note
from ..physics.bandcheck import check_bands
from ..physics.mtf_estimate import mtf_for_pair
from ..physics.kernels import MTF, MTFSettings
from ..tiling.grid import Grid
from ..tiling.windows import whole_tiles
from ..io.rasters import TAG_PREFIX, is_georeferenced, open_raster, pair_radiometry, read_window
from ..io.pairing import SceneReader
from ..physics.registration import pair_registered
from ..io.writing import write_array
from ..physics.resample import resize
from ..io.layouts import MANIFEST, read_manifest
from ..io.layouts import make_split

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class PrepareOptions:
    """Settings of ``prepare`` (all recorded in the manifest)."""

    mode: str = "simulate"
    size: int = 1024  # simulate: output side in pan pixels; 0 keeps the native size
    mtf: MTF = field(default_factory=MTF)
    gain: float = 0.0
    seed: int = 0
    test_fraction: float = 0.1
    split_file: Path | None = None
    tile_size: int = 256  # full mode, pan pixels
    scale: float | None = None
    infer_ratio: bool = False  # full/reduced: the ratio of each pair from its geotransforms (mtf.ratio unused)
    ms_block: int = 1  # full/reduced: the MS was nearest-upsampled into blocks of ms_block² pixels
    align: str = "geo"  # full/reduced: "pixels" aligns by the pixel grids alone (io.pairing.pair_scene)
    ms_phase: str = "auto"  # full/reduced: where an MS placed by its pixel grids sits (--ms-phase)
    lr_phase: str | None = None  # simulate/reduced: the LR tiles' grid (--lr-phase, tiling.grid); None: the protocol's
    estimate_mtf: bool = False  # full/reduced: the MTF estimated from the pair (--sigma auto), not mtf's kernels
    sensor_mtf: bool = False  # full/reduced, no MTF chosen: each pair's sensor MTF (mtf_estimate.sensor_mtf)
    protocol: str = "tool"  # reduced: "tool" or "toolbox" (physics.wald)

    def __post_init__(self) -> None:
        r = self.mtf.ratio
        if self.lr_phase is None:  # unset: the protocol's grid (toolbox: r/2), else the center grid
            object.__setattr__(self, "lr_phase", "toolbox" if self.protocol == "toolbox" else "center")
        if (self.estimate_mtf or self.sensor_mtf) and self.mode == "simulate":
            raise UsageError("--sigma auto estimates the MTF of a real pair; simulation chooses the blur it "
                             "degrades with (--sigma, --sensor, or the paper's sigma = ratio)")
        if self.mode not in MODES:
            raise UsageError(f"unknown mode {self.mode!r}; choose from {', '.join(MODES)}")
        if self.infer_ratio and self.mode == "simulate":
            raise UsageError("simulation makes its LR-MS at a chosen ratio (--ratio); it cannot be inferred")
        if self.size < 0 or (self.size and self.size % r):
            raise UsageError(f"--size {self.size} must be 0 or a positive multiple of the ratio {r}")
        if self.tile_size <= 0 or (self.tile_size % r and not self.infer_ratio):
            raise UsageError(f"--tile-size {self.tile_size} must be a positive multiple of the ratio {r}")
        if not 0 <= self.test_fraction < 1:
            raise UsageError(f"--test-fraction must be in [0, 1), got {self.test_fraction}")
        if not (self.gain >= 0 and math.isfinite(self.gain)):
            raise UsageError(f"--gain {self.gain:g}: must be a finite number >= 0")
        if not 0 <= self.seed < 2**63:
            raise UsageError(f"--seed {self.seed}: must be from 0 to 2**63 - 1")
        wald.check(self.protocol, self.mode, self.lr_phase)
        if self.lr_phase.strip().lower() != "center":
            if self.mode == "full":
                raise UsageError(f"--lr-phase {self.lr_phase}: full-resolution tiles are cut from the pair, not "
                                 "decimated; the phase is simulate's and reduced's")
            if self.lr_phase.strip().lower() == "auto":
                raise UsageError("--lr-phase auto: the tiles are decimated here, at a phase you state "
                                 "(center, corner, toolbox or DY,DX)")
            self.phase_at(r)  # a malformed phase is refused before any file is read

    def phase_at(self, ratio: int) -> tuple[float, float]:
        """The LR tiles' phase at ``ratio`` (pan pixels, :mod:`tiling.grid`): ``--lr-phase`` parsed."""
        from ..tiling.grid import parse_phase

        return parse_phase(self.lr_phase, ratio, "--lr-phase")

    @staticmethod
    def from_choices(mode: str = "simulate", ratio: int | None = None, sigma: float | str | None = None,
                     sensor: str | None = None, padding: str = "reflect", **options) -> PrepareOptions:
        """The options of a command line: ``ratio`` None (full/reduced) reads each pair's from its
        geotransforms; ``sigma`` a number (pan pixels) or ``"auto"`` (estimated from each pair);
        with neither ``sigma`` nor ``sensor``, a real pair's sensor MTF and a simulation's σ =
        ratio. ``options``: the other fields (size, gain, seed, test_fraction, split_file, ...)."""
        if sigma is not None and sensor is not None:
            raise UsageError("give --sigma or --sensor, not both")
        auto = sigma == "auto"
        settings = MTFSettings(None if auto else sigma, sensor, padding, estimate=auto)
        mtf = replace(settings, estimate=False).build(ratio or 4)  # with --sigma auto: each pair's, estimated
        return PrepareOptions(mode=mode, mtf=mtf, estimate_mtf=settings.estimate,
                              sensor_mtf=mode != "simulate" and not settings.given,
                              infer_ratio=ratio is None and mode != "simulate", **options)


@dataclass
class TileRow:
    key: str
    split: str
    status: str  # "ok" or the error message
    shape: tuple[int, int] | None = None


@dataclass
class PrepareReport:
    output: Path
    rows: list[TileRow]
    warnings: list[str]
    seconds: float

    @property
    def errors(self) -> list[TileRow]:
        return [r for r in self.rows if r.status != "ok"]


def _key_generator(seed: int, key: str) -> torch.Generator:
    """A generator seeded from the run seed and the key, so each tile's noise is repeatable."""
    return torch.Generator().manual_seed((seed * 1_000_003 + zlib.crc32(key.encode())) % (2**63))


def _file_tags(role: str, key: str, source_scale: float, georef: bool, mtf: dict | None = None) -> dict[str, str]:
    tags = {TAG_PREFIX + "SCALE": "1", TAG_PREFIX + "ROLE": role, TAG_PREFIX + "KEY": key, TAG_PREFIX + "SOURCE_SCALE":
            f"{source_scale:g}", TAG_PREFIX + "GEOREFERENCED": "yes" if georef else "no", TAG_PREFIX + "VERSION": __version__}
    if mtf is not None:
        tags[TAG_PREFIX + "MTF"] = json.dumps(mtf)
    return tags


def _simulate_one(scene: SceneFiles, tile_dir: Path, opts: PrepareOptions) -> tuple[dict, tuple[int, int]]:
    if scene.ref is None or scene.pan is None:
        missing = "pan-sharpened reference" if scene.ref is None else "pan"
        raise PansharpError(f"{scene.key}: no {missing} file for this key")
    r = opts.mtf.ratio
    with open_raster(scene.ref) as ref_ds, open_raster(scene.pan) as pan_ds:
        if pan_ds.count != 1:
            raise PansharpError(f"{scene.pan}: pan has {pan_ds.count} bands, expected 1")
        if (ref_ds.height, ref_ds.width) != (pan_ds.height, pan_ds.width):
            raise PansharpError(f"{scene.ref} vs {scene.pan}: sizes differ "
                                f"({ref_ds.height}x{ref_ds.width} vs {pan_ds.height}x{pan_ds.width})")
        georef = is_georeferenced(pan_ds)
        if georef and (ref_ds.crs != pan_ds.crs or not ref_ds.transform.almost_equals(pan_ds.transform)):
            raise PansharpError(f"{scene.ref} vs {scene.pan}: the grids differ (CRS or geotransform)")
        ref_rad, pan_rad = pair_radiometry(ref_ds, pan_ds, scene.ref, scene.pan, opts.scale)
        ref = torch.from_numpy(ref_rad.to_unit(read_window(ref_ds, None, scene.ref)))[None]
        pan = torch.from_numpy(pan_rad.to_unit(read_window(pan_ds, None, scene.pan)))[None]
        crs, src_t, descriptions = pan_ds.crs, pan_ds.transform, tuple(ref_ds.descriptions)
        nodata = [d for d in (ref_ds.nodata, pan_ds.nodata) if d is not None]
    if not torch.isfinite(ref).all() or not torch.isfinite(pan).all():
        raise PansharpError(f"{scene.key}: the source holds NaN or infinite values")
    if nodata:
        raise PansharpError(f"{scene.key}: simulation needs tiles without nodata (nodata value {nodata[0]} set)")
    H0, W0 = ref.shape[-2:]
    if opts.size:
        H = opts.size
        W = max(r, round(W0 * opts.size / H0 / r) * r)
    else:
        H, W = H0 - H0 % r, W0 - W0 % r
    ref = (resize(ref, (H, W)) if opts.size else ref[..., :H, :W]).clamp(0, 1)
    pan = (resize(pan, (H, W)) if opts.size else pan[..., :H, :W]).clamp(0, 1)
    opts.mtf.check_fits((H, W), ref.shape[1], scene.ref)
    grid = Grid(r, opts.phase_at(r))  # the LR grid decimated on (--lr-phase; center by default)
    lrms = physics.a_sr_on(ref, opts.mtf.ms_sigmas(ref.shape[1]), grid, opts.mtf.padding)
    g = _key_generator(opts.seed, scene.key)
    lrms = physics.poisson_noise(lrms, opts.gain, g)
    pan = physics.poisson_noise(pan, opts.gain, g)
    hr_t = lr_t = None
    if georef:
        hr_t = src_t @ Affine.scale(W0 / W if opts.size else 1, H0 / H if opts.size else 1)
        lr_t = grid.lr_transform(hr_t)
    tile_dir.mkdir()
    files = {}
    for role, arr, t in (("lrms", lrms, lr_t), ("pan", pan, hr_t), ("ref", ref, hr_t)):
        path = tile_dir / f"{role}.tif"
        write_array(path, arr[0].numpy().astype(np.float32), crs if georef else None, t,
                    tags=_file_tags(role, scene.key, ref_rad.scale if role != "pan" else pan_rad.scale, georef,
                                    opts.mtf.describe(ref.shape[1]) if role == "lrms" else None),
                    descriptions=descriptions if role != "pan" else ("pan",))
        files[role] = {"path": f"{tile_dir.name}/{path.name}", "sha256": sha256(path),
                       "shape": list(arr.shape[-2:])}
    entry = {"sources": {"ref": str(scene.ref.resolve()), "pan": str(scene.pan.resolve())},
             "files": files, "georeferenced": georef,
             "radiometry": {"ref": ref_rad.rule, "pan": pan_rad.rule,
                            "ref_scale": ref_rad.scale, "pan_scale": pan_rad.scale}}
    return entry, (H, W)


def _pairs(src: Path, pan: Path | None, mode: str) -> list[SceneFiles]:
    if src.is_file():
        generic = src.stem.lower() in TILE_NAMES["ms"]  # ms.tif, MS.tif...: name it by its folder
        key = src.resolve().parent.name if generic else src.stem
        return [SceneFiles(key, pan=Path(pan) if pan else find_pan_for(src), ms=src)]
    scenes = [s for s in find_scenes(src) if s.ms is not None and s.pan is not None]
    if not scenes:
        raise PansharpError(f"{src}: no MS + pan pairs found for --mode {mode}")
    return scenes


def _tile_origins(shape: tuple[int, int], ts: int, r: int, key: str, warnings: list[str]) -> tuple[list, int, int]:
    """Origins and size of the tiles cut from an output grid of ``shape``; a scene smaller than
    one tile becomes a single tile (cropped to a multiple of ``r``)."""
    H, W = shape
    if H >= ts and W >= ts:
        return whole_tiles(H, W, ts), ts, ts
    th, tw = H - H % r, W - W % r
    if th < r or tw < r:
        raise PansharpError(f"{key}: scene of {H}x{W} pixels is too small to tile")
    warnings.append(f"{key}: smaller than one {ts}x{ts} tile; kept whole as one {th}x{tw} tile")
    return [(0, 0)], th, tw


def _pair_mtf(opts: PrepareOptions, pair, common: MTF | None) -> MTF:
    """The MTF a pair is degraded with and recorded under: ``common`` (one for a folder of
    pairs), the pair's own (``--sigma auto``, or its sensor's by default), else the chosen one."""
    if common is not None:
        return replace(common, ratio=pair.ratio)
    if opts.estimate_mtf or opts.sensor_mtf:
        return mtf_for_pair(MTFSettings(padding=opts.mtf.padding, estimate=opts.estimate_mtf), pair)
    return replace(opts.mtf, ratio=pair.ratio)


def _pair_of(scene: SceneFiles, opts: PrepareOptions):  # the pair as every mode reads it
    return pair_registered(scene.ms, scene.pan, None if opts.infer_ratio else opts.mtf.ratio, opts.scale,
                           ms_block=opts.ms_block, align=opts.align, ms_phase=opts.ms_phase)


def _survey(scenes: list[SceneFiles], opts: PrepareOptions, warnings: list[str]) -> tuple[MTF | None, tuple]:
    """What a folder's readable pairs share (one folder, one MTF and one grid): the MTF under the
    sensor default, None when every pair's own is the same, else the generic gains (noted); in full
    mode the phase every MS is read at (``lr_phase``), else (0, 0), all resampled (noted)."""
    want_mtf, want_phase = opts.sensor_mtf and len(scenes) > 1, opts.mode == "full"
    mtfs, records, phases = {}, set(), {}
    for scene in scenes if want_mtf or want_phase else ():
        try:
            pair = _pair_of(scene, opts)
            m = _pair_mtf(opts, pair, None) if want_mtf else None
        except UsageError:
            raise
        except PansharpError:
            continue
        phases[scene.key] = tuple(round(v, 6) for v in pair.lr_phase)
        if m is not None:
            mtfs[scene.key] = m
            records.add(json.dumps({k: v for k, v in m.describe(pair.bands).items() if k != "origin"}, sort_keys=True))
    common = None  # a pair that cannot be read is left out: its own error comes later, and it makes no tiles
    if len(records) > 1:
        why = "; ".join(f"{k}: {m.origin}" for k, m in mtfs.items())
        warnings.append(f"the {len(mtfs)} pairs have different MTFs, and one prepare folder trains with one: the "
                        f"generic gains 0.3 (MS) / 0.15 (pan) serve all (pass --sensor, or prepare each pair on its own "
                        f"for its own MTF); {why}")
        common = MTF(ratio=next(iter(mtfs.values())).ratio, sensor="generic", padding=opts.mtf.padding,
                     origin=f"generic gains for {len(mtfs)} pairs whose own MTFs differ")
    if len(set(phases.values())) > 1:
        warnings.append(f"the {len(phases)} pairs' MS grids sit at different phases ("
                        + "; ".join(f"{k}: ({p[0]:.2f}, {p[1]:.2f})" for k, p in phases.items())
                        + " pan px) and one prepare folder records one grid: every MS is resampled onto the center "
                          "grid (GDAL cubic); prepare each pair on its own to keep its grid")
        return common, (0.0, 0.0)
    return common, next(iter(phases.values()), (0.0, 0.0))


def _pair_tiles(scene: SceneFiles, opts: PrepareOptions, stage: Path, warnings: list[str],
                common: MTF | None = None, folder_phase: tuple[float, float] = (0.0, 0.0)
                ) -> list[tuple[str, dict, tuple[int, int]]]:
    """Tiles of a real pair: ``full`` keeps its resolution (no reference); ``reduced`` (Wald's
    protocol) degrades the MS by ``A_SR`` and the pan by its MTF to MS scale, and keeps the MS as
    the reference. ``tile_size`` counts output pan pixels (MS pixels in reduced mode). Full: the
    MS on its own grid when it sits at ``folder_phase`` (:func:`_survey`), else resampled
    onto the center grid."""
    reduced = opts.mode == "reduced"
    pair = _pair_of(scene, opts)
    warnings += [f"{scene.key}: {n}" for n in pair.notes]
    warnings += [f"{scene.key}: {n}" for n in check_bands(pair)]
    r = pair.ratio
    mtf = _pair_mtf(opts, pair, common)
    if mtf.origin:
        warnings.append(f"{scene.key}: MTF {mtf.origin}")
    if opts.tile_size % r:
        raise UsageError(f"--tile-size {opts.tile_size} must be a multiple of the ratio {r} of {scene.ms} "
                         f"(inferred from the geotransforms)")
    # An MS read on its own grid (off the pan's center grid: lr_phase): reduced, the reference is
    # that MS as delivered and the pan is degraded at its pixels' centres (tiling.grid); full
    # resolution, the LR tiles keep it (the manifest's lr_phase) when the folder's pairs share
    # its phase, else the MS is resampled onto the center grid (a folder records one grid)
    phase = tuple(round(v, 6) for v in pair.lr_phase)
    own = any(phase) and (reduced or phase == tuple(folder_phase))
    if own and reduced:
        warnings.append(f"{scene.key}: reduced: the reference is the MS on its own grid (phase "
                        f"({pair.lr_phase[0]:.2f}, {pair.lr_phase[1]:.2f}) pan px), not resampled; the pan is degraded "
                        "at its pixels' centres")
    read_as = pair if own else pair.on_center_grid()
    grid_t = (pair.ms_transform if own else pair.lr_transform) if reduced else pair.pan_transform  # output pan grid
    # reduced: tiles on the MS grid as far as the pan covers them r times over
    grid_shape = (pair.pan_shape[0] // r, pair.pan_shape[1] // r) if reduced else pair.pan_shape
    origins, th, tw = _tile_origins(grid_shape, opts.tile_size, r, scene.key, warnings)
    mtf.check_fits((th, tw), pair.bands, scene.ms if reduced else scene.pan)
    ms_sigmas = mtf.ms_sigmas(pair.bands)
    lr_grid = Grid(r, opts.phase_at(r))  # reduced: the grid the reference is decimated on (--lr-phase)
    out, skipped = [], 0
    # A reduced scene smaller than one tile is kept whole even with nodata (for scoring; its
    # invalid pixels, and those whose MTF footprint reaches one, are NaN, the tiles' nodata).
    whole_with_nodata = reduced and len(origins) == 1 and (th, tw) != (opts.tile_size, opts.tile_size)
    pan_grid = pair.grid if own else Grid(r)  # where the reduced pan's pixels sit on the pan
    with SceneReader(read_as) as reader:
        for r0, c0 in origins:
            if reduced:
                ref, mv = reader.read_ms(Window(c0, r0, tw, th))
                pan_hr, pv = reader.read_pan(Window(c0 * r, r0 * r, tw * r, th * r))
            else:
                pan, pv = reader.read_pan(Window(c0, r0, tw, th))
                ms, mv = reader.read_ms(Window(c0 // r, r0 // r, tw // r, th // r))
            if not (pv.all() and mv.all()) and not whole_with_nodata:
                skipped += 1
                continue
            if reduced:
                ref_t = torch.from_numpy(ref)[None]
                pan_t_hr = torch.from_numpy(pan_hr)[None]
                if pan_t_hr.shape[-2:] != (th * r, tw * r):
                    skipped += 1  # the pan does not extend r× beyond this tile
                    continue
                ms, pan = wald.degrade(ref_t, pan_t_hr, mv, pv, ms_sigmas, mtf, lr_grid, pan_grid, opts.protocol)
                if not (pv.all() and mv.all()):
                    ref = ref.copy()
                    ref[:, ~mv] = np.nan
            key = f"{scene.key}_r{r0:05d}_c{c0:05d}"
            tile_dir = stage / key
            tile_dir.mkdir()
            files = {}
            pan_t = grid_t @ Affine.translation(c0, r0) if pair.georeferenced else None
            lr_t = (lr_grid if reduced else pair.grid if own else Grid(r)).lr_transform(pan_t) if pan_t is not None else None
            roles = [("lrms", ms, lr_t, pair.ms_radiometry.scale), ("pan", pan, pan_t, pair.pan_radiometry.scale)]
            if reduced:
                roles.append(("ref", ref, pan_t, pair.ms_radiometry.scale))
            for role, arr, t, scale in roles:
                path = tile_dir / f"{role}.tif"
                write_array(path, arr.astype(np.float32), pair.crs, t,
                            nodata=float("nan") if whole_with_nodata else None,
                            tags=_file_tags(role, key, scale, pair.georeferenced,
                                            mtf.describe(pair.bands) if role == "lrms" and reduced else None),
                            descriptions=pair.descriptions if role != "pan" else ("pan",))
                files[role] = {"path": f"{key}/{path.name}", "sha256": sha256(path), "shape": list(arr.shape[-2:])}
            out.append((key, {"sources": {"ms": str(scene.ms.resolve()), "pan": str(scene.pan.resolve()),
                                          "window": [r0, c0, th, tw], "window_grid": "ms" if reduced else "pan"},
                              "files": files, "georeferenced": pair.georeferenced,
                              "radiometry": {"ms": pair.ms_radiometry.rule, "pan": pair.pan_radiometry.rule,
                                             "ms_scale": pair.ms_radiometry.scale,
                                             "pan_scale": pair.pan_radiometry.scale},
                              "pairing": pair.describe(), "mtf": mtf.describe(pair.bands)}, (th, tw)))
    if skipped:
        warnings.append(f"{scene.key}: {skipped} tiles skipped for holding nodata or NaN pixels")
    if not out:
        raise PansharpError(f"{scene.key}: no complete {th}x{tw} tile without nodata fits the scene")
    return out


def prepare(src: Path, out: Path, opts: PrepareOptions, *, pan: Path | None = None, overwrite: bool = False,
            progress: Progress | None = None, cpu_threads: int | None = None) -> PrepareReport:
    """Write a ``prepare`` folder (layout in the module docstring) on ``cpu_threads`` threads
    (:func:`.threads.resolve`'s). A key that fails (missing file, bad raster...) is reported in
    the returned rows and the others are still written; the manifest records both."""
    threads.apply(threads.resolve(cpu_threads))
    start = time.perf_counter()
    src, out = Path(src), Path(out)
    if not src.exists():
        raise PansharpError(f"{src}: no such file or folder")
    check_not_an_input(out, (src, pan, opts.split_file), folder=True, option="OUT")
    if overwrite and (out / MANIFEST).is_file():
        check_prepare_folder(out, MANIFEST)  # a user's notes in it would go with the folder
    _check_mtf_fits_tiles(opts)
    warnings: list[str] = []
    rows: list[TileRow] = []
    tiles: dict[str, dict] = {}
    with staged_dir(out, overwrite, marker=MANIFEST, what="pansharp prepare") as stage:
        if opts.mode == "simulate":
            if src.is_file():
                raise PansharpError(f"{src}: simulation mode needs a folder of SpaceNet-style tiles")
            scenes = find_scenes(src)
            warnings += unplaced_note(src, scenes)
            split, w = make_split([s.key for s in scenes], opts.split_file, opts.test_fraction, opts.seed)
            warnings += w
            for k, scene in enumerate(scenes, 1):
                try:
                    entry, shape = _simulate_one(scene, stage / scene.key, opts)
                    entry["split"] = split[scene.key]
                    tiles[scene.key] = entry
                    rows.append(TileRow(scene.key, split[scene.key], "ok", shape))
                except UsageError:
                    raise  # the options' fault, the same for every key: stop with one message
                except PansharpError as e:
                    rows.append(TileRow(scene.key, split[scene.key], public_message(str(e), stage, out)))
                if progress:
                    progress(scene.key, k, len(scenes))
        else:
            pairs = _pairs(src, pan, opts.mode)
            if src.is_dir():
                warnings += unplaced_note(src, find_scenes(src))
            if opts.estimate_mtf and len(pairs) > 1:
                raise UsageError(f"--sigma auto: {src} holds {len(pairs)} pairs, and one prepare folder trains with "
                                 "one MTF; prepare each pair on its own, or pass --sigma or --sensor")
            made: list[tuple[str, dict, tuple[int, int]]] = []
            ratios: dict[int, str] = {}
            common, folder_phase = _survey(pairs, opts, warnings)
            for k, scene in enumerate(pairs, 1):
                try:
                    cut = _pair_tiles(scene, opts, stage, warnings, common, folder_phase)
                    r = cut[0][1]["pairing"]["ratio"]
                    if ratios and r not in ratios:
                        first = next(iter(ratios.items()))
                        raise PansharpError(f"{scene.ms}: ratio {r}, but {first[1]} has ratio {first[0]}; "
                                            "one prepare folder holds one ratio")
                    ratios.setdefault(r, str(scene.ms))
                    made += cut
                except UsageError:
                    raise
                except PansharpError as e:
                    rows.append(TileRow(scene.key, "-", public_message(str(e), stage, out)))
                if progress:
                    progress(scene.key, k, len(pairs))
            split, w = make_split([m[0] for m in made], opts.split_file, opts.test_fraction, opts.seed)
            warnings += w
            for key, entry, shape in made:
                entry["split"] = split[key]
                tiles[key] = entry
                rows.append(TileRow(key, split[key], "ok", shape))
        if not tiles:
            raise PansharpError(f"{src}: no tile could be prepared ({rows[0].status if rows else 'nothing found'})")
        mtf = opts.mtf if opts.mode == "simulate" else replace(opts.mtf, ratio=next(iter(ratios)))
        mtf_record = (_one_mtf(tiles) if opts.estimate_mtf or opts.sensor_mtf
                      else mtf.describe(_bands_of(stage, tiles)))
        manifest = {
            "tool": "pansharp", "version": __version__, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "mode": opts.mode, "source": str(src.resolve()),
            "parameters": {"size": opts.size, "tile_size": opts.tile_size if opts.mode != "simulate" else None,
                           "ratio": mtf.ratio, "mtf": mtf_record, "gain": opts.gain, "seed": opts.seed,
                           "test_fraction": opts.test_fraction,
                           "split_file": str(Path(opts.split_file).resolve()) if opts.split_file else None,
                           "scale": opts.scale, "ms_block": opts.ms_block, "align": opts.align, "ms_phase": opts.ms_phase, "dtype": "float32", "units": "[0, 1] = source value / source scale",
                           "resize": "antialiased bicubic, align_corners=False" if opts.mode == "simulate" else None,
                           "tile_size_grid": {"simulate": None, "full": "pan pixels",
                                              "reduced": "MS pixels (the reduced pan grid)"}[opts.mode],
                           "decimation": "LR pixel i centred on pan pixel ratio*i + lr_phase (tiling.grid); the MTF "
                                         "shifted by lr_phase's fraction, sampled at its whole part",
                           "protocol": opts.protocol if opts.mode == "reduced" else None,
                           "degradation": wald.DESCRIPTION[opts.protocol]
                           if opts.mode == "reduced" else None,
                           "lr_phase": list(opts.phase_at(mtf.ratio) if opts.mode != "full" else folder_phase)},
            "split": {name: sorted(k for k, e in tiles.items() if e["split"] == name)
                      for name in sorted({e["split"] for e in tiles.values()})},
            "tiles": tiles,
            "errors": {r.key: r.status for r in rows if r.status != "ok"},
            "warnings": warnings,
        }
        write_json(stage / MANIFEST, manifest)
    return PrepareReport(out, rows, warnings, time.perf_counter() - start)


def _check_mtf_fits_tiles(opts: PrepareOptions) -> None:
    """Refuse once, before any key runs, an MTF larger than every tile will be (each tile is
    checked again with its exact size). Simulate: tiles are ``--size`` high; full: tiles are
    ``--tile-size`` pan pixels; reduced: ``--tile-size`` MS pixels."""
    side = opts.size if opts.mode == "simulate" else opts.tile_size
    if opts.estimate_mtf or opts.sensor_mtf or (opts.infer_ratio and opts.mtf.sigma is None and opts.mtf.sensor is None):
        return  # an estimate, a sensor's, or the default sigma = the ratio, not known yet: each pair is checked
    if side:
        opts.mtf.check_fits((side, side), None, f"--size {side}" if opts.mode == "simulate" else f"--tile-size {side}")


def _one_mtf(tiles: dict[str, dict]) -> dict:
    """The MTF every tile was degraded with (what the manifest records for ``train`` and ``score
    --tiles``); an error, not a guess, if the tiles' MTFs differ (their origins may)."""
    records = {json.dumps({k: v for k, v in e["mtf"].items() if k != "origin"}, sort_keys=True): e["mtf"]
               for e in tiles.values()}
    if len(records) > 1:
        raise PansharpError(f"the tiles were degraded with {len(records)} different MTFs, and one prepare folder "
                            "records one: prepare each pair on its own, or pass --sensor or --sigma")
    return next(iter(records.values()))


def _bands_of(stage: Path, tiles: dict[str, dict]) -> int:
    first = next(iter(tiles.values()))["files"]["lrms"]["path"]
    with open_raster(stage / first) as ds:
        return ds.count
