"""``infer`` as one typed request: every option, checked when the request is made, and the one
function that runs it (a classical method, a model or ``--adapt``; one scene or many).

The CLI builds an :class:`InferRequest` from its options and calls :func:`run_infer`; a Python
caller does the same, and a bad combination is refused with the same message
(:class:`errors.UsageError`, naming the option as the command line spells it). What the run
tells its user on the way (notes, progress, one-line summaries) goes through a
:class:`Reporter`; the default one says nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from ...choices import ALIGN_MODES, HCS_MODES, METHODS, PRECISIONS, QUICK_STEPS, REAL_DEFAULT, SHARPNESS_MODES, SRF_MODES
from ...errors import PansharpError, UsageError
from ...physics.kernels import MTFSettings
from .shards import parse_shard, select_shard

if TYPE_CHECKING:  # imported where they run: building a request imports no torch (physics/ahead.py)
    from .batch import SceneOutcome
    from .scene import FuseReport

Progress = Callable[[str, int, int], None]  # (stage, done, total)


class Reporter:
    """What a run says on the way; this one says nothing (subclass it to show things)."""

    def notes(self, notes: list[str]) -> None:
        """Remarks on the data or the settings (a pan found by convention, a window widened...)."""

    def info(self, line: str) -> None:
        """A line of what was done (a shard's share, a shared adaptation)."""

    def progress(self, what: str) -> AbstractContextManager[Progress | None]:
        """A context that yields a ``(stage, done, total)`` callback for ``what``, or None."""
        return nullcontext(None)


@dataclass(frozen=True)
class InferRequest:
    """Everything ``pansharp infer`` takes, in the library's own types (see ``pansharp infer
    --help`` for each option). ``method`` None is the default (:func:`default_method`: the shipped
    model on ``prepare --mode simulate`` tiles; on a real pair a short adaptation on the
    :data:`choices.REAL_DEFAULT` base, :data:`choices.QUICK_STEPS` steps, which sets ``adapt``,
    or with ``fast`` that method alone; with ``model`` or ``adapt``, the network); ``srf`` None is ``regress``
    with ``adapt``, else ``average``; ``sigma`` is a number (pan pixels) or ``"auto"``;
    ``shard`` is ``"K/N"`` or ``(K, N)``; ``creation_options`` are GDAL's ``KEY=VALUE``;
    ``scene`` may be a STAC Item (``.json``: :mod:`io.stac_in`, ``ms_asset``/``pan_asset`` choose
    its assets), and ``stac`` writes an Item beside each output (:mod:`io.stac_out`).

    Raises :class:`UsageError` on a contradiction between options, before any raster is read
    (it looks only at whether ``scene`` is a folder or a list of scenes).
    """

    scene: Path
    output: Path
    pan: Path | None = None
    bidx: tuple[int, ...] | None = None
    ms_block: int = 1
    align: str = "geo"
    ms_phase: str = "auto"  # --ms-phase: where an MS placed by its pixel grids sits (tiling.grid)
    method: str | None = None
    model: Path | None = None
    device: str = "auto"
    threads: int | None = None  # CPU threads (None: from the allocation, pansharp_cli/threads.py)
    ratio: int | None = None
    sigma: float | str | None = None
    sensor: str | None = None
    padding: str = "reflect"
    srf: str | None = None
    srf_weights: tuple[float, ...] | None = None
    adapt: bool = False
    adapt_steps: int | None = None
    adapt_minutes: float | None = None
    adapt_save: Path | None = None
    adapt_tile: int | None = None
    adapt_balance: float | None = None
    adapt_shared: bool = False
    adapt_base: str | None = None  # what --adapt's network adds its detail to (methods/glp.py: HPMBase); None: its default
    fast: bool = False  # no learning: the default's base alone on a real pair (docs/guide/infer.md: "The default")
    sharpness: str | None = None  # a network's product (physics/sharpness.py); None: nominal when it learns on the scene, else pan
    seed: int = 0
    gain: float = 0.0
    hcs_mode: str = "smart"
    hcs_smooth: int = 7
    window: int = 1024
    batch_windows: int | None = None
    creation_options: tuple[str, ...] | None = None
    nodata: float | None = None
    scale: float | None = None
    cog: bool = False
    preview: Path | None = None
    precision: str = "fp32"
    shard: str | tuple[int, int] | None = None
    stac: bool = False
    ms_asset: str | None = None
    pan_asset: str | None = None
    overwrite: bool = False
    mtf: MTFSettings = field(init=False)
    shard_kn: tuple[int, int] | None = field(init=False)
    many: bool = field(init=False)  # a folder of scenes or a .txt/.lst list of them
    learns_by_default: bool = field(init=False)  # no method chosen on a real pair: the default adaptation

    def __post_init__(self) -> None:
        if isinstance(self.shard, str):
            object.__setattr__(self, "shard_kn", parse_shard(self.shard))
        else:
            object.__setattr__(self, "shard_kn", None if self.shard is None else tuple(self.shard))
        if self.fast and (self.adapt or self.model is not None or self.method is not None):
            given = "--adapt" if self.adapt else "--model" if self.model is not None else f"--method {self.method}"
            raise UsageError(f"--fast chooses the default's method without learning; it cannot be combined with {given}")
        learns = False  # the default on a real pair: a short adaptation on the REAL_DEFAULT base
        if self.method is None and self.model is None and not self.adapt:
            chosen = default_method(Path(self.scene))
            learns = chosen == REAL_DEFAULT and not self.fast
            object.__setattr__(self, "method", None if learns else chosen)
            if learns:
                object.__setattr__(self, "adapt", True)
                object.__setattr__(self, "adapt_base", self.adapt_base or REAL_DEFAULT)
                if self.adapt_minutes is None:
                    object.__setattr__(self, "adapt_steps", self.adapt_steps or QUICK_STEPS)
        object.__setattr__(self, "learns_by_default", learns)
        if self.bidx is not None and len(set(self.bidx)) != len(self.bidx):
            raise UsageError(f"--bidx {','.join(map(str, self.bidx))!r} repeats a band")
        if self.method is not None and self.method not in METHODS + ("model",):
            raise UsageError(f"--method {self.method!r}: choose from {', '.join(METHODS + ('model',))}")
        for name, value, allowed in (("--srf", self.srf, SRF_MODES), ("--hcs-mode", self.hcs_mode, HCS_MODES),
                                     ("--align", self.align, ALIGN_MODES),
                                     ("--precision", self.precision, PRECISIONS)):
            if value is not None and value not in allowed:
                raise UsageError(f"{name} {value!r}: choose from {', '.join(allowed)}")
        if self.model is not None and self.method not in (None, "model"):
            raise UsageError(f"--model runs the network; it cannot be combined with --method {self.method}")
        if self.adapt and self.method not in (None, "model"):
            raise UsageError(f"--adapt trains the network; it cannot be combined with --method {self.method}")
        adapting_only = [n for n, v in (("--adapt-steps", self.adapt_steps), ("--adapt-minutes", self.adapt_minutes),
                                        ("--adapt-balance", self.adapt_balance), ("--adapt-tile", self.adapt_tile),
                                        ("--adapt-save", self.adapt_save), ("--adapt-shared", self.adapt_shared or None),
                                        ("--adapt-base", self.adapt_base),
                                        ("--gain", self.gain or None)) if v is not None]
        if adapting_only and not self.adapt:
            raise UsageError(f"{', '.join(adapting_only)}: only with --adapt")
        if self.sharpness is not None and self.sharpness not in SHARPNESS_MODES:
            raise UsageError(f"--sharpness {self.sharpness!r}: choose from {', '.join(SHARPNESS_MODES)}")
        if self.sharpness is not None and not self.use_model:
            raise UsageError(f"--sharpness chooses what a network's product keeps of the pan's detail; "
                             f"{self.method} is a classical method, fused as its paper defines it"
                             + (" (--fast on a real pair runs it)" if self.fast else ""))
        if self.adapt_steps is not None and self.adapt_minutes is not None:
            raise UsageError("give --adapt-steps or --adapt-minutes, not both")
        if self.precision != "fp32" and not self.use_model:
            raise UsageError(f"--precision {self.precision} runs a trained network: it applies to --model, "
                             f"--method model or --adapt (not to a classical method: this one runs {self.method}"
                             + (", --fast on a real pair)" if self.fast else ")"))
        if self.precision == "tf32" and self.adapt:
            raise UsageError("--precision tf32 is for fusing with a trained model; --adapt learns in fp32 or bf16 "
                             "(the network alone in bfloat16, the losses in float32)")
        if self.srf_weights is not None:
            from ...physics.spectral import check_srf_weights

            if self.srf_mode != "fixed":
                raise UsageError(f"--srf-weights is used by --srf fixed only (got --srf {self.srf_mode})")
            check_srf_weights(self.srf_weights)
        if self.sigma is not None and self.sensor is not None:
            raise UsageError("give --sigma or --sensor, not both")
        auto = self.sigma == "auto"
        object.__setattr__(self, "mtf", MTFSettings(None if auto else self.sigma, self.sensor, self.padding,
                                                    estimate=auto))
        from ...io.layouts import tile_folder

        s = Path(self.scene)  # many scenes: a folder of them, or a .txt/.lst list
        many = (s.is_dir() and (tile_folder(s) is None or tile_folder(s).ms is None)) or \
            (s.is_file() and s.suffix.lower() in (".txt", ".lst"))
        object.__setattr__(self, "many", many)
        if self.adapt and self.adapt_save is not None and many and not self.adapt_shared:
            raise UsageError("--adapt-save with many scenes needs --adapt-shared (one model for all)")
        if self.pan is not None and many:
            raise UsageError("--pan names the pan of one scene; with many scenes each is found by its layout")
        if self.shard is not None and not many:
            raise UsageError("--shard splits many scenes (a folder or a list); this is one scene")
        if self.adapt_shared and not many:
            raise UsageError("--adapt-shared is for many scenes (a folder or a list)")
        asset_options = [n for n, v in (("--ms-asset", self.ms_asset), ("--pan-asset", self.pan_asset)) if v is not None]
        if asset_options and not (s.suffix.lower() == ".json" and not many):
            raise UsageError(f"{', '.join(asset_options)}: only when SCENE is a STAC Item (.json)")
        if self.pan is not None and self.pan_asset is not None:
            raise UsageError("give --pan or --pan-asset, not both")

    @property
    def use_model(self) -> bool:
        return self.adapt or self.model is not None or self.method in (None, "model")

    @property
    def srf_mode(self) -> str:
        return self.srf or ("regress" if self.adapt else "average")

    @property
    def sharpness_mode(self) -> str | None:
        """``--sharpness``, else for a network learnt on a real pair (the default there,
        ``--adapt``) ``nominal``, on ``prepare --mode simulate`` tiles ``pan`` (their reference is
        the undegraded image, not an MS sensor's), and for one applied as it is (``--model``, the
        shipped model) None: the one its weights record, else ``pan``."""
        if self.sharpness is not None or not self.adapt:
            return self.sharpness
        return "nominal" if default_method(Path(self.scene)) == REAL_DEFAULT else "pan"


def default_method(scene: Path) -> str:
    """What ``infer`` starts from when no ``--method``, ``--model`` or ``--adapt`` is given:
    ``"model"`` (the shipped model) on tiles of ``prepare --mode simulate`` (a tile folder in
    such a prepare folder, or the folder itself: what the model was trained on), else
    :data:`choices.REAL_DEFAULT` (a real pair: a scene, a STAC Item, real or reduced tiles, a
    folder or list of scenes), which the default learns a correction of (``--fast``: that method
    alone). Why: the evaluation of issue 33 (README, Results; docs/measurements/classical.md)."""
    from ...io.layouts import MANIFEST, read_manifest

    for folder in (scene, scene.parent) if scene.is_dir() else ():
        if (folder / MANIFEST).is_file():
            return "model" if read_manifest(folder).get("mode") == "simulate" else REAL_DEFAULT
    return REAL_DEFAULT


@dataclass
class InferResult:
    """What :func:`run_infer` did: one scene's report, or a batch's outcomes."""

    report: FuseReport | None = None  # one scene
    outcomes: list[SceneOutcome] | None = None  # many scenes (those of this shard)
    failed: list[SceneOutcome] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed


def run_infer(req: InferRequest, reporter: Reporter | None = None) -> InferResult:
    """Fuse what ``req`` names. One scene: its :class:`FuseReport` (a data error raises); many:
    every scene's :class:`SceneOutcome` (a failing scene is reported in ``failed``, not raised)."""
    from ...io.writing import check_creation_options, parse_creation_options
    from ...methods.classical import ClassicalOptions
    from ...methods.fusers import classical_fuser, model_fuser
    from ...physics import ahead
    from .scene import fuse_files

    from ... import threads

    ahead.collect()  # what look_ahead's child found while the imports above loaded torch

    rep = reporter or Reporter()
    alloc = threads.apply(threads.resolve(req.threads))
    rep.notes(alloc.note())
    creation = parse_creation_options(list(req.creation_options) if req.creation_options else None)
    check_creation_options(creation, "COG" if req.cog else "GTiff")
    settings = req.mtf
    inputs: tuple[Path, ...] = ()
    progress_to: dict = {}
    opts = None
    precision = req.precision
    if req.use_model:
        from ...learn.device import resolve_device
        from ...learn.precision import check as check_precision
        from ...learn.precision import notes as precision_notes
        from ...learn.precision import resolve as resolve_precision

        dev = resolve_device(req.device)
        precision, chosen = resolve_precision(req.precision, dev)
        check_precision(precision, dev)
        rep.notes(([chosen] if chosen else []) + precision_notes(precision, dev, req.adapt))
    if req.adapt:
        from ...learn.adapt import DEFAULT_BALANCE, DEFAULT_STEPS, DEFAULT_TILE, AdaptOptions, starting_weights
        from ...methods.fusers import adapt_fuser

        opts = AdaptOptions(steps=req.adapt_steps or DEFAULT_STEPS, minutes=req.adapt_minutes, seed=req.seed,
                            srf=req.srf_mode, srf_weights=req.srf_weights, gain=req.gain,
                            init=str(req.model) if req.model is not None else None,
                            balance=DEFAULT_BALANCE if req.adapt_balance is None else req.adapt_balance,
                            tile=req.adapt_tile or DEFAULT_TILE, precision=precision,
                            **({"base": req.adapt_base} if req.adapt_base is not None else {}))

        def adapt_progress(step: int, total: int, loss: float) -> None:
            if progress_to.get("cb"):
                progress_to["cb"]("adapting", step, total)

        make_fuser = adapt_fuser(settings, opts, req.device, req.adapt_save, req.overwrite, adapt_progress,
                                 sharpness=req.sharpness_mode)
        inputs = tuple(starting_weights(opts))  # never an output, whatever --overwrite says
    elif req.use_model:
        make_fuser, weights_file = model_fuser(req.model, settings, req.device, precision, req.sharpness_mode)
        inputs = (weights_file,)
    else:
        make_fuser = classical_fuser(ClassicalOptions(method=req.method, srf=req.srf_mode, srf_weights=req.srf_weights,
                                                      hcs_mode=req.hcs_mode, hcs_smooth=req.hcs_smooth), settings)
    batch_windows = req.batch_windows
    if batch_windows is None:
        from ...learn.device import resolve_device
        batch_windows = 4 if req.use_model and resolve_device(req.device).type == "cuda" else 1
    kwargs = dict(ratio=req.ratio, scale=req.scale, bidx=req.bidx, ms_block=req.ms_block, align=req.align,
                  ms_phase=req.ms_phase, window=req.window,
                  creation_options=creation, nodata=req.nodata, cog=req.cog, batch=batch_windows, inputs=inputs,
                  stac=req.stac)
    if req.many:
        return _run_many(req, rep, make_fuser, opts, kwargs | {"settings": batch_settings(req, precision, opts,
                                                                                          inputs, creation)})
    from ...io.layouts import resolve_scene
    from ...io.stac_in import is_stac_item, read_stac_scene

    stac_source = None
    if is_stac_item(req.scene):
        stac_source = read_stac_scene(req.scene, req.pan, req.ms_asset, req.pan_asset)
        files = stac_source.files
        found = [f"{req.scene}: the MS is its asset {stac_source.ms_asset!r}"
                 + (f", the pan its asset {stac_source.pan_asset!r}" if stac_source.pan_asset else "")
                 + " (--ms-asset/--pan-asset choose others)"]
    else:
        files = resolve_scene(req.scene, req.pan)
        found = [] if req.pan is not None else [
            f"using the pan {files.pan} (found by the SpaceNet conventions; --pan chooses another)"]
    rep.notes(found)
    if req.adapt_save is not None:  # before any training: refused at once (the final check knows the run)
        from ...learn.adapt import check_save
        check_save(req.adapt_save, req.overwrite, (files.ms, files.pan, files.ref, req.output, req.preview, *inputs))
    with rep.progress("model" if req.use_model else req.method) as cb:
        progress_to["cb"] = cb
        report = fuse_files(files, req.output, make_fuser, overwrite=req.overwrite, preview=req.preview, progress=cb,
                            stac_source=stac_source, **kwargs)
    rep.notes(report.notes)
    report.notes[:0] = found
    return InferResult(report=report)


def batch_settings(req: InferRequest, precision: str, opts, weights: tuple[Path, ...],
                   creation: dict[str, str]) -> dict:
    """Every setting of ``req`` that shapes a batch's outputs, as JSON-able values (recorded in
    each output, part of its :func:`batch.run_key`): the method, the weights' SHA-256, the
    adaptation's options, the physics, bands, radiometry, file format, precision and pansharp's
    version. Not how the work is done (device, window, batch of windows), nor where it goes."""
    from dataclasses import asdict

    from ... import __version__
    from ...io.fsutil import sha256

    nodata = req.nodata
    return {"method": req.method if req.method not in (None, "model") else ("adapt" if req.adapt else "model"),
            "weights": [sha256(p) for p in weights], "adapt": asdict(opts) if opts is not None else None,
            "adapt_shared": req.adapt_shared, "sigma": req.sigma, "sensor": req.sensor, "padding": req.padding,
            "srf": req.srf_mode, "srf_weights": list(req.srf_weights) if req.srf_weights else None,
            "hcs": [req.hcs_mode, req.hcs_smooth] if req.method == "hcs" else None,
            "bidx": list(req.bidx) if req.bidx else None, "ms_block": req.ms_block, "align": req.align,
            "ms_phase": req.ms_phase, "ratio": req.ratio,
            "scale": req.scale, "nodata": "nan" if nodata is not None and nodata != nodata else nodata,
            "cog": req.cog, "creation_options": dict(sorted(creation.items())), "precision": precision,
            "version": __version__,
            # a network learnt on the scenes: how sharp its products are (else the method or the weights say)
            **({"sharpness": req.sharpness_mode} if req.sharpness_mode is not None else {})}


def look_ahead(req: InferRequest) -> bool:
    """Start the checks and estimates of ``req``'s scene in a forked process
    (:mod:`physics.ahead`), to run while :func:`run_infer` imports torch; it collects them. Only
    for one scene given as files or a tile folder (not many, not a STAC Item) and where
    :func:`physics.ahead.possible`. Returns whether it started. Changes no result."""
    from ... import threads
    from ...physics import ahead

    if req.many or Path(req.scene).suffix.lower() == ".json":
        return False
    return ahead.start(Path(req.scene), req.pan, req.mtf, threads.resolve(req.threads).threads, ratio=req.ratio,
                       scale=req.scale, bidx=req.bidx, ms_block=req.ms_block, align=req.align, ms_phase=req.ms_phase)


def _run_many(req: InferRequest, rep: Reporter, make_fuser, opts, kwargs: dict) -> InferResult:
    from .batch import fuse_many, list_scenes

    shared_ckpt = None
    if req.adapt and req.adapt_shared:
        from ...learn.adapt import checkpoint_path

        shared_ckpt = checkpoint_path(req.adapt_save if req.adapt_save is not None else req.output)
        if not shared_ckpt.parent.is_dir():  # made only once the batch starts: not resumable then
            shared_ckpt = None
        make_fuser = _shared_adapter(req, rep, opts, shared_ckpt)
    listed = list_scenes(req.scene)
    if Path(req.scene).is_dir():
        from ...io.layouts import unplaced_note

        rep.notes(unplaced_note(Path(req.scene), [x.files for x in listed if x.files is not None]))
    if req.shard_kn is not None:
        k, n = req.shard_kn
        total, listed = len(listed), select_shard(listed, k, n)
        how = " (--shard auto: from the job array's variables)" if str(req.shard).strip().lower() == "auto" else ""
        rep.info(f"shard {k}/{n}{how}: {len(listed)} of {total} scenes")
        if not listed:
            return InferResult(outcomes=[])
    with rep.progress("scenes") as cb:
        outcomes = fuse_many(listed, req.output, make_fuser, preview_dir=req.preview, overwrite=req.overwrite,
                             source=req.scene, on_scene=(lambda o, k, n: cb(o.key, k, n)) if cb else None, **kwargs)
    failed = [o for o in outcomes if o.status == "failed"]
    if shared_ckpt is not None and not failed:
        shared_ckpt.unlink(missing_ok=True)  # every scene is fused: the shared learning is done
    return InferResult(outcomes=outcomes, failed=failed)


def _shared_adapter(req: InferRequest, rep: Reporter, opts, checkpoint: Path | None):
    """``--adapt-shared``: pair every scene of the batch that can be paired, learn once on them."""
    from .batch import list_scenes
    from ...physics.registration import pair_registered
    from ...methods.fusers import shared_adapt_fuser

    pairs, skipped = [], []
    for x in list_scenes(req.scene):
        if x.files is None or x.problem:
            continue
        try:
            pairs.append(pair_registered(x.files.ms, x.files.pan, req.ratio, req.scale, bidx=req.bidx,
                                    ms_block=req.ms_block, align=req.align, ms_phase=req.ms_phase))
        except PansharpError as e:
            skipped.append(f"{x.key}: not learnt from ({e})")
    if not pairs:
        raise PansharpError(f"{req.scene}: no scene to learn from")
    rep.notes(skipped)
    with rep.progress("shared model") as cb:
        make = shared_adapt_fuser(pairs, req.mtf, opts, req.device, req.adapt_save, req.overwrite,
                                  (lambda s, n, loss: cb("adapting", s, n)) if cb else None, checkpoint,
                                  sharpness=req.sharpness_mode)
    rep.info(f"adapted once on {len(pairs)} scenes" + (f"; weights {req.adapt_save}" if req.adapt_save else ""))
    return make
