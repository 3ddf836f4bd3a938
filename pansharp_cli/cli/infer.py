"""``pansharp infer``: fuse one scene or many, with a classical method, a model or ``--adapt``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from ..errors import PansharpError, UsageError
from .common import (Bidx, CreationOpt, Device, DeviceOpt, HcsMode, JsonOpt, Method, MsBlock,
                     Overwrite, Padding, PaddingOpt, PanOpt, Precision, Quiet, Ratio, SEED_MAX,
                     Scale, SensorOpt, Sigma, Srf, SrfWeights, _bidx, _errors, _finite,
                     _mtf_settings, _positive, _progress, _srf_weights, _warn, command, err, out)


@command
def infer(
    scene: Annotated[Path, typer.Argument(metavar="SCENE", help="MS GeoTIFF or tile folder; or a folder of scenes / a .txt list of them (then -o is a folder).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output GeoTIFF (a folder for many scenes).", show_default=False)],
    pan: PanOpt = None,
    bidx: Bidx = None,
    ms_block: MsBlock = 1,
    method: Annotated[Method | None, typer.Option("--method", help="Fusion method (default: the shipped model; model: a trained network).")] = None,
    model: Annotated[Path | None, typer.Option("--model", help="Trained model: a run folder or a .safetensors file (default: the shipped one).")] = None,
    device: DeviceOpt = Device.auto,
    ratio: Ratio = None,
    sigma: Sigma = None,
    sensor: SensorOpt = None,
    padding: PaddingOpt = Padding.reflect,
    srf: Annotated[Srf | None, typer.Option("--srf", help="SRF of the pan: Brovey's band weights (default average), or what --adapt trains with (default regress).")] = None,
    srf_weights: SrfWeights = None,
    adapt: Annotated[bool, typer.Option("--adapt", help="Learn on the scene itself first (GDD + pan-tilt EI, no ground truth), then fuse it.", rich_help_panel="Adapting to the scene")] = False,
    adapt_steps: Annotated[int | None, typer.Option("--adapt-steps", min=1, help="Training steps of --adapt (default 1000: 2 to 10 minutes on 2 CPU cores, by CPU; README).", rich_help_panel="Adapting to the scene")] = None,
    adapt_minutes: Annotated[float | None, typer.Option("--adapt-minutes", callback=_positive, help="Train for this wall time instead of a number of steps (not repeatable).", rich_help_panel="Adapting to the scene")] = None,
    adapt_save: Annotated[Path | None, typer.Option("--adapt-save", help="Also save the adapted weights (.safetensors), to fuse other scenes with --model.", rich_help_panel="Adapting to the scene")] = None,
    adapt_tile: Annotated[int | None, typer.Option("--adapt-tile", min=16, help="Side of the tiles --adapt learns on, pan pixels (default 128; a window may hold up to 5 % nodata, masked in the losses).", rich_help_panel="Adapting to the scene")] = None,
    adapt_balance: Annotated[float | None, typer.Option("--adapt-balance", min=0.0, callback=_finite, help="Weight of the band-balance prior of --adapt (default 0, off: the paper's GDD + EI only; losses.BALANCE_WEIGHT; 0.02, the default until 2026-12-17: see the README).", rich_help_panel="Adapting to the scene")] = None,
    adapt_shared: Annotated[bool, typer.Option("--adapt-shared", help="Many scenes: learn once on tiles of all of them, instead of once per scene.", rich_help_panel="Adapting to the scene")] = False,
    seed: Annotated[int, typer.Option("--seed", min=0, max=SEED_MAX, help="Seed of --adapt (tiles, initialisation, order, transforms).", rich_help_panel="Adapting to the scene")] = 0,
    gain: Annotated[float, typer.Option("--gain", min=0.0, callback=_finite, help="Poisson gain of the data in [0, 1] units: --adapt trains with SURE when above 0.", rich_help_panel="Adapting to the scene")] = 0.0,
    hcs_mode: Annotated[HcsMode, typer.Option("--hcs-mode", help="HCS variant (Padwick 2010).")] = HcsMode.smart,
    hcs_smooth: Annotated[int, typer.Option("--hcs-smooth", min=1, help="HCS smart: smoothing box, pan pixels (odd).")] = 7,
    window: Annotated[int, typer.Option("--window", min=16, help="Window side in pan pixels (memory bound).")] = 1024,
    batch_windows: Annotated[int | None, typer.Option("--batch-windows", min=1, help="Windows per network call (default: 4 on a GPU, 1 on the CPU).")] = None,
    co: CreationOpt = None,
    nodata: Annotated[float | None, typer.Option("--nodata", help="Nodata value of the output.")] = None,
    scale: Scale = None,
    cog: Annotated[bool, typer.Option("--cog", help="Write a Cloud-Optimized GeoTIFF with overviews.")] = False,
    preview: Annotated[Path | None, typer.Option("--preview", help="Quicklook PNG: interpolated MS | fused | pan (a folder for many scenes).")] = None,
    precision: Annotated[Precision, typer.Option("--precision", help="The network's arithmetic: fp32 (IEEE on every device), tf32 (GPUs: TensorFloat-32 convolutions), or bf16 autocast: it pays only on GPUs and on CPUs with AMX or AVX512-BF16 (about 2.6x faster there; about 6.5x slower on an AVX2-only CPU, where infer says so); their effect on quality: benchmarks/README.md.")] = Precision.fp32,
    shard: Annotated[str | None, typer.Option("--shard", metavar="K/N", help="Many scenes: fuse only shard K of N (K from 1 to N; each scene's shard depends on its name alone), to split a delivery over jobs.")] = None,
    overwrite: Overwrite = False,
    quiet: Quiet = False,
    as_json: JsonOpt = False,
) -> None:
    """Pansharpen scenes into GeoTIFFs on the pan grid (window by window, bounded memory)."""
    from ..pipelines.infer import parse_shard
    if shard is not None:
        try:
            shard_kn = parse_shard(shard)
        except UsageError as e:
            raise typer.BadParameter(str(e)) from None
    from ..methods.classical import ClassicalOptions
    from ..pipelines.infer import fuse_files
    from ..methods.fusers import classical_fuser, model_fuser
    from ..io.layouts import resolve_scene, tile_folder
    from ..io.rasters import check_creation_options, parse_creation_options

    bands = _bidx(bidx)
    if model is not None and method not in (None, Method.model):
        raise typer.BadParameter(f"--model runs the network; it cannot be combined with --method {method.value}")
    if adapt and method not in (None, Method.model):
        raise typer.BadParameter(f"--adapt trains the network; it cannot be combined with --method {method.value}")
    adapting_only = [n for n, v in (("--adapt-steps", adapt_steps), ("--adapt-minutes", adapt_minutes),
                                    ("--adapt-balance", adapt_balance), ("--adapt-tile", adapt_tile),
                                    ("--adapt-save", adapt_save), ("--adapt-shared", adapt_shared or None),
                                    ("--gain", gain or None)) if v is not None]
    if adapting_only and not adapt:
        raise typer.BadParameter(f"{', '.join(adapting_only)}: only with --adapt")
    if adapt_steps is not None and adapt_minutes is not None:
        raise typer.BadParameter("give --adapt-steps or --adapt-minutes, not both")
    use_model = adapt or model is not None or method in (None, Method.model)
    if precision != Precision.fp32 and (adapt or not use_model):
        raise typer.BadParameter(f"--precision {precision.value} runs a trained network: it applies to --model or "
                                 "the default model (not to a classical --method, nor to --adapt)")
    srf_mode = (srf.value if srf else ("regress" if adapt else "average"))
    weights = _srf_weights(srf_weights, srf_mode)
    many = (scene.is_dir() and (tile_folder(scene) is None or tile_folder(scene).ms is None)) or \
        (scene.is_file() and scene.suffix.lower() in (".txt", ".lst"))
    progress_to: dict = {}
    with _errors():
        creation = parse_creation_options(co)
        check_creation_options(creation, "COG" if cog else "GTiff")
        settings = _mtf_settings(sigma, sensor, padding)
        inputs: tuple[Path, ...] = ()
        if adapt:
            from ..learn.adapt import DEFAULT_BALANCE, DEFAULT_STEPS, DEFAULT_TILE, AdaptOptions
            from ..methods.fusers import adapt_fuser

            if adapt_save is not None and many and not adapt_shared:
                raise typer.BadParameter("--adapt-save with many scenes needs --adapt-shared (one model for all)")
            opts = AdaptOptions(steps=adapt_steps or DEFAULT_STEPS, minutes=adapt_minutes, seed=seed, srf=srf_mode,
                                srf_weights=weights, gain=gain, init=str(model) if model is not None else None,
                                balance=DEFAULT_BALANCE if adapt_balance is None else adapt_balance,
                                tile=adapt_tile or DEFAULT_TILE)

            def adapt_progress(step: int, total: int, loss: float) -> None:
                if progress_to.get("cb"):
                    progress_to["cb"]("adapting", step, total)
            from ..learn.adapt import starting_weights

            make_fuser = adapt_fuser(settings, opts, device.value, adapt_save, overwrite, adapt_progress)
            inputs = tuple(starting_weights(opts))  # never an output, whatever --overwrite says
        elif use_model:
            from ..learn.precision import check as check_precision
            from ..learn.device import resolve_device

            from ..learn.precision import notes as precision_notes

            check_precision(precision.value, resolve_device(device.value))
            _warn(precision_notes(precision.value, resolve_device(device.value)), quiet)
            make_fuser, weights_file = model_fuser(model, settings, device.value, precision.value)
            inputs = (weights_file,)
        else:
            make_fuser = classical_fuser(ClassicalOptions(method=method.value, srf=srf_mode, srf_weights=weights,
                                                          hcs_mode=hcs_mode.value, hcs_smooth=hcs_smooth), settings)
        if batch_windows is None:
            from ..learn.device import resolve_device
            batch_windows = 4 if use_model and resolve_device(device.value).type == "cuda" else 1
        kwargs = dict(ratio=ratio, scale=scale, bidx=bands, ms_block=ms_block, window=window, creation_options=creation,
                      nodata=nodata, cog=cog, batch=batch_windows, inputs=inputs)
        if many:
            if pan is not None:
                raise typer.BadParameter("--pan names the pan of one scene; with many scenes each is found by its layout")
            shared_ckpt = None
            if adapt and adapt_shared:
                from ..learn.adapt import checkpoint_path

                shared_ckpt = checkpoint_path(adapt_save if adapt_save is not None else output)
                if not shared_ckpt.parent.is_dir():  # made only once the batch starts: not resumable then
                    shared_ckpt = None
                make_fuser = _shared_adapter(scene, settings, opts, device.value, adapt_save, overwrite, quiet,
                                             ratio, scale, bands, ms_block, shared_ckpt)
            ok = _infer_many(scene, output, make_fuser, preview, overwrite, quiet, as_json, kwargs,
                             shard_kn if shard is not None else None)
            if shared_ckpt is not None and ok:
                shared_ckpt.unlink(missing_ok=True)  # every scene is fused: the shared learning is done
            if not ok:
                raise typer.Exit(1)
            return
        if shard is not None:
            raise typer.BadParameter("--shard splits many scenes (a folder or a list); this is one scene")
        if adapt_shared:
            raise typer.BadParameter("--adapt-shared is for many scenes (a folder or a list)")
        files = resolve_scene(scene, pan)
        found = [] if pan is not None else [
            f"using the pan {files.pan} (found by the SpaceNet conventions; --pan chooses another)"]
        _warn(found, quiet)
        if adapt_save is not None:  # before any training: refused at once (the final check knows the run)
            from ..learn.adapt import check_save
            check_save(adapt_save, overwrite, (files.ms, files.pan, files.ref, output, preview, *inputs))
        with _progress(quiet, "model" if use_model else method.value) as cb:
            progress_to["cb"] = cb
            report = fuse_files(files, output, make_fuser, overwrite=overwrite, preview=preview, progress=cb, **kwargs)
        _warn(report.notes, quiet)
        report.notes[:0] = found
        c, h, w = report.shape
        if not quiet:
            if report.adapted:
                err.print(_adapted_line(report.adapted) + (f"; weights {escape(str(adapt_save))}" if adapt_save else ""))
            err.print(f"wrote {escape(str(output))}: {c}x{h}x{w} {report.dtype}{' COG' if cog else ''}, "
                      f"method {report.method}, {report.windows} window(s), {report.seconds:.1f} s"
                      + (f"; preview {escape(str(preview))}" if preview else ""))
        if as_json:
            out.print_json(json.dumps(_report_json(report)))


def _shared_adapter(source: Path, settings, opts, device: str, save: Path | None, overwrite: bool, quiet: bool,
                    ratio, scale, bands, ms_block, checkpoint: Path | None = None):
    """``--adapt-shared``: pair every scene of the batch that can be paired, learn once on them."""
    from ..pipelines.infer import list_scenes
    from ..methods.fusers import shared_adapt_fuser
    from ..io.rasters import pair_scene

    pairs, skipped = [], []
    for x in list_scenes(source):
        if x.files is None or x.problem:
            continue
        try:
            pairs.append(pair_scene(x.files.ms, x.files.pan, ratio, scale, bidx=bands, ms_block=ms_block))
        except PansharpError as e:
            skipped.append(f"{x.key}: not learnt from ({e})")
    if not pairs:
        raise PansharpError(f"{source}: no scene to learn from")
    _warn(skipped, quiet)
    with _progress(quiet, "shared model") as cb:
        make = shared_adapt_fuser(pairs, settings, opts, device, save, overwrite,
                                  (lambda s, n, loss: cb("adapting", s, n)) if cb else None, checkpoint)
    if not quiet:
        err.print(f"adapted once on {len(pairs)} scenes" + (f"; weights {escape(str(save))}" if save else ""))
    return make


def _adapted_line(a: dict) -> str:
    return (f"adapted on the scene: {a['steps']} steps on {a['tiles']} tiles of {a['tile']} px in {a['seconds']:.1f} s, "
            f"loss {a['first_loss']:.4g} -> {a['last_loss']:.4g}, seed {a['seed']}, from {escape(a['init'])}")


def _report_json(report) -> dict:
    return {"output": str(report.output), "method": report.method, "shape": list(report.shape),
            "dtype": report.dtype, "windows": report.windows, "invalid_pixels": report.invalid_pixels,
            "nodata": "nan" if report.nodata is not None and report.nodata != report.nodata else report.nodata,
            "seconds": round(report.seconds, 3), "notes": report.notes,
            **({"adapted": report.adapted} if report.adapted else {})}


def _infer_many(source: Path, outdir: Path, make_fuser, preview: Path | None, overwrite: bool, quiet: bool,
                as_json: bool, kwargs: dict, shard: tuple[int, int] | None = None) -> bool:
    """Fuse a batch and report it; True when no scene failed."""
    from ..pipelines.infer import fuse_many, list_scenes, select_shard

    listed = list_scenes(source)
    if shard is not None:
        k, n = shard
        total, listed = len(listed), select_shard(listed, k, n)
        if not quiet:
            err.print(f"shard {k}/{n}: {len(listed)} of {total} scenes")
        if not listed:
            return True
    with _progress(quiet, "scenes") as cb:
        outcomes = fuse_many(listed, outdir, make_fuser, preview_dir=preview, overwrite=overwrite, source=source,
                             on_scene=(lambda o, k, n: cb(o.key, k, n)) if cb else None, **kwargs)
    failed = [o for o in outcomes if o.status not in ("ok", "skipped (exists)")]
    if not quiet:
        table = Table(title=f"infer → {escape(str(outdir))}", title_justify="left")
        for col in ("scene", "status", "output"):
            table.add_column(col)
        for o in outcomes:
            status = "[green]ok[/]" if o.status == "ok" else escape(o.status) if o.status.startswith("skipped") \
                else f"[red]{escape(o.status)}[/]"
            table.add_row(escape(o.key), status, escape(o.output.name) if o.output else "-")
        err.print(table)
        done = sum(o.status == "ok" for o in outcomes)
        err.print(f"{done} fused, {len(outcomes) - done - len(failed)} skipped, {len(failed)} failed")
    for o in failed:
        err.print(f"[bold red]error:[/] {escape(o.key)}: {escape(' '.join(o.status.split()))}")
    if as_json:
        for o in outcomes:
            sys.stdout.write(json.dumps({"scene": o.key, "status": o.status,
                                         "output": str(o.output) if o.output else None,
                                         **({"report": _report_json(o.report)} if o.report else {})}) + "\n")
    return not failed
