"""``pansharp infer``: fuse one scene or many, with a classical method, a model or ``--adapt``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from ..errors import UsageError
from .common import (Align, AlignOpt, Base, MsPhase, Bidx, CreationOpt, Device, DeviceOpt, ThreadsOpt, HcsMode, JsonOpt, Method, MsAsset, MsBlock,
                     Overwrite, Padding, PaddingOpt, PanAsset, PanOpt, Precision, Quiet, Ratio, SEED_MAX,
                     Scale, SensorOpt, Sharpness, Sigma, Srf, SrfWeights, _bidx, _errors, _finite,
                     _positive, _progress, _srf_weights, _warn, command, err, out)


@command
def infer(
    scene: Annotated[Path, typer.Argument(metavar="SCENE", help="MS GeoTIFF, tile folder or STAC Item (.json, its pan and MS assets); or a folder of scenes / a .txt list of them (then -o is a folder).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output GeoTIFF (a folder for many scenes).", show_default=False)],
    pan: PanOpt = None,
    bidx: Bidx = None,
    ms_block: MsBlock = 1,
    align: AlignOpt = Align.geo,
    ms_phase: MsPhase = "auto",
    method: Annotated[Method | None, typer.Option("--method", help="Fusion method (default, no --method: on a real pair a short adaptation that learns a correction of mtf-glp-hpm on the scene, --adapt --adapt-base mtf-glp-hpm --adapt-steps 300, about a minute on 2 CPU cores; --fast for mtf-glp-hpm alone; on prepare --mode simulate tiles the shipped model; docs/guide/infer.md: The default. model: a trained network, --model or the shipped one).")] = None,
    fast: Annotated[bool, typer.Option("--fast", help="No learning: on a real pair the default's starting point alone, mtf-glp-hpm (seconds instead of a minute); on simulated tiles the default is the shipped model already.")] = False,
    model: Annotated[Path | None, typer.Option("--model", help="Trained model: a run folder or a .safetensors file (default: the shipped one).")] = None,
    device: DeviceOpt = Device.auto,
    threads: ThreadsOpt = None,
    ratio: Ratio = None,
    sigma: Sigma = None,
    sensor: SensorOpt = None,
    padding: PaddingOpt = Padding.reflect,
    srf: Annotated[Srf | None, typer.Option("--srf", help="SRF of the pan: Brovey's band weights (default average), or what --adapt trains with (default regress).")] = None,
    srf_weights: SrfWeights = None,
    adapt: Annotated[bool, typer.Option("--adapt", help="Learn on the scene itself first (GDD + pan-tilt EI, no ground truth), then fuse it.", rich_help_panel="Adapting to the scene")] = False,
    adapt_steps: Annotated[int | None, typer.Option("--adapt-steps", min=1, help="Training steps of --adapt (default 1000: 150-200 s of learning on 2 AMD EPYC cores, more on slower CPUs; docs/measurements/adapt-speed.md), or of the default on a real pair (default 300).", rich_help_panel="Adapting to the scene")] = None,
    adapt_minutes: Annotated[float | None, typer.Option("--adapt-minutes", callback=_positive, help="Train for this wall time instead of a number of steps (not repeatable).", rich_help_panel="Adapting to the scene")] = None,
    adapt_save: Annotated[Path | None, typer.Option("--adapt-save", help="Also save the adapted weights (.safetensors), to fuse other scenes with --model.", rich_help_panel="Adapting to the scene")] = None,
    adapt_tile: Annotated[int | None, typer.Option("--adapt-tile", min=16, help="Side of the tiles --adapt learns on, pan pixels (default 128; a window may hold up to 5 % nodata, masked in the losses).", rich_help_panel="Adapting to the scene")] = None,
    adapt_balance: Annotated[float | None, typer.Option("--adapt-balance", min=0.0, callback=_finite, help="Weight of the band-balance prior of --adapt (default 0, off: the paper's GDD + EI only; losses.BALANCE_WEIGHT; 0.02, the default until 2026-12-17: see docs/guide/infer.md).", rich_help_panel="Adapting to the scene")] = None,
    adapt_shared: Annotated[bool, typer.Option("--adapt-shared", help="Many scenes: learn once on tiles of all of them, instead of once per scene.", rich_help_panel="Adapting to the scene")] = False,
    adapt_base: Annotated[Base | None, typer.Option("--adapt-base", help="What --adapt's network adds its detail to: interp (the bicubic MS, PanNet's; the default of --adapt) or mtf-glp-hpm (that method's fusion of the scene: the learning starts from it and corrects it; the default without --method on a real pair; docs/guide/infer.md).", rich_help_panel="Adapting to the scene")] = None,
    sharpness: Annotated[Sharpness | None, typer.Option("--sharpness", help="What a network's product keeps of the pan's detail: nominal (the default when it learns on the scene) the MS sensor's nominal MTF: where the MTF measured on the pair is wider than the sensor's nominal one (the toolboxes' 0.3 for an unknown sensor), the pan is sharper than the MS sensor would be at its resolution and each band is blurred by the difference (Wald's synthesis property; a note says when); pan (the default of --model and the shipped model) all the pan's detail, as the network makes it. docs/guide/infer.md: Sharpness.", rich_help_panel="Adapting to the scene")] = None,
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
    precision: Annotated[Precision, typer.Option("--precision", help="The network's arithmetic: fp32 (IEEE on every device), tf32 (GPUs: TensorFloat-32 convolutions), or bf16 autocast (with --adapt the network learns in bfloat16 too, its losses in float32): it pays only on GPUs and on CPUs with AMX or AVX512-BF16 (about 2.6x faster there; about 6.5x slower on an AVX2-only CPU, learning far more, where infer says so); auto: bf16 where the hardware does bfloat16 (CPUs with AMX-BF16 or AVX512-BF16, GPUs that support it), else fp32, said in a note; their effect on quality: benchmarks/README.md.")] = Precision.fp32,
    shard: Annotated[str | None, typer.Option("--shard", metavar="K/N|auto", help="Many scenes: fuse only shard K of N (K from 1 to N; each scene's shard depends on its name alone), to split a delivery over jobs. auto: K and N from the job array (Slurm's SLURM_ARRAY_TASK_*, or JOB_COMPLETION_INDEX / AWS_BATCH_JOB_ARRAY_INDEX with PANSHARP_SHARD_COUNT).")] = None,
    stac: Annotated[bool, typer.Option("--stac", help="Also write a STAC Item beside each output (OUT.json: proj, eo, raster and processing extensions, lineage, derived_from links).", rich_help_panel="STAC")] = False,
    ms_asset: MsAsset = None,
    pan_asset: PanAsset = None,
    overwrite: Overwrite = False,
    quiet: Quiet = False,
    as_json: JsonOpt = False,
) -> None:
    """Pansharpen scenes into GeoTIFFs on the pan grid (window by window, bounded memory)."""
    from ..api import fuse
    from ..pipelines.infer.request import InferRequest, look_ahead

    with _errors():  # a contradiction between options: a usage error naming them
        try:
            req = InferRequest(
                scene=scene, output=output, pan=pan, bidx=_bidx(bidx), ms_block=ms_block, align=align.value, ms_phase=ms_phase,
                method=method.value if method else None, model=model, device=device.value, threads=threads, ratio=ratio, sigma=sigma,
                sensor=sensor.value if sensor else None, padding=padding.value, srf=srf.value if srf else None,
                srf_weights=_srf_weights(srf_weights), adapt=adapt, adapt_steps=adapt_steps, adapt_minutes=adapt_minutes,
                adapt_save=adapt_save, adapt_tile=adapt_tile, adapt_balance=adapt_balance, adapt_shared=adapt_shared,
                adapt_base=adapt_base.value if adapt_base else None, fast=fast, sharpness=sharpness.value if sharpness else None, seed=seed, gain=gain, hcs_mode=hcs_mode.value, hcs_smooth=hcs_smooth, window=window,
                batch_windows=batch_windows, creation_options=tuple(co) if co else None, nodata=nodata, scale=scale,
                cog=cog, preview=preview, precision=precision.value, shard=shard, stac=stac, ms_asset=ms_asset,
                pan_asset=pan_asset, overwrite=overwrite)
        except UsageError as e:
            raise typer.BadParameter(str(e)) from None
    with _errors():
        look_ahead(req)  # the scene's checks in a forked process while the run imports torch (physics/ahead.py)
        result = fuse(req, _Shown(quiet))
    if result.outcomes is not None:
        _show_many(req, result, quiet, as_json)
        if not result.ok:
            raise typer.Exit(1)
        return
    report = result.report
    c, h, w = report.shape
    if not quiet:
        if report.adapted:
            err.print(_adapted_line(report.adapted) + (f"; weights {escape(str(adapt_save))}" if adapt_save else ""))
        err.print(f"wrote {escape(str(output))}: {c}x{h}x{w} {report.dtype}{' COG' if cog else ''}, "
                  f"method {report.method}, {report.windows} window(s), {report.seconds:.1f} s"
                  + (f"; preview {escape(str(preview))}" if preview else "")
                  + (f"; STAC Item {escape(str(report.item))}" if report.item else ""))
    if as_json:
        out.print_json(json.dumps(_report_json(report)))


class _Shown:
    """What a run says (a :class:`pipelines.infer.Reporter`), on stderr: notes, lines, progress
    bars; nothing when quiet. (Not a subclass: the CLI imports no torch before a command runs.)"""

    def __init__(self, quiet: bool):
        self.quiet = quiet

    def notes(self, notes: list[str]) -> None:
        _warn(notes, self.quiet)

    def info(self, line: str) -> None:
        if not self.quiet:
            err.print(escape(line))

    def progress(self, what: str):
        return _progress(self.quiet, what)


def _adapted_line(a: dict) -> str:
    return (f"adapted on the scene: {a['steps']} steps on {a['tiles']} tiles of {a['tile']} px in {a['seconds']:.1f} s, "
            f"loss {a['first_loss']:.4g} -> {a['last_loss']:.4g}, seed {a['seed']}, from {escape(a['init'])}"
            + (f", resumed from step {a['resumed_from']} of a stopped run" if a.get("resumed_from") else ""))


def _report_json(report) -> dict:
    return {"output": str(report.output), "method": report.method, "shape": list(report.shape),
            "dtype": report.dtype, "windows": report.windows, "invalid_pixels": report.invalid_pixels,
            "nodata": "nan" if report.nodata is not None and report.nodata != report.nodata else report.nodata,
            "seconds": round(report.seconds, 3), "notes": report.notes,
            **({"item": str(report.item)} if report.item else {}),
            **({"adapted": report.adapted} if report.adapted else {})}


def _show_many(req, result, quiet: bool, as_json: bool) -> None:
    """A batch's table and summary on stderr, its JSON lines on stdout."""
    outcomes, failed = result.outcomes, result.failed
    if not outcomes and req.shard_kn is not None:
        return  # this shard has no scene (said by the run)
    if not quiet:
        table = Table(title=f"infer → {escape(str(req.output))}", title_justify="left")
        for col in ("scene", "status", "output", "s"):
            table.add_column(col)
        for o in outcomes:
            status = {"ok": "[green]ok[/]", "skipped": "skipped"}.get(o.status, f"[red]{escape(o.status)}[/]")
            if o.status != "failed" and o.reason:
                status += f" ({escape(o.reason)})"
            table.add_row(escape(o.key), status, escape(o.output.name) if o.output else "-", f"{o.seconds:.1f}")
        err.print(table)
        done = sum(o.status == "ok" for o in outcomes)
        err.print(f"{done} fused, {len(outcomes) - done - len(failed)} skipped, {len(failed)} failed")
    for o in failed:
        err.print(f"[bold red]error:[/] {escape(o.key)}: {escape(' '.join((o.reason or '').split()))}")
    if as_json:
        for o in outcomes:
            sys.stdout.write(json.dumps({"scene": o.key, "status": o.status,
                                         "output": str(o.output) if o.output else None,
                                         "seconds": round(o.seconds, 3),
                                         **({"reason": o.reason} if o.reason else {}),
                                         **({"report": _report_json(o.report)} if o.report else {})}) + "\n")
