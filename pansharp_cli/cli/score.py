"""``pansharp score``: every metric of the assessment set, as a table, JSON or CSV."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from ..errors import UsageError
from .common import (Align, Format, ThreadsOpt, Padding, Quiet, Scale, SensorOpt, Sigma, _bidx, _errors,
                     _progress, _warn, command, err, out)


# The table's columns: the headline of each family (every metric is in --format json/csv).
TABLE_COLUMNS = (("hqnr", "HQNR"), ("d_lambda_k", "D_λ(K)"), ("d_s", "D_s"), ("rqnr", "RQNR"),
                 ("d_s_r", "D_S^R"), ("r_q2n", "R-Q2n"), ("r_sam", "R-SAM°"), ("r_ergas", "R-ERGAS"),
                 ("d_rho", "D_ρ"), ("qnr", "QNR"), ("qnr_paper", "QNR(paper)"),
                 ("psnr", "PSNR"), ("ergas", "ERGAS"), ("sam", "SAM°"), ("q2n", "Q2n"), ("scc", "SCC"))


def _gains(mtf: dict) -> str:
    """``0.300/0.150``, or ``0.22–0.34/0.150`` for per-band gains: the Nyquist gains the
    no-reference indices were computed with."""
    g = mtf.get("ms_gains") or []
    ms = "?" if not g else f"{g[0]:.3f}" if max(g) - min(g) < 5e-4 else f"{min(g):.2f}–{max(g):.2f}"
    return f"{ms}/{mtf['pan_gain']:.3f}" if mtf.get("pan_gain") is not None else ms


def _score_table(records: list[dict]) -> None:
    cols = [(k, label) for k, label in TABLE_COLUMNS if k == "hqnr" or any(r.get(k) is not None for r in records)]
    q2n_name = next((r["config"]["q2n_name"] for r in records if r.get("q2n") is not None), "Q2n")
    table = Table(title="pansharp score (HQNR = (1-D_λ(K))(1-D_s); QNR: classic UIQI, α=β=1; QNR(paper): "
                        "SSIM, β=1.5; SAM in degrees; every convention: --format json)", title_justify="left")
    table.add_column("file")
    for k, label in cols:
        table.add_column(q2n_name if k == "q2n" else label, justify="right")
    table.add_column("MTF gains MS/pan", justify="right")
    for r in records:
        table.add_row(escape(r["path"]), *("n/a" if r.get(k) is None else f"{r[k]:.4f}" for k, _ in cols),
                      _gains(r["config"]["mtf"]))
    wide = max(len(r["path"]) for r in records) + 11 * len(cols) + 18
    Console(highlight=False, width=max(out.width, wide)).print(table)


@command
def score(
    fused: Annotated[list[str], typer.Argument(metavar="FUSED", help="Fused GeoTIFFs ('-' reads paths from stdin).")],
    ms: Annotated[Path | None, typer.Option("--ms", help="The MS the fused file was made from.")] = None,
    pan: Annotated[Path | None, typer.Option("--pan", help="The pan the fused file was made from.")] = None,
    ref: Annotated[Path | None, typer.Option("--ref", help="Reference HRMS (enables PSNR, SSIM, ERGAS, SAM, Q, Q2n, SCC).")] = None,
    tiles: Annotated[Path | None, typer.Option("--tiles", help="A prepare folder: inputs and reference by key.")] = None,
    fmt: Annotated[Format, typer.Option("--format", help="Output format on stdout.")] = Format.table,
    sigma: Sigma = None,
    sensor: SensorOpt = None,
    padding: Annotated[Padding | None, typer.Option("--padding", help="Border handling of the MTF blur (default: as recorded in the fused file's tags, else reflect).")] = None,
    scale: Scale = None,
    bidx: Annotated[str | None, typer.Option("-b", "--bidx", help="The MS bands the fused file was made from, 1-based (default: from its tags, else all).")] = None,
    ms_block: Annotated[int | None, typer.Option("--ms-block", min=1, help="As in infer (default: from the fused file's tags, else 1).")] = None,
    align: Annotated[Align | None, typer.Option("--align", help="As in infer (default: from the fused file's tags, else geo).")] = None,
    ms_phase: Annotated[str | None, typer.Option("--ms-phase", metavar="auto|center|corner|toolbox|DY,DX", help="As in infer (default: from the fused file's tags, else auto).")] = None,
    jobs: Annotated[int, typer.Option("-j", "--jobs", min=1, help="Score N files in parallel (output stays in input order), each process with an equal share of the CPU threads.")] = 1,
    threads: ThreadsOpt = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="Also draw every metric per file into this PNG.")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing --plot file.")] = False,
    quiet: Quiet = False,
) -> None:
    """Score fused images: HQNR, Khan's D_λ, D_S^R, RQNR, reprojection metrics, D_ρ, the classic and the
    paper's QNR (no reference) and, with a reference, PSNR/SSIM/ERGAS/SAM/Q/Q2n/SCC, tile by tile."""
    from ..api import ScoreRequest, score as score_files
    from ..pipelines.score import METRIC_ORDER, check_plot, plot_scores

    paths = []
    for p in fused:
        # '-': one path per line; blank lines and '# comments' are skipped (as in infer's lists)
        paths += [ln.strip() for ln in sys.stdin if ln.strip() and not ln.strip().startswith("#")] if p == "-" else [p]
    if not paths:
        raise typer.BadParameter("no fused files given")
    with _errors():  # a contradiction between options: a usage error naming them
        try:
            req = ScoreRequest(tuple(paths), ms=ms, pan=pan, ref=ref, tiles=tiles, scale=scale, ms_block=ms_block,
                               bidx=_bidx(bidx), align=align.value if align else None, ms_phase=ms_phase, sigma=sigma,
                               sensor=sensor.value if sensor else None, padding=padding.value if padding else None,
                               jobs=jobs, threads=threads)
            kwargs = req.options()
        except UsageError as e:
            raise typer.BadParameter(str(e)) from None
    if plot is not None:
        with _errors():
            check_plot(plot, paths, kwargs, overwrite)
    records, failed = [], []
    writer = csv.writer(sys.stdout) if fmt == Format.csv else None
    if writer:
        writer.writerow(["path", *METRIC_ORDER])
    with _progress(quiet or jobs > 1 or len(paths) > 1, "scoring") as cb:
        progress = (lambda done, total: cb("scoring", done, total)) if cb else None
        for outcome in score_files(req, progress):
            result = outcome.error if outcome.error is not None else outcome.record
            try:
                with _errors():
                    if isinstance(result, BaseException):
                        raise result
            except typer.Exit as e:
                if e.exit_code not in (1, 2):
                    raise  # interrupted
                failed.append(e.exit_code)
                continue
            rec = result
            records.append(rec)
            if not quiet:  # what makes a number null or partial, in every format
                _warn([f"{rec['path']}: {n}" for n in rec.get("notes", ())], quiet)
            if fmt == Format.json:
                sys.stdout.write(json.dumps(rec) + "\n")
                sys.stdout.flush()
            elif writer:
                writer.writerow([rec["path"], *("" if rec.get(k) is None else f"{rec[k]:.6g}" for k in METRIC_ORDER)])
                sys.stdout.flush()
    if fmt == Format.table and records:
        _score_table(records)
    if plot is not None and records:
        with _errors():
            plot_scores(records, plot, overwrite)
        if not quiet:
            err.print(f"plot: {escape(str(plot))}")
    if failed:
        raise typer.Exit(max(failed))  # 2 when an option did not fit some file
