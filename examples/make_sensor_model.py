"""Make the default model under real-sensor physics, and its card, with the tool's own commands.

    .venv/bin/python examples/make_sensor_model.py [--work runs/sensor] [--start scratch] [--steps 2000]
        [--seed 0] [--balance 0] [--previous-commit SHA]

A PanNet is learnt without any reference, once, on two kinds of 4-band ratio-4 data (`pansharp
infer LIST --model scratch --adapt --adapt-shared --adapt-save`): from scratch with multiplicative
detail (`up(ms) · exp(g)`, the detail of every model `--adapt` makes from scratch) and 2,000 steps,
or from `--start WEIGHTS` (e.g. the shipped paper model, `models/spacenet4-gdd-pan-tilt.safetensors`,
additive detail; the version of commit 267af10 was made so, 1,000 steps, and lost SAM to HCS on the
SpaceNet tiles, 2.98° against 2.45°). The data: the top 512 pan rows of the real pair
osman-urban at full resolution, cut into 6 pieces, and the 10 SpaceNet-4 train tiles simulated at
256 px with the WorldView-2 preset (their LR MS and pan; never their reference). The physics is the
tool's default for a real pair, each scene's own (its MTF estimated from it, as no sensor is
named; its SRF regressed on its own tiles); the band-balance prior is `--balance`
(default 0, chosen from the sweep of `benchmarks/results/physics_eval.md`). The weights become
`models/spacenet4-osman-sensor-gdd-pan-tilt.safetensors`, the default of `infer`. Then, with
degradation blur ≠ learning blur (SPEC §1):

1. osman-urban's held-out bottom rows 512–799 at reduced resolution, degraded with the generic
   gains 0.3 / 0.15 (`prepare --mode reduced --sensor generic`): every classical method, the
   paper's model, the former default (fine-tuned under σ = 4), `--previous-commit`'s version of
   this model (read with `git show SHA:models/spacenet4-osman-sensor-gdd-pan-tilt.safetensors`)
   and the new one;
2. the 5 SpaceNet-4 test tiles simulated at 256 px with the WorldView-2 preset (`--sensor WV2`);
3. over-sharpening at full resolution on the whole of osman-urban: each band's standard
   deviation over the scene, fused / MS (the MS on its own grid), and a preview of each model;
4. clipping at full resolution on the 4-band cut of grip-wv2-8band (`-b 2,3,5,7`), a scene no
   model learnt on: the share of each band's pixels set to 0.

Writes the card `models/spacenet4-osman-sensor-gdd-pan-tilt.md`. Needs ../shared/data; every
step is printed as the `pansharp` command it runs.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from make_default_model import COMMANDS, crop_pair, sh  # noqa: E402  (sh prints and records each command)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from harness import cpu  # noqa: E402  (the CPU model and ISA)

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
NAME = "spacenet4-osman-sensor-gdd-pan-tilt"
BASE = ROOT / "models" / "spacenet4-gdd-pan-tilt.safetensors"
FORMER = ROOT / "models" / "spacenet4-osman-gdd-pan-tilt.safetensors"
CLASSICAL = ("interp", "brovey", "gs", "hcs")


def mean_scores(paths: list[Path], *extra: object) -> dict[str, float]:
    recs = [json.loads(x) for x in sh("score", *paths, *extra, "--format", "json", capture=True).splitlines()]
    return {k: float(np.mean([r[k] for r in recs])) for k in ("psnr", "ergas", "sam", "q2n")}


def band_std_ratio(fused: Path, ms: Path) -> list[float]:
    """Per band: std of the fused image over the scene / std of the MS (each at its own scale)."""
    import rasterio

    with rasterio.open(fused) as f, rasterio.open(ms) as m:
        a, b = f.read().astype(np.float64), m.read().astype(np.float64)
    return [round(float(a[i].std() / b[i].std()), 3) for i in range(a.shape[0])]


def zero_share(fused: Path) -> list[float]:
    """Per band: the percentage of pixels at 0 (clipped there by the writer: detail below black)."""
    import rasterio

    with rasterio.open(fused) as f:
        return [round(100 * float((f.read(b) == 0).mean()), 2) for b in range(1, f.count + 1)]


def crop_preview(src: Path, dst: Path, side: int = 320, panels: int = 3, gap: int = 4) -> None:
    """The top-left ``side``² of each panel of an ``infer --preview`` quicklook (MS, fused, pan
    side by side, ``gap`` pixels apart), kept at full resolution (the detail is the point), so
    that the card's copy stays small."""
    import matplotlib.image as mpimg

    img = mpimg.imread(src)
    width = (img.shape[1] - gap * (panels - 1)) // panels
    parts = []
    for k in range(panels):
        x = k * (width + gap)
        parts += [img[:side, x: x + side]] + ([np.ones((side, gap, img.shape[2]), img.dtype)] if k < panels - 1 else [])
    mpimg.imsave(dst, np.concatenate(parts, 1))


def table(rows: list[tuple[str, dict]]) -> list[str]:
    fair = {k: (min if k in ("ergas", "sam") else max)(m[k] for _, m in rows) for k in ("psnr", "ergas", "sam", "q2n")}
    out = ["| method | PSNR | ERGAS | SAM (°) | Q4 |", "|---|---|---|---|---|"]
    for name, m in rows:
        cells = [(f"**{m[k]:.{3 if k == 'q2n' else 2}f}**" if m[k] == fair[k] else f"{m[k]:.{3 if k == 'q2n' else 2}f}")
                 for k in ("psnr", "ergas", "sam", "q2n")]
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=ROOT / "runs" / "sensor")
    ap.add_argument("--start", default="scratch", help="scratch (multiplicative detail) or the weights to start from")
    ap.add_argument("--steps", type=int, default=2000, help="adaptation steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--previous-commit", default=None, help="compare with this commit's version of the model")
    ap.add_argument("--balance", type=float, default=0.0,
                    help="--adapt-balance (default 0: the sweep of benchmarks/results/physics_eval.md)")
    args = ap.parse_args()
    osman, spacenet = DATA / "osman-urban", DATA / "spacenet4-subset"
    if not osman.is_dir() or not spacenet.is_dir():
        sys.exit(f"{DATA} not found: the model is made from the shared data")
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    previous = None
    if args.previous_commit:
        previous = work / f"previous-{args.previous_commit}.safetensors"
        blob = subprocess.run(["git", "-C", str(ROOT), "show", f"{args.previous_commit}:models/{NAME}.safetensors"],
                              capture_output=True, check=True).stdout
        previous.write_bytes(blob)
        COMMANDS.append(f"git show {args.previous_commit}:models/{NAME}.safetensors > {previous}")
    top = crop_pair(osman / "ms.tif", osman / "pan.tif", (0, 512), work / "osman-top")
    bottom = crop_pair(osman / "ms.tif", osman / "pan.tif", (512, 800), work / "osman-bottom")
    COMMANDS.append(f"# (cropped osman-urban by geotransform: pan rows 0-511 -> {top[1].parent}, "
                    f"512-799 -> {bottom[1].parent})")
    pieces = [crop_pair(top[0], top[1], (r, r + 256), work / "osman-pieces" / f"r{r}c{c}", cols=(c, c + w))
              for r in (0, 256) for c, w in ((0, 268), (268, 268), (536, 264))]
    COMMANDS.append(f"# (osman-top cut into {len(pieces)} pieces of 256 x ~266 pan pixels -> {work / 'osman-pieces'})")
    sim = work / "spacenet-wv2"  # the SpaceNet-4 tiles simulated with the WV2 preset: train split to learn, test to score
    if not (sim / "manifest.json").is_file():
        sh("prepare", spacenet, sim, "--size", 256, "--split", spacenet / "split.json", "--sensor", "WV2",
           "--overwrite", "-q")
    split = json.loads((sim / "manifest.json").read_text())["split"]
    listing = work / "learn-on.txt"  # osman first: its estimated MTF is the one the shared adaptation learns under
    listing.write_text("".join(f"{ms.parent}\n" for ms, _ in pieces) + "".join(f"{sim / k}\n" for k in split["train"]))
    COMMANDS.append(f"# ({listing}: the {len(pieces)} osman pieces, then the {len(split['train'])} SpaceNet train tiles)")
    weights = work / f"{NAME}.safetensors"
    if not weights.is_file():
        sh("infer", listing, "-o", work / "learn-on-adapted", "--model", args.start, "--adapt", "--adapt-shared",
           "--adapt-steps", args.steps,
           "--adapt-balance", f"{args.balance:g}", "--seed", args.seed, "--adapt-save", weights, "--device", "cpu", "--overwrite", "-q")
    target = ROOT / "models" / f"{NAME}.safetensors"
    shutil.copyfile(weights, target)
    models = [("paper model (`spacenet4-gdd-pan-tilt`, σ = 4)", BASE),
              ("former default (`spacenet4-osman-gdd-pan-tilt`, fine-tuned at σ = 4)", FORMER)]
    if previous is not None:
        models.append((f"previous version (commit {args.previous_commit})", previous))
    models.append((f"**`{NAME}`** (this model)", target))
    methods = [(m, ["--method", m]) for m in CLASSICAL] + [(n, ["--model", w, "--device", "cpu"])
                                                           for n, w in models if w.is_file()]
    # 1. held-out rows, reduced resolution, generic gains
    red = work / "osman-bottom-reduced"
    if not (red / "manifest.json").is_file():
        sh("prepare", bottom[0], red, "--mode", "reduced", "--pan", bottom[1], "--sensor", "generic",
           "--test-fraction", 0, "--tile-size", 100000, "--overwrite", "-q")
    tile = next(p for p in red.iterdir() if p.is_dir())
    held = []
    for i, (label, margs) in enumerate(methods):
        out = work / "eval" / "held" / f"{i}.tif"
        out.parent.mkdir(parents=True, exist_ok=True)
        sh("infer", tile, "-o", out, *margs, "--overwrite", "-q")
        held.append((label, mean_scores([out], "--tiles", red)))
    # 2. SpaceNet-4 test tiles, WV2 preset
    test = split["test"]
    sn = []
    for i, (label, margs) in enumerate(methods):
        outs = []
        for key in test:
            out = work / "eval" / "spacenet" / str(i) / f"{key}.tif"
            out.parent.mkdir(parents=True, exist_ok=True)
            sh("infer", sim / key, "-o", out, *margs, "--overwrite", "-q")
            outs.append(out)
        sn.append((label, mean_scores(outs, "--tiles", sim)))
    # 3. over-sharpening at full resolution, previews
    sharp = []
    slugs = ("paper", "former") + (("previous",) if previous is not None else ()) + ("this",)
    full = [(label, margs, slug) for (label, margs), slug in zip(methods[len(CLASSICAL):], slugs)]
    for label, margs, slug in full + [("interp", ["--method", "interp"], None)]:
        out = work / "eval" / "full" / f"{slug or 'interp'}.tif"
        out.parent.mkdir(parents=True, exist_ok=True)
        preview = out.with_suffix(".png") if slug else None
        sh("infer", osman / "ms.tif", "--pan", osman / "pan.tif", "-o", out, *margs, "--overwrite", "-q",
           *(["--preview", preview] if preview else []))
        shown = None
        if preview and slug != "previous":  # infer never writes into models/: the card's copy
            shown = ROOT / "models" / f"{NAME}.preview-{slug}.png"
            crop_preview(preview, shown)
        sharp.append((label, band_std_ratio(out, osman / "ms.tif"), shown))
    # 4. clipping on a scene no model learnt on
    grip, clipped = DATA / "grip-wv2-8band", []
    for label, margs, slug in full + [("interp", ["--method", "interp"], "interp")]:
        out = work / "eval" / "grip4" / f"{slug}.tif"
        out.parent.mkdir(parents=True, exist_ok=True)
        sh("infer", grip / "ms.tif", "--pan", grip / "pan.tif", "-b", "2,3,5,7", "-o", out, *margs, "--overwrite", "-q")
        clipped.append((label, zero_share(out)))
    from pansharp_cli.learn.checkpoint import read_metadata

    from pansharp_cli.learn.weights import load_model

    meta = read_metadata(target)
    params = sum(p.numel() for p in load_model(target)[0].parameters())
    mtf, rep = meta["physics"]["mtf"], meta["adapt"]["report"]
    learnt = (f"(the first osman piece) the MTF of relative Nyquist gain {mtf['ms_gains'][0]:.3f} (σ {mtf['ms_sigmas'][0]:.2f} pan px) for "
              f"every band, the SRF {', '.join(f'{w:.3f}' for w in meta['physics']['srf'])} (blue, green, red, NIR); "
              f"{rep['steps']} steps of {rep['tile']}-px tiles in {rep['seconds'] / 60:.0f} min on this machine")
    scratch = args.start == "scratch"
    start = ("learnt from scratch" if scratch else f"`{Path(args.start).stem}` adapted")
    lines = [f"# Model card: `{NAME}`", "",
             f"The shipped model of `pansharp infer` (`--method model`, and the default on `prepare --mode simulate` tiles; "
             f"a real pair's default is 300 steps of learning on the scene from MTF-GLP-HPM): a PanNet {start} without "
             "any reference, under a real "
             "pair's own physics, on a real 11-bit WorldView-class pair and on the SpaceNet-4 training tiles.", "",
             f"Weights: `models/{NAME}.safetensors` (safetensors; the metadata holds the model, the physics "
             "it learnt under and the adaptation's options and report; loading never unpickles).", "",
             "## Data, physics and radiometry",
             "- Learnt on, in one shared adaptation (`--adapt-shared`, 3 tiles of each scene): the top 512 pan "
             "rows of `../shared/data/osman-urban` at full resolution (11-bit uint16, 0.5 m pan, 2 m MS, "
             "EPSG:32649; the MS resampled onto the pan-derived grid by the tool), cut into 6 pieces of 256 × "
             "~266 pan pixels; and the 10 SpaceNet-4 train tiles (8-bit product, the paper's split) simulated "
             "at 256 px with the WorldView-2 preset, their LR MS and pan only. Held out: osman's rows 512–799 "
             "and the 5 SpaceNet-4 test tiles.",
             "- Physics: the tool's default for a real pair, each scene's own: the files name no sensor, so each "
             "scene's MTF is the one estimated from it (`--sigma auto`'s estimator), not the paper's σ = 4 nor "
             "the WV2 preset the SpaceNet tiles were simulated with, and its SRF is regressed on its own tiles "
             "(non-negative, with a constant); the loss is GDD + pan-tilt EI"
             + (f" + the band-balance prior at {args.balance:g}" if args.balance > 0 else
                ", without the band-balance prior (`--adapt-balance 0`: the sweep in "
                "`benchmarks/results/physics_eval.md`)") + ". The MTF and SRF of every scene are in the "
             "weights' metadata (`physics.per_scene`).",
             f"- Learnt under: {learnt}.",
             f"- Model: {json.dumps(meta['model'])}; {params:,} parameters (PanNet; "
             + ("multiplicative detail, `up(ms) · exp(g)`: a band's detail scales with its level, so dark bands "
                "stay above 0 and each pixel's spectral angle is interpolation's unless the network turns it; "
                f"started from scratch, seed {args.seed})." if meta["model"]["detail"] == "mul" else
                f"additive detail, `up(ms) + g`; started from `{Path(args.start).name}`)."),
             "- Bands, in this order: **blue, green, red, NIR** (4 bands).",
             "- Radiometry: inputs in [0, 1], each file divided by its scale (11-bit uint16 → 2047).", "",
             "## Evaluation with degradation blur ≠ learning blur",
             "`osman-urban`, held-out rows 512–799 at reduced resolution, degraded with the generic gains 0.3 "
             "(MS) / 0.15 (pan); reference the original MS; best of each column in bold:", "", *table(held), "",
             "SpaceNet-4 test split (5 tiles, 256 px) simulated with the WorldView-2 preset (MS 0.35, NIR2 0.27; "
             "pan 0.11) instead of the paper's σ = 4; reference the pan-sharpened product; mean over the tiles:",
             "", *table(sn), "",
             "PSNR in dB on [0, 1]; ERGAS with 100/ratio; SAM in degrees, zero-norm pixels skipped; Q4 on 32×32 "
             "blocks of [0, 1] values (`pansharp score`).", "",
             "## Over-sharpening at full resolution",
             "Each band's standard deviation over the whole of `osman-urban`, fused / MS (blue, green, red, NIR; "
             "1 means the fused bands vary as much as the MS). The previews are the top-left 320² pan pixels "
             "of `infer --preview` (MS, fused, pan):", "",
             "| model | std ratio per band | preview |", "|---|---|---|"]
    for label, ratios, preview in sharp:
        pv = f"`models/{preview.name}`" if preview else ""
        lines.append(f"| {label} | {', '.join(f'{r:.2f}' for r in ratios)} | {pv} |")
    lines += ["", "## Clipping at full resolution",
              "The 4-band cut of `grip-wv2-8band` (`-b 2,3,5,7`: blue, green, red, NIR1), which no model learnt "
              "on: the share of each band's pixels at 0 (detail that pushed a band below black, clipped by the "
              "writer):", "", "| model | pixels at 0 per band (%) |", "|---|---|"]
    lines += [f"| {label} | {', '.join(f'{z:.2f}' for z in zs)} |" for label, zs in clipped]
    lines += ["", "## What is weak"]
    for where, rows in (("osman-urban's held-out rows", held), ("the SpaceNet-4 test tiles", sn)):
        this = rows[-1][1]
        for k, name in (("ergas", "ERGAS"), ("sam", "SAM")):
            best = min(rows[:len(CLASSICAL)], key=lambda r: r[1][k])
            if this[k] >= best[1][k]:
                lines.append(f"- On {where} its {name} ({this[k]:.2f}) does not beat {best[0]}'s ({best[1][k]:.2f}).")
        for label, m in rows[len(CLASSICAL):-1]:
            worse = [f"{name} {m[k]:.2f} against {this[k]:.2f}" for k, name in (("ergas", "ERGAS"), ("sam", "SAM°"))
                     if m[k] < this[k]]
            if worse:
                lines.append(f"- On {where} the {label} is better on {', '.join(worse)}.")
    lines.append("- Two sources: 512 × 800 pan pixels of one dense town and 10 tiles of Atlanta; other sensors, "
                 "seasons and land covers are untested. One MTF for all bands of a scene (each scene's estimate, which varies between pieces of one scene). "
                 "It starts `infer --adapt` for 4-band ratio-4 scenes.")
    lines += ["", "## Reproduce", "```", shlex.join([Path(sys.executable).name, "examples/make_sensor_model.py",
                                                   *sys.argv[1:]]), "```",
              "which ran:", "```", *COMMANDS, "```",
              f"Measured on {time.strftime('%Y-%m-%d')} on {os.cpu_count()} CPU cores ({cpu()})."]
    text = "\n".join(lines) + "\n"
    text = text.replace(str(DATA.resolve()), "../shared/data").replace(str(ROOT) + "/", "")
    (ROOT / "models" / f"{NAME}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
