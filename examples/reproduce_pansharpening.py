"""Reproduce the paper's Table 4 (noiseless and noisy) and its supplementary ablations.

    .venv/bin/python examples/reproduce_pansharpening.py [--budget small|paper] [--ablations]
        [--seeds 0,1,2] [--work runs/reproduce] [--out docs/results]

Every step is a `pansharp` command, run in this process through the CLI's own entry point and
printed as a shell line: `prepare` the SpaceNet-4 tiles with the authors' split (noiseless, and
with Poisson gain γ = 0.02), `train` every learned method with the same backbone (PanNet 32×4),
settings and seeds, `infer` the test tiles, `score` them against the pan-sharpened product.
Writes OUT/pansharpening.md (the tables, beside the paper's numbers, and which of the paper's
claims held) and OUT/pansharpening.png (every method on one test tile, with the pan and the
reference).

Resumable: a finished training run is never retrained (its weights are there), an unfinished
one resumes from its checkpoint (`train --resume`), finished fused files are skipped by
`infer`; scores are recomputed (seconds).

Budgets: `small` (2 CPU cores: 75 minutes with --ablations on 2026-12-15, 64 of them training):
128-pixel tiles (LR-MS 32 px), 60 epochs (600 steps) on the 10 train tiles, seeds 0, 1, 2 for
every learned row (the ablations: seed 0).
`paper`: the paper's 1024-pixel tiles and batch 1, 500 epochs (the paper does not publish
its pansharpening epochs: our choice), for a GPU. `--steps`, `--size`, `--source`, `--split`
override (the test runs one step on two synthetic tiles).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import platform
import shlex
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT.parent / "shared" / "data" / "spacenet4-subset"
BUDGETS = {"small": {"size": 128, "epochs": 60}, "paper": {"size": 1024, "epochs": 500}}
GAIN = 0.02  # the paper's noisy setting
KEYS = ("qnr", "qnr_paper", "hqnr", "psnr", "ergas", "sam", "q2n")


@dataclass(frozen=True)
class Method:
    """A row: a classical method (``method``), or a learned one (``loss`` + ``group`` + ``noise``)."""

    label: str
    method: str | None = None
    loss: str | None = None
    group: str = "none"
    noise: str = "none"  # none: trained without SURE even on noisy tiles; auto: SURE when noisy
    srf: str = "average"
    range_fraction: float = 0.1

    @property
    def learned(self) -> bool:
        return self.loss is not None

    @property
    def slug(self) -> str:
        if not self.learned:
            return self.method
        s = f"{self.loss}-{self.group}-{self.noise}"
        if self.srf != "average":
            s += f"-srf_{self.srf}"
        if self.range_fraction != 0.1:
            s += f"-range{int(round(self.range_fraction * 100))}"
        return s


CLASSICAL = [Method("linear (bicubic) upsampling", "interp"), Method("Brovey", "brovey"),
             Method("Gram-Schmidt adaptive", "gs"), Method("HCS", "hcs")]
COMPETITORS = [Method("oracle supervised", loss="supervised"), Method("Wald self-supervised", loss="wald"),
               Method("GDD", loss="gdd"), Method("SSQ", loss="ssq"), Method("Z-PNN", loss="zpnn"),
               Method("PanGan", loss="pangan")]
EI = [Method(f"{g} EI", loss="gdd", group=g, noise="auto") for g in ("shift", "affine", "pan-tilt", "perspective")]
MC_ROWS = ("GDD", "SSQ", "Z-PNN", "PanGan")  # the pure measurement-consistency losses of the claims
TABLES = {
    "noiseless": CLASSICAL + COMPETITORS + EI,
    "noisy": CLASSICAL + COMPETITORS + [Method("MC with SURE", loss="mc", noise="auto")] + EI,
}
STRUCTURAL = [("none", "spectral"), ("MSE", "mc"), ("Z-PNN", "zpnn"), ("SSQ", "ssq"), ("GDD", "gdd")]
ABLATIONS = {
    # without EI noise "none", with EI "auto": the slugs of Table 4's rows, so seed 0 is not retrained
    "structural loss (noiseless)": [Method(f"{name}{' + pan-tilt EI' if g != 'none' else ''}", loss=loss, group=g,
                                           noise="auto" if g != "none" else "none")
                                    for name, loss in STRUCTURAL for g in ("none", "pan-tilt")],
    "SRF R_pan (GDD + pan-tilt EI, noiseless)": [Method(f"{s}", loss="gdd", group="pan-tilt", noise="auto", srf=s)
                                                 for s in ("average", "regress", "joint")],
    "transform range (GDD + pan-tilt EI, noiseless)": [Method(f"{int(a * 100)} %", loss="gdd", group="pan-tilt",
                                                              noise="auto", range_fraction=a) for a in (0.1, 1.0)],
}

# SPEC.md §8 (the paper's Table 4): QNR (its SSIM-based convention), PSNR, ERGAS, SAM in radians.
PAPER = {
    # (The paper's "HCS (commercial)" row is the reference product itself, not our HCS: left out.)
    "noiseless": {"linear (bicubic) upsampling": (0.142, 7.01, 24.83, 1.017),
                  "oracle supervised": (0.857, 25.61, 3.71, 0.080), "Wald self-supervised": (0.796, 20.03, 6.95, 0.146),
                  "GDD": (0.723, 22.48, 4.86, 0.121), "SSQ": (0.627, 21.28, 5.46, 0.141),
                  "Z-PNN": (0.798, 22.79, 4.89, 0.117), "PanGan": (0.836, 20.56, 6.63, 0.325),
                  "shift EI": (0.866, 25.02, 3.71, 0.086), "affine EI": (0.880, 25.29, 3.71, 0.084),
                  "pan-tilt EI": (0.872, 25.40, 3.57, 0.082), "perspective EI": (0.892, 25.16, 3.82, 0.085)},
    "noisy": {"Brovey": (None, 19.21, None, None), "linear (bicubic) upsampling": (None, 7.01, None, None),
              "oracle supervised": (None, 25.22, None, None), "Wald self-supervised": (None, 20.97, None, None),
              "PanGan": (None, 17.06, None, None), "MC with SURE": (None, 20.52, None, None),
              "shift EI": (None, 22.58, None, None), "affine EI": (None, 21.95, None, None),
              "perspective EI": (None, 21.92, None, None), "pan-tilt EI": (None, 23.17, 5.02, 0.140),
              "GDD": (None, "< 0", None, None), "SSQ": (None, "< 0", None, None), "Z-PNN": (None, "< 0", None, None)},
}


def pansharp(*args: object, capture: bool = False) -> str:
    """Run one `pansharp` command in this process (the CLI's entry point, unchanged); print it."""
    from pansharp_cli.cli import app

    argv = [str(a) for a in args]
    print("$ " + shlex.join(["pansharp", *argv]), flush=True)
    out = io.StringIO()
    with contextlib.redirect_stdout(out) if capture else contextlib.nullcontext():
        try:
            code = app(argv, standalone_mode=False)
        except SystemExit as e:  # typer.Exit inside click's non-standalone mode
            code = e.code
    if code not in (None, 0):
        raise SystemExit(f"pansharp {argv[0]} failed (exit {code}); rerun the script to resume")
    return out.getvalue()


class Work:
    """The work folder: tiles per setting, runs, fused files and scores."""

    def __init__(self, args: argparse.Namespace):
        self.root, self.args = args.work, args

    def tiles(self, setting: str) -> Path:
        return self.root / f"tiles{self.args.size}-{setting}"

    def prepare(self, setting: str) -> Path:
        tiles = self.tiles(setting)
        if not (tiles / "manifest.json").is_file():
            extra = ["--split", self.args.split] if self.args.split else ["--test-fraction", "0.5"]
            pansharp("prepare", self.args.source, tiles, "--size", self.args.size, "--gain",
                     GAIN if setting == "noisy" else 0, "--seed", 0, *extra, "--overwrite", "-q")
        return tiles

    def test_keys(self, setting: str) -> list[str]:
        return json.loads((self.tiles(setting) / "manifest.json").read_text())["split"]["test"]

    def train(self, setting: str, m: Method, seed: int) -> tuple[Path, float | None]:
        """The run folder of ``m`` at ``seed`` (trained, resumed, or found finished), and its
        training wall time in seconds when known."""
        run = self.root / "runs" / setting / f"{m.slug}-s{seed}"
        timing = run.with_name(run.name + ".time.json")
        if not (run / "model.safetensors").is_file():
            t0 = time.perf_counter()
            length = ["--steps", self.args.steps] if self.args.steps else ["--epochs", self.args.epochs]
            if (run / "checkpoint.safetensors").is_file():
                pansharp("train", "--resume", "--out", run, "-q")
            else:
                pansharp("train", "--tiles", self.tiles(setting), "--loss", m.loss, "--group", m.group,
                         "--noise", m.noise, "--srf", m.srf, "--range-fraction", m.range_fraction, *length,
                         "--seed", seed, "--device", self.args.device, "--out", run, "--overwrite",
                         "--eval-every", 10**6, "--checkpoint-every", 100, "-q")
            spent = time.perf_counter() - t0
            before = json.loads(timing.read_text())["seconds"] if timing.is_file() else 0.0
            timing.write_text(json.dumps({"seconds": before + spent}))
        return run, (json.loads(timing.read_text())["seconds"] if timing.is_file() else None)

    def fuse(self, setting: str, m: Method, seed: int | None, run: Path | None) -> list[Path]:
        name = m.slug if seed is None else f"{m.slug}-s{seed}"
        out = self.root / "fused" / setting / name
        listing = self.root / "fused" / setting / "test.txt"
        keys = self.test_keys(setting)
        listing.parent.mkdir(parents=True, exist_ok=True)
        listing.write_text("".join(f"{(self.tiles(setting) / k).resolve()}\n" for k in keys))
        how = ["--method", m.method] if run is None else ["--model", run, "--device", self.args.device]
        pansharp("infer", listing, "-o", out, *how, "-q")
        return [out / f"{k}.tif" for k in keys]

    def score(self, setting: str, files: list[Path]) -> dict[str, float]:
        lines = pansharp("score", *files, "--tiles", self.tiles(setting), "--format", "json", "-q",
                         capture=True).splitlines()
        recs = [json.loads(line) for line in lines if line.strip()]
        return {k: float(np.mean([r[k] for r in recs])) for k in KEYS if all(r.get(k) is not None for r in recs)}


def diverged(run: Path, window: int = 20, factor: float = 10.0) -> dict | None:
    """``{"final", "best"}`` when the run's training loss ended ``factor`` × above its best
    ``window``-step mean (it blew up and did not recover), else None."""
    losses = [json.loads(line)["loss"] for line in (run / "metrics.jsonl").read_text().splitlines()
              if '"train"' in line]
    if len(losses) < 2 * window:
        return None
    means = np.convolve(losses, np.ones(window) / window, mode="valid")
    final, best = float(means[-1]), float(means.min())
    return {"final": final, "best": best} if final > factor * best else None


def run_rows(work: Work, setting: str, rows: list[Method], seeds: list[int]) -> list[dict]:
    """Every row of a table: its per-seed scores (mean over the test tiles) and training times."""
    work.prepare(setting)
    out = []
    for m in rows:
        per_seed, times, fused, blown = [], [], None, {}
        for seed in (seeds if m.learned else [None]):
            run, seconds = work.train(setting, m, seed) if m.learned else (None, None)
            files = work.fuse(setting, m, seed, run)
            fused = fused or files
            per_seed.append(work.score(setting, files))
            times.append(seconds)
            if run is not None and (d := diverged(run)):
                blown[seed] = d
        out.append({"label": m.label, "slug": m.slug, "learned": m.learned, "seeds": seeds if m.learned else [],
                    "scores": per_seed, "train_seconds": times, "fused": [str(f) for f in fused],
                    "diverged": blown})
    return out


def stats(row: dict, key: str) -> tuple[float, float] | None:
    vals = [s[key] for s in row["scores"] if key in s and math.isfinite(s[key])]
    if not vals:
        return None
    return statistics.fmean(vals), (statistics.stdev(vals) if len(vals) > 1 else 0.0)


def cell(row: dict, key: str, digits: int) -> str:
    st = stats(row, key)
    if st is None:
        return "–"
    mean, std = st
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if len(row["scores"]) > 1 else f"{mean:.{digits}f}"


def paper_cells(setting: str, label: str) -> list[str]:
    p = PAPER.get(setting, {}).get(label)
    if p is None:
        return ["", "", "", ""]
    qnr, psnr, ergas, sam = p
    fmt = lambda v, d: "" if v is None else (v if isinstance(v, str) else f"{v:.{d}f}")  # noqa: E731
    return [fmt(qnr, 3), fmt(psnr, 2), fmt(ergas, 2),
            "" if sam is None else f"{math.degrees(sam):.2f}"]


def table(rows: list[dict], setting: str | None) -> list[str]:
    head = "| method | seeds | training (s) | QNR | QNR (paper's) | HQNR | PSNR | ERGAS | SAM (°) | Q4 |"
    rule = "|---|---|---|---|---|---|---|---|---|---|"
    if setting:
        head += " paper: QNR (paper's) | PSNR | ERGAS | SAM (°) |"
        rule += "---|---|---|---|"
    lines = [head, rule]
    for r in rows:
        secs = [t for t in r["train_seconds"] if t is not None]
        t = f"{statistics.fmean(secs):.0f}" if secs else "–"
        seeds = ",".join(f"{s}†" if str(s) in map(str, r.get("diverged", {})) else str(s) for s in r["seeds"])
        cells = [r["label"], seeds or "–", t, cell(r, "qnr", 3), cell(r, "qnr_paper", 3),
                 cell(r, "hqnr", 3), cell(r, "psnr", 2), cell(r, "ergas", 2), cell(r, "sam", 2), cell(r, "q2n", 3)]
        if setting:
            cells += paper_cells(setting, r["label"])
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def divergence_notes(results: dict[str, list[dict]]) -> list[str]:
    """One line per row with seeds whose training blew up (marked † in the tables)."""
    out = []
    for setting, rows in results.items():
        for r in rows:
            for seed, d in r.get("diverged", {}).items():
                out.append(f"- {setting}, {r['label']}, seed {seed}: the training loss ended at {d['final']:.3g} "
                           f"(20-step mean) after reaching {d['best']:.3g}: it diverged late and did not recover; "
                           "its scores are those of the final weights and are included in the mean.")
    return out


def mean_of(rows: list[dict], label: str, key: str = "psnr") -> float:
    st = stats(next(r for r in rows if r["label"] == label), key)
    return st[0] if st else float("nan")


def claims(results: dict[str, list[dict]]) -> list[str]:
    """The paper's claims (SPEC.md §8), checked on these runs' means; each says held or not."""
    out = []
    for setting in ("noiseless", "noisy"):
        rows = results[setting]
        ei = {r["label"]: mean_of(rows, r["label"]) for r in rows if r["label"].endswith(" EI")}
        wins, best = {lab: [] for lab in ei}, []
        for key, name, sign in (("psnr", "PSNR", 1), ("ergas", "ERGAS", -1), ("sam", "SAM", -1)):
            mc = {lab: mean_of(rows, lab, key) for lab in MC_ROWS}
            top = max(mc, key=lambda lab: sign * mc[lab])
            best.append(f"{name} {mc[top]:.2f} ({top})")
            for lab in ei:
                if sign * mean_of(rows, lab, key) > sign * mc[top]:
                    wins[lab].append(name)
        every = all(len(w) == 3 for w in wins.values())
        some = [lab for lab, w in wins.items() if len(w) == 3]
        out.append(f"- **EI beats every pure-MC loss ({setting}; PSNR, ERGAS and SAM)**: "
                   f"{'held' if every else 'held for ' + ', '.join(some) + ' only' if some else 'did not hold'}. "
                   f"Best MC values: {'; '.join(best)}. Metrics on which each EI row beats them: "
                   + "; ".join(f"{lab}: {', '.join(w) or 'none'}" for lab, w in wins.items()) + ".")
        shift = ei["shift EI"]
        beat = [g for g in ei if g != "shift EI" and ei[g] > shift]
        lost = [g for g in ei if g != "shift EI" and ei[g] <= shift]
        blown = {r["label"]: (len(r["diverged"]), len(r["seeds"])) for r in rows
                 if r["label"] in ei and r.get("diverged")}
        out.append(f"- **Every group beats shift ({setting}, PSNR)**: {'held' if not lost else 'did not hold'}: "
                   f"shift {shift:.2f} dB; " + ", ".join(f"{g} {ei[g]:.2f}" for g in beat + lost) +
                   (f" (not above shift: {', '.join(lost)})" if lost else "") +
                   ("; diverged: " + ", ".join(f"{k} in {n} of {m} seeds" for k, (n, m) in blown.items())
                    if blown else "") + ".")
    noisy, clean = results["noisy"], results["noiseless"]
    oracle = mean_of(noisy, "oracle supervised")
    best_ei = max((r["label"] for r in noisy if r["label"].endswith(" EI")), key=lambda lab: mean_of(noisy, lab))
    sure = mean_of(noisy, "MC with SURE")
    drops = {lab: mean_of(clean, lab) - mean_of(noisy, lab) for lab in ("GDD", "SSQ", "Z-PNN")}
    ei_drop = mean_of(clean, best_ei) - mean_of(noisy, best_ei)
    collapsed = all(d > 3 for d in drops.values())
    close = oracle - mean_of(noisy, best_ei) < 3
    out.append(f"- **In noise, SURE + EI stays close to the oracle while MC losses collapse (PSNR)**: "
               f"{'held' if close and collapsed else 'did not hold' if not (close or collapsed) else 'held in part'}: "
               f"oracle {oracle:.2f} dB, best SURE + EI ({best_ei}) {mean_of(noisy, best_ei):.2f} dB (it lost "
               f"{ei_drop:.2f} dB to the noise), MC with SURE alone {sure:.2f} dB; without SURE the MC losses lost "
               + ", ".join(f"{k} {v:.2f} dB" for k, v in drops.items()) +
               " against their noiseless runs (the paper: below 0 dB). 'Close' is read as within 3 dB, "
               "'collapse' as losing more than 3 dB.")
    return out


def rgb(path: Path, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    import rasterio

    with rasterio.open(path) as ds:
        a = ds.read().astype(np.float64)
    a = a[[2, 1, 0]] if a.shape[0] >= 3 else np.repeat(a[:1], 3, 0)  # blue, green, red, NIR -> RGB
    return np.clip((a - lo[:, None, None]) / (hi - lo)[:, None, None], 0, 1).transpose(1, 2, 0)


def grid(work: Work, results: dict[str, list[dict]], png: Path) -> None:
    """Every method's reconstruction of the first test tile, both settings, with pan and reference."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import rasterio

    from pansharp_cli.io.fsutil import atomic_file

    key = work.test_keys("noiseless")[0]
    ref = work.tiles("noiseless") / key / "ref.tif"
    with rasterio.open(ref) as ds:
        r = ds.read().astype(np.float64)[[2, 1, 0]]
    lo, hi = np.percentile(r, 1, axis=(1, 2)), np.percentile(r, 99, axis=(1, 2))
    hi = np.where(hi > lo, hi, lo + 1)
    panels = [("pan", work.tiles("noiseless") / key / "pan.tif", None), ("reference (pan-sharpened product)", ref, None)]
    for setting in ("noiseless", "noisy"):
        for row in results[setting]:
            f = next(Path(p) for p in row["fused"] if Path(p).stem == key)
            panels.append((f"{row['label']}" + (" (noisy)" if setting == "noisy" else ""), f, setting))
    cols = 6
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.4 * cols, 2.6 * rows))
    for ax in axes.flat:
        ax.axis("off")
    for ax, (title, path, _) in zip(axes.flat, panels):
        if title == "pan":
            with rasterio.open(path) as ds:
                p = ds.read(1).astype(np.float64)
            ax.imshow(np.clip((p - np.percentile(p, 1)) / max(np.percentile(p, 99) - np.percentile(p, 1), 1e-9), 0, 1),
                      cmap="gray")
        else:
            ax.imshow(rgb(path, lo, hi))
        ax.set_title(title, fontsize=7)
    fig.suptitle(f"{key}: RGB of bands red, green, blue, stretched by the reference's 1–99 % (seed 0 for learned rows)",
                 fontsize=8)
    fig.tight_layout()
    with atomic_file(png, overwrite=True) as tmp:
        fig.savefig(tmp, dpi=64, format="png")
    plt.close(fig)


def train_minutes(results: dict, ablations: dict) -> float:
    """Training wall time summed over distinct runs (the ablations reuse some of Table 4's)."""
    seen: dict[tuple, float] = {}
    tables = list(results.items()) + [("noiseless", rows) for rows in ablations.values()]  # ablations: noiseless
    for setting, rows in tables:
        for r in rows:
            for seed, t in zip(r["seeds"], r["train_seconds"]):
                if t is not None:
                    seen[(setting, r["slug"], seed)] = t
    return sum(seen.values()) / 60


def page(args: argparse.Namespace, results: dict, ablations: dict, minutes: float, work: Work) -> str:
    import torch

    from pansharp_cli import __version__

    n_train = len(json.loads((work.tiles("noiseless") / "manifest.json").read_text())["split"]["train"])
    n_test = len(work.test_keys("noiseless"))
    length = f"{args.steps} steps" if args.steps else f"{args.epochs} epochs ({args.epochs * n_train} steps at batch 1)"
    cmd = shlex.join(["python", "examples/reproduce_pansharpening.py", *sys.argv[1:]])
    lines = [
        "# Reproducing the paper's pansharpening experiments (Table 4 and the ablations)", "",
        f"Written by `examples/reproduce_pansharpening.py` on {time.strftime('%Y-%m-%d')} "
        f"({platform.machine()}, {torch.get_num_threads()} threads, torch {torch.__version__}, pansharp {__version__}).",
        f"Command: `{cmd}` (budget `{args.budget}`). Wall time of the invocations that filled this folder: "
        + " + ".join(f"{i['minutes']:.0f} min" for i in getattr(args, "invocations", [])) +
        f" (a rerun computes only what is missing); training, all runs: {train_minutes(results, ablations):.0f} min.",
        "",
        f"- Data: `{args.source}`, the authors' split ({n_train} train / {n_test} test tiles), simulated "
        f"protocol at {args.size} px (LR-MS {args.size // 4} px, Gaussian MTF σ = 4, reflect padding); the "
        f"noisy setting adds Poisson noise of gain γ = {GAIN} to the MS and the pan (seed 0).",
        f"- Training: PanNet 32×4 for every learned row, Adam lr 1e-3, batch 1, {length}, seeds "
        f"{','.join(map(str, args.seeds))}; EI rows are GDD + EI (SURE in the noisy setting); the MC rows "
        "(GDD, SSQ, Z-PNN, PanGan) are trained without SURE in both settings, as in the paper.",
        "- Scores: mean over the test tiles, then mean ± standard deviation over the seeds. QNR: the standard "
        "convention (UIQI blocks 32/8, α = β = 1); QNR (paper's): SSIM-based, β = 1.5 (the paper's Table 4 "
        "column); HQNR: Khan's D_λ with D_s; PSNR (data range 1), ERGAS (100·h/l), SAM in degrees (the "
        "paper's radians converted), Q4 — all against the pan-sharpened product (`pansharp score`, whose "
        "conventions are in the README).",
        "- The paper's columns are its 1024-px, 957-tile numbers (SPEC.md §8): compare orderings, not levels. "
        "Its 'linear upsampling' row divided intensities by about r²; a correct bicubic upsampling scores far "
        "higher here.", ""]
    for setting in ("noiseless", "noisy"):
        lines += [f"## Table 4, {setting}" + (f" (γ = {GAIN})" if setting == "noisy" else ""), ""]
        lines += table(results[setting], setting) + [""]
    notes = divergence_notes(results | {f"ablation: {k}": v for k, v in ablations.items()})
    if notes:
        lines += ["Seeds marked † diverged (training loss at the end more than 10× above its best 20-step mean):", ""]
        lines += notes + [""]
    lines += ["![every method on one test tile](pansharpening.png)", "", "## The paper's claims in these runs", ""]
    lines += claims(results) + [""]
    if ablations:
        lines += ["## Ablations (supplementary)", "", f"Seeds {','.join(map(str, args.ablation_seeds))}; same "
                  "data, budget and scores as above.", ""]
        for name, rows in ablations.items():
            lines += [f"### {name}", ""] + table(rows, None) + [""]
    else:
        lines += ["Ablations: not run in this invocation (`--ablations`).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", choices=sorted(BUDGETS), default="small")
    ap.add_argument("--ablations", action="store_true", help="also the supplementary's ablations")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--ablation-seeds", default="0")
    ap.add_argument("--size", type=int, help="tile size in pan pixels (default: the budget's)")
    ap.add_argument("--epochs", type=int, help="(default: the budget's)")
    ap.add_argument("--steps", type=int, help="optimiser steps instead of epochs")
    ap.add_argument("--source", type=Path, default=SRC)
    ap.add_argument("--split", type=Path, help="default: SOURCE/split.json when it exists")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--work", type=Path, default=ROOT / "runs" / "reproduce")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    args = ap.parse_args(argv)
    budget = BUDGETS[args.budget]
    args.size = args.size or budget["size"]
    args.epochs = args.epochs or budget["epochs"]
    args.seeds = [int(s) for s in args.seeds.split(",")]
    args.ablation_seeds = [int(s) for s in args.ablation_seeds.split(",")]
    if not args.source.is_dir():
        sys.exit(f"{args.source}: not found (this reproduction needs the paper's SpaceNet-4 tiles)")
    if args.split is None and (args.source / "split.json").is_file():
        args.split = args.source / "split.json"
    work = Work(args)
    args.work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results = {s: run_rows(work, s, rows, args.seeds) for s, rows in TABLES.items()}
    ablations = {name: run_rows(work, "noiseless", rows, args.ablation_seeds)
                 for name, rows in ABLATIONS.items()} if args.ablations else {}
    minutes = (time.perf_counter() - t0) / 60
    from pansharp_cli.io.fsutil import atomic_file, write_json

    history = args.work / "invocations.json"  # every invocation's wall time, so the page can state the total
    past = json.loads(history.read_text()) if history.is_file() else []
    args.invocations = past + [{"date": time.strftime("%Y-%m-%dT%H:%M:%S"), "minutes": round(minutes, 1),
                                "argv": sys.argv[1:]}]
    write_json(history, args.invocations)

    write_json(args.work / "results.json", {"tables": results, "ablations": ablations})
    args.out.mkdir(parents=True, exist_ok=True)
    grid(work, results, args.out / "pansharpening.png")
    text = page(args, results, ablations, minutes, work)
    with atomic_file(args.out / "pansharpening.md", overwrite=True) as tmp:
        tmp.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
