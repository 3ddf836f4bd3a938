"""Make the shipped models and their model cards, with the tool's own commands.

    .venv/bin/python examples/make_default_model.py [--size 256] [--epochs 100] [--group pan-tilt]
        [--ft-epochs 40] [--work runs/default]

1. `pansharp prepare` the SpaceNet-4 subset (the paper's 15 tiles and split) at --size and
   `pansharp train` GDD + EI on it: the base model `spacenet4-gdd-pan-tilt` (a finished run in
   --work is reused; a killed one resumes);
2. cut the real pair osman-urban into a top part (pan rows 0–511) and a held-out bottom part
   (rows 512–799), by their geotransforms; `prepare --mode full` the top part and fine-tune the
   base model on it without any reference: the default model `spacenet4-osman-gdd-pan-tilt`;
3. score both models and the classical methods on the SpaceNet test split (simulated
   protocol), on osman-urban at reduced resolution (Wald's protocol) as a whole and on its
   held-out bottom part alone, and at full resolution (no reference);
4. copy the weights to models/ and write a card beside each.
Needs ../shared/data. Every step is printed as the `pansharp` command it runs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
PANSHARP = str(Path(sys.executable).with_name("pansharp"))
CLASSICAL = ("interp", "brovey", "gs", "hcs")
COMMANDS: list[str] = []


def sh(*args: object, capture: bool = False) -> str:
    line = shlex.join(["pansharp", *map(str, args)])
    COMMANDS.append(line)
    print("$ " + line, flush=True)
    res = subprocess.run([PANSHARP, *map(str, args)], check=True, text=True,
                         stdout=subprocess.PIPE if capture else None)
    return res.stdout if capture else ""


def scores(paths: list[Path], *extra: object) -> dict[str, float]:
    recs = [json.loads(x) for x in sh("score", *paths, *extra, "--format", "json", capture=True).splitlines()]
    keys = [k for k in ("psnr", "ergas", "sam", "qnr", "qnr_paper") if recs[0].get(k) is not None]
    return {k: float(np.mean([r[k] for r in recs])) for k in keys}


def fuse_all(scene_of: dict[str, Path], outdir: Path, method_args: list) -> list[Path]:
    outs = []
    for key, scene in scene_of.items():
        out = outdir / f"{key}.tif"
        out.parent.mkdir(parents=True, exist_ok=True)
        sh("infer", scene, "-o", out, *method_args, "--overwrite", "-q")
        outs.append(out)
    return outs


def table(rows: list[tuple[str, dict]], keys: list[str]) -> list[str]:
    heads = {"psnr": "PSNR (dB)", "ergas": "ERGAS", "sam": "SAM (°)", "qnr": "QNR", "qnr_paper": "QNR (paper)"}
    out = ["| method | " + " | ".join(heads[k] for k in keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for name, m in rows:
        out.append(f"| {name} | " + " | ".join(f"{m[k]:.3f}" if k.startswith("qnr") else f"{m[k]:.2f}" for k in keys) + " |")
    return out


def crop_pair(ms: Path, pan: Path, rows: tuple[int, int], out: Path,
              cols: tuple[int, int] | None = None) -> tuple[Path, Path]:
    """Pan rows ``rows`` (and columns ``cols``, default all) of a pair and the MS under them (by
    geotransform), as new GeoTIFFs."""
    import rasterio
    from rasterio.windows import Window, from_bounds

    out.mkdir(parents=True, exist_ok=True)
    with rasterio.open(pan) as p:
        c0, c1 = cols or (0, p.width)
        win = Window(c0, rows[0], c1 - c0, rows[1] - rows[0])
        bounds = rasterio.windows.bounds(win, p.transform)
        prof = p.profile | {"height": win.height, "width": win.width, "transform": rasterio.windows.transform(win, p.transform)}
        with rasterio.open(out / "pan.tif", "w", **prof) as d:
            d.write(p.read(window=win))
    with rasterio.open(ms) as m:
        fw = from_bounds(*bounds, transform=m.transform)
        r0, c0 = math.floor(fw.row_off), math.floor(fw.col_off)  # outward to whole MS pixels
        r1, c1 = math.ceil(fw.row_off + fw.height), math.ceil(fw.col_off + fw.width)
        mw = Window(c0, r0, c1 - c0, r1 - r0).intersection(Window(0, 0, m.width, m.height))
        prof = m.profile | {"height": mw.height, "width": mw.width, "transform": rasterio.windows.transform(mw, m.transform)}
        with rasterio.open(out / "ms.tif", "w", **prof) as d:
            d.write(m.read(window=mw))
    return out / "ms.tif", out / "pan.tif"


def card(name: str, run: Path, weights: Path, title: str, data: list[str], tables: str, extra: list[str]) -> Path:
    from pansharp_cli.learn.weights import load_model

    cfg = json.loads((run / "config.json").read_text())
    params = sum(p.numel() for p in load_model(weights)[0].parameters())
    lines = [f"# Model card: `{name}`", "", title, "", f"Weights: `models/{weights.name}` (safetensors; the metadata "
             "holds the model and training configuration; loading never unpickles).", "",
             "## Data and radiometry", *data,
             "- Bands, in this order: **blue, green, red, NIR** (4 bands). `infer` refuses other band counts "
             "unless a classical `--method` is named; select four bands with `-b`.",
             "- Radiometry: inputs in [0, 1], each file divided by its scale (uint8 → 255, 11-bit uint16 → 2047, "
             "...; see the README).", "",
             "## Training settings", "```", json.dumps(cfg["config"], indent=1), "```",
             f"Physics: {json.dumps(cfg['physics'])}.",
             f"Model: {json.dumps(cfg['model'])}; {params:,} parameters.",
             f"Steps: {cfg['total_steps']} ({cfg['steps_per_epoch']} per epoch); code commit {cfg['git_commit']}; "
             f"torch {cfg['torch']}; device {cfg['device']}."
             + (f" Initialised from {cfg['init']['path']} (sha256 {cfg['init']['sha256'][:16]}…)." if cfg.get("init") else ""),
             "", "## Scores (measured by the command below)", tables, "", *extra, "## Reproduce", "```",
             shlex.join([Path(sys.executable).name, "examples/make_default_model.py", *sys.argv[1:]]), "```",
             "which ran:", "```", *COMMANDS, "```",
             "Training is deterministic for a given seed and thread count on the CPU; scores measured on "
             f"{time.strftime('%Y-%m-%d')} on {os.cpu_count()} CPU cores."]
    path = ROOT / "models" / f"{name}.md"
    text = "\n".join(lines) + "\n"
    # paths relative to the repository (and ../shared/data), not to this machine
    text = text.replace(str(DATA.resolve()), "../shared/data").replace(str(ROOT) + "/", "")
    path.write_text(text)
    return path


def train_or_reuse(run: Path, train_args: list) -> None:
    if (run / "model.safetensors").is_file():
        COMMANDS.append(shlex.join(["pansharp", "train", *map(str, train_args)]) + "   # (reused: already finished)")
    elif (run / "checkpoint.safetensors").is_file():
        COMMANDS.append(shlex.join(["pansharp", "train", *map(str, train_args)]) + "   # (killed, then resumed:)")
        sh("train", "--resume", "--out", run, "-q")
    else:
        sh("train", *train_args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--group", default="pan-tilt")
    ap.add_argument("--ft-epochs", type=int, default=40)
    ap.add_argument("--work", type=Path, default=ROOT / "runs" / "default")
    args = ap.parse_args()
    src, osman = DATA / "spacenet4-subset", DATA / "osman-urban"
    if not src.is_dir() or not osman.is_dir():
        sys.exit(f"{DATA} not found: the shipped models are made from the shared data")
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    base_name, ft_name = f"spacenet4-gdd-{args.group}", f"spacenet4-osman-gdd-{args.group}"
    tiles, run, ft_run = work / f"tiles{args.size}", work / "run", work / "run-osman-ft"
    if not (tiles / "manifest.json").is_file():
        sh("prepare", src, tiles, "--size", args.size, "--split", src / "split.json", "-q")
    else:
        COMMANDS.append(shlex.join(["pansharp", "prepare", str(src), str(tiles), "--size", str(args.size),
                                    "--split", str(src / "split.json"), "-q"]) + "   # (reused)")
    train_or_reuse(run, ["--tiles", tiles, "--loss", "gdd", "--group", args.group, "--epochs", args.epochs,
                         "--seed", 0, "--device", "cpu", "--eval-every", 10, "--out", run, "-q"])
    top = crop_pair(osman / "ms.tif", osman / "pan.tif", (0, 512), work / "osman-top")
    bottom = crop_pair(osman / "ms.tif", osman / "pan.tif", (512, 800), work / "osman-bottom")
    COMMANDS.append(f"# (cropped osman-urban by geotransform: pan rows 0-511 -> {top[1].parent}, 512-799 -> {bottom[1].parent})")
    ft_tiles = work / "osman-top-full"
    sh("prepare", top[0], ft_tiles, "--mode", "full", "--pan", top[1], "--tile-size", 256, "--test-fraction", 0.2,
       "--overwrite", "-q")
    train_or_reuse(ft_run, ["--tiles", ft_tiles, "--init", run, "--loss", "gdd", "--group", args.group,
                            "--epochs", args.ft_epochs, "--seed", 0, "--device", "cpu", "--eval-every", 10,
                            "--out", ft_run, "-q"])
    models = {}
    for name, r in ((base_name, run), (ft_name, ft_run)):
        w = ROOT / "models" / f"{name}.safetensors"
        w.parent.mkdir(exist_ok=True)
        shutil.copyfile(r / "model.safetensors", w)
        models[name] = w
    methods = [(m, ["--method", m]) for m in CLASSICAL] + [(f"**{n}**", ["--model", w, "--device", "cpu"])
                                                           for n, w in models.items()]

    def evaluate(scene_of: dict, tag: str, *extra) -> list[tuple[str, dict]]:
        return [(label, scores(fuse_all(scene_of, work / "eval" / tag / str(i), margs), *extra))
                for i, (label, margs) in enumerate(methods)]

    test = json.loads((tiles / "manifest.json").read_text())["split"]["test"]
    sim = evaluate({k: tiles / k for k in test}, "sim", "--tiles", tiles)
    reduced = {}
    for tag, (ms, pan) in (("whole", (osman / "ms.tif", osman / "pan.tif")), ("bottom", bottom)):
        red = work / f"osman-reduced-{tag}"
        sh("prepare", ms, red, "--mode", "reduced", "--pan", pan, "--test-fraction", 0, "--overwrite", "-q")
        reduced[tag] = evaluate({"osman": next(p for p in red.iterdir() if p.is_dir())}, f"reduced-{tag}")
    full = []
    for i, (label, margs) in enumerate(methods):
        out = work / "eval" / "full" / f"{i}.tif"
        out.parent.mkdir(parents=True, exist_ok=True)
        sh("infer", osman / "ms.tif", "--pan", osman / "pan.tif", "-o", out, *margs, "--overwrite", "-q")
        full.append((label, scores([out])))
    keys = ["psnr", "ergas", "sam", "qnr", "qnr_paper"]
    tables = "\n".join([
        "SpaceNet-4 test split, simulated protocol, mean over 5 tiles (reference: the pan-sharpened product; "
        "SAM in degrees; QNR standard = UIQI blocks, α = β = 1; paper = SSIM, β = 1.5):", "",
        *table(sim, keys), "",
        "`osman-urban` at reduced resolution (`prepare --mode reduced`: Wald's protocol, the original MS as "
        "reference), the whole pair. The default model was fine-tuned (without reference) on the "
        "full-resolution tiles of the top 512 pan rows of this pair, so this row is not held out:", "",
        *table(reduced["whole"], keys), "",
        "`osman-urban` at reduced resolution, **held out**: only the bottom pan rows 512–799, which no "
        "model saw at any scale:", "",
        *table(reduced["bottom"], keys), "",
        "`osman-urban` at full resolution (no reference; QNR alone is weak evidence, see SPEC §8):", "",
        *table(full, ["qnr", "qnr_paper"])])
    base_data = [
        f"- Training: the 10 train tiles of the SpaceNet-4 subset in `../shared/data/spacenet4-subset` "
        "(WorldView-2, Atlanta, 42° off-nadir; the paper's tiles and split), simulated protocol: the "
        f"pan-sharpened product resized to {args.size}×{args.size} as reference, LR-MS = A_SR(reference) "
        f"({args.size // 4}×{args.size // 4}), Gaussian MTF σ = 4 pan px, reflect padding, no noise. The pan as "
        "provided (resized). One pan pixel ≈ " + f"{0.3 * 900 / args.size:.1f} m after the resize.",
        "- The training tiles are 8-bit (the authors clipped SpaceNet's uint16 at 3000 and scaled to 0–254); "
        "on the real 11-bit pair below its SAM is worse than plain interpolation's: prefer the fine-tuned "
        f"`{ft_name}` for real deliveries, or fine-tune on your own scene (`pansharp train --init`)."]
    ft_data = [
        f"- Base: `{base_name}` (SpaceNet-4, simulated, see its card), then fine-tuned **without any reference** "
        f"for {args.ft_epochs} epochs on full-resolution tiles (`prepare --mode full`, 256 px) of the top 512 pan "
        "rows of the real pair `../shared/data/osman-urban` (11-bit uint16, 0.5 m pan, 2 m MS, EPSG:32649; the "
        "MS resampled onto the pan-derived grid by the tool). The bottom rows 512–799 are held out.",
        "- This is the default of `pansharp infer` (no `--model`/`--method`)."]
    b, f = f"**{base_name}**", f"**{ft_name}**"
    held, sim_ = dict(reduced["bottom"]), dict(sim)
    measured = [
        "## What the fine-tuning changed (measured above)",
        f"- `osman-urban`, held-out rows at reduced resolution: ERGAS {held[b]['ergas']:.2f} → {held[f]['ergas']:.2f}, "
        f"SAM {held[b]['sam']:.2f}° → {held[f]['sam']:.2f}°, PSNR {held[b]['psnr']:.2f} → {held[f]['psnr']:.2f} dB "
        "(base → fine-tuned).",
        f"- SpaceNet-4 test split (simulated, 8-bit): PSNR {sim_[b]['psnr']:.2f} → {sim_[f]['psnr']:.2f} dB, "
        f"SAM {sim_[b]['sam']:.2f}° → {sim_[f]['sam']:.2f}°: the fine-tuned model is specialised to the real "
        "11-bit sensor data and is worse on the simulated 8-bit tiles.", ""]
    card(base_name, run, models[base_name], f"PanNet trained without ground truth with GDD + {args.group} "
         "perspective-EI on simulated SpaceNet-4 tiles.", base_data, tables, [])
    path = card(ft_name, ft_run, models[ft_name], f"The default model: `{base_name}` fine-tuned without ground "
                "truth (GDD + EI) on a real 11-bit WorldView-class pair.", ft_data, tables, measured)
    print(path.read_text())


if __name__ == "__main__":
    main()
