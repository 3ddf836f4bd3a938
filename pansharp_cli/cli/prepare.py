"""``pansharp prepare``: make training/evaluation tiles."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from .common import (Align, AlignOpt, ThreadsOpt, MsPhase, MsBlock, Overwrite, Padding, PaddingOpt, PanOpt, PrepMode, Quiet, SEED_MAX,
                     Scale, SensorOpt, Sigma, _errors, _finite, _progress, _warn,
                     command, err)


@command
def prepare(
    src: Annotated[Path, typer.Argument(metavar="SRC", help="SpaceNet-style folder (or, with --mode full/reduced, an MS GeoTIFF).")],
    out_dir: Annotated[Path, typer.Argument(metavar="OUT", help="Output folder (created).")],
    mode: Annotated[PrepMode, typer.Option("--mode", help="simulate: the paper's protocol; full: real pairs, no reference; reduced: Wald's protocol on real pairs (the MS is the reference).")] = PrepMode.simulate,
    pan: PanOpt = None,
    size: Annotated[int, typer.Option("--size", min=0, help="Simulate: resize tiles to SIZE pan pixels (0 keeps native).")] = 1024,
    ratio: Annotated[int | None, typer.Option("--ratio", min=1, help="Resolution ratio (simulate: default 4; full/reduced: default from the geotransforms).")] = None,
    sigma: Sigma = None,
    sensor: SensorOpt = None,
    padding: PaddingOpt = Padding.reflect,
    gain: Annotated[float, typer.Option("--gain", min=0.0, callback=_finite, help="Poisson gain γ (0: noiseless; the paper's noisy runs: 0.02).")] = 0.0,
    seed: Annotated[int, typer.Option("--seed", min=0, max=SEED_MAX, help="Seed of the noise and of the split.")] = 0,
    split: Annotated[Path | None, typer.Option("--split", help='JSON {"train": [...], "test": [...]} of keys.')] = None,
    test_fraction: Annotated[float, typer.Option("--test-fraction", min=0.0, max=0.99, help="Test share without --split.")] = 0.1,
    ms_block: MsBlock = 1,
    align: AlignOpt = Align.geo,
    ms_phase: MsPhase = "auto",
    lr_phase: Annotated[str | None, typer.Option("--lr-phase", metavar="center|corner|toolbox|DY,DX", help="Simulate/reduced: the grid the LR tiles are decimated on, where LR pixel (0, 0) is centred on the pan: center (pan pixel 0, the default), corner ((r-1)/2, pixel-is-area), toolbox (r/2: the toolboxes' Wald protocol; the default of --protocol toolbox) or DY,DX in pan pixels; recorded in the manifest and the tiles' geotransforms.")] = None,
    protocol: Annotated[str, typer.Option("--protocol", metavar="tool|toolbox", help="Reduced: how the pair is degraded. tool (default): each band's and the pan's Gaussian MTF; toolbox: the toolboxes' Wald protocol (Vivone et al. 2021): each band's MTF-matched Gaussian at 41 taps, the MS sampled at pixel r/2 of each block, the pan reduced by an anti-aliased bicubic (MATLAB imresize), no pan MTF.")] = "tool",
    tile_size: Annotated[int, typer.Option("--tile-size", min=1, help="Full/reduced mode: tile side in output pan pixels (MS pixels in reduced mode).")] = 256,
    scale: Scale = None,
    overwrite: Overwrite = False,
    threads: ThreadsOpt = None,
    quiet: Quiet = False,
) -> None:
    """Make training/evaluation tiles: simulate LR-MS from pan-sharpened products, or cut real pairs."""
    from ..api import PrepareRequest, prepare as run
    from ..pipelines.prepare import PrepareOptions

    with _errors():
        opts = PrepareOptions.from_choices(mode=mode.value, ratio=ratio, sigma=sigma, sensor=sensor.value if sensor else None,
                                           padding=padding.value, size=size, gain=gain, ms_block=ms_block, align=align.value, ms_phase=ms_phase, lr_phase=lr_phase, protocol=protocol, seed=seed,
                                           test_fraction=test_fraction, split_file=split, tile_size=tile_size,
                                           scale=scale)
        with _progress(quiet, "tiles") as cb:
            report = run(PrepareRequest(src, out_dir, opts, pan=pan, overwrite=overwrite, threads=threads), progress=cb)
        _warn(report.warnings, quiet)
        if not quiet:
            _prepare_summary(report)
        for row in report.errors:
            err.print(f"[bold red]error:[/] {escape(row.status)}")
        if report.errors:
            raise typer.Exit(1)


def _prepare_summary(report) -> None:
    ok = [r for r in report.rows if r.status == "ok"]
    table = Table(title=f"prepare → {escape(str(report.output))}", title_justify="left")
    for col in ("split", "tiles", "size (pan px)"):
        table.add_column(col)
    for name in sorted({r.split for r in ok}):
        rows = [r for r in ok if r.split == name]
        sizes = sorted({f"{r.shape[0]}x{r.shape[1]}" for r in rows})
        table.add_row(name, str(len(rows)), ", ".join(sizes))
    if report.errors:
        table.add_row("[red]failed[/]", str(len(report.errors)), "")
    err.print(table)
    err.print(f"{len(ok)} tiles and manifest.json written in {report.seconds:.1f} s")
