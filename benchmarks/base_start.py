"""Does a base model learnt on one area of a sensor's scene shorten `--adapt` on another area?

    .venv/bin/python benchmarks/base_start.py [--scenes grip-wv2-8band,landsat8-reflectance,landsat89-dn]
        [--base-steps 1000] [--steps 150,300] [--base-options '{"steps": 150, "lr": 0.0003}' ...]
        [--work /tmp/pansharp-base] [--out benchmarks/results]

Issue 20's lever "fewer steps from a better start" (base models per band count and ratio),
judged where it can be: ../shared/data holds one real pair of each kind (4 bands ×4: osman-urban;
8 bands ×4; 4 and 3 bands ×2), so each scene is cut in two halves along its rows (its columns where
half the rows would leave the test half's reduced pan under one 128-px tile), on the MS grid so
both halves stay aligned. osman-urban is cut at MS row 128 instead (:data:`CUTS`): the default
model learnt on the rows above, so the rows below are ground none of the starts has seen; its
test area's reduced pan is 72×200, so every adaptation on it, the 1,000-step reference included,
learns on 72-px tiles (``--adapt`` clamps its tile to the scene). ``--ship`` ships the three base models of
:data:`BASE_NAMES`; for 4 bands ×4 the default model stays the start (it is the better one there). The base
model learns on the *top* (left) half at full resolution (`learn.adapt.adapt`, from scratch, the
default settings); the *bottom* (right) half is the test area, at reduced resolution under the protocol
of benchmarks/physics_eval.py (degraded with its sensor's MTF by `pansharp prepare --mode
reduced`; `--adapt` learns under its own estimate). On the test area it runs the default
1,000-step adaptation from scratch (the reference quality), then each of `--steps` from scratch
and from the base model (and from the shipped default model where it has the scene's band count and
ratio: what ``--adapt`` starts from for 4 bands ×4), and scores ERGAS and SAM against
the reference. The two halves are
different ground of the same delivery (same sensor, date and light): the easiest case a base
model meets, so a base model that does not help here will not help on another delivery.

Every command is printed; finished outputs are reused (delete --work to start over).
Results: OUT/base_start.jsonl and OUT/base_start.md, with the CPU model and ISA.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import DEGRADE, SHARED, adapt_library, cpu, run, score_files, stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


MIN_SIDE = 128  # the test half's reduced pan must hold one tile of --adapt's default size
# Scenes cut elsewhere than in halves: (along "rows" or "cols", the first MS row or column of the
# test area). The default model learnt on osman-urban's pan rows 0-511 (MS rows 0-127, its card):
# its test area is the rows it never saw, so the default model's start is judged on unseen ground.
CUTS = {"osman-urban": ("rows", 128)}


def halves(name: str, work: Path) -> dict[str, Path]:
    """The scene's two halves as GeoTIFFs with the source's profile, tags and band descriptions,
    made once: ``top``/``bottom`` along the MS rows, or ``left``/``right`` along its columns when
    half the rows would leave the test half's reduced pan under :data:`MIN_SIDE` pixels, or where
    :data:`CUTS` says; the first is the base's area, the second the test area."""
    import rasterio
    from rasterio.windows import Window

    src = SHARED / name
    out = {}
    with rasterio.open(src / "ms.tif") as ms, rasterio.open(src / "pan.tif") as pan:
        ratio = round(pan.height / ms.height)
        along, cut = CUTS.get(name, ("rows" if ms.height // 2 >= MIN_SIDE else "cols", None))
        by_rows = along == "rows"
        n = ms.height if by_rows else ms.width
        cut = n // 2 if cut is None else cut
        names = ("top", "bottom") if by_rows else ("left", "right")
        for part, (r0, r1) in zip(names, ((0, cut), (cut, n))):
            folder = work / name / part
            out["base" if part == names[0] else "test"] = folder
            if (folder / "pan.tif").is_file():
                continue
            folder.mkdir(parents=True, exist_ok=True)
            for ds, a, b, fname in ((ms, r0, r1, "ms.tif"), (pan, r0 * ratio, min(r1 * ratio, pan.height if by_rows
                                                                                   else pan.width), "pan.tif")):
                win = Window(0, a, ds.width, b - a) if by_rows else Window(a, 0, b - a, ds.height)
                prof = ds.profile | ({"height": b - a} if by_rows else {"width": b - a})
                if not ds.transform.is_identity:  # a pair without georeferencing stays so (grids aligned by shape)
                    prof["transform"] = ds.window_transform(win)
                prof.pop("blockxsize", None), prof.pop("blockysize", None), prof.pop("tiled", None)
                nbits = ds.tags(ns="IMAGE_STRUCTURE").get("NBITS")
                if nbits:
                    prof["nbits"] = int(nbits)
                with rasterio.open(folder / fname, "w", **prof) as dst:
                    dst.write(ds.read(window=win))
                    dst.update_tags(**ds.tags())
                    for i in range(ds.count):
                        dst.update_tags(i + 1, **ds.tags(i + 1))
                        if ds.descriptions[i]:
                            dst.set_band_description(i + 1, ds.descriptions[i])
    return out


def base_model(folder: Path, steps: int, out: Path) -> dict:
    """Learn the base model on ``folder``'s full-resolution pair (from scratch), unless done."""
    meta = out.with_suffix(".json")
    if out.is_file() and meta.is_file():
        return json.loads(meta.read_text())
    from pansharp_cli.physics.registration import pair_registered
    from pansharp_cli.learn import adapt
    from pansharp_cli.physics.kernels import MTFSettings

    print(f"$ (in process) adapt {folder} {steps} steps from scratch -> {out}", flush=True)
    pair = pair_registered(folder / "ms.tif", folder / "pan.tif")
    net, info, report = adapt.adapt([pair], MTFSettings(estimate=True), adapt.AdaptOptions(steps=steps, init="scratch"))
    adapt.save(out, net, info, overwrite=True)
    rec = {"steps": report.steps, "seconds": round(report.seconds, 1), "last_loss": report.last_loss}
    meta.write_text(json.dumps(rec))
    return rec


def reduced(folder: Path, name: str) -> Path:
    """The reduced pair of ``folder`` (one tile: the whole half), made once."""
    red = folder / "reduced"
    if not (red / "manifest.json").is_file():
        run(["prepare", str(folder / "ms.tif"), str(red), "--mode", "reduced", "--pan", str(folder / "pan.tif"),
             "--sensor", DEGRADE.get(name, "generic"), "--test-fraction", "0", "--tile-size", "100000", "-q"])
    return red


# Shipped by --ship. Not osman-urban (4 bands ×4): from the default model --adapt learns better
# there than from a base learnt on its other half (results/base_start.md), so it stays the start.
BASE_NAMES = {"grip-wv2-8band": "base-wv2-8band-x4", "landsat8-reflectance": "base-landsat8-4band-x2",
              "landsat89-dn": "base-landsat89-3band-x2"}
BAND_ORDER = {"grip-wv2-8band": "**coastal, blue, green, yellow, red, red edge, NIR1, NIR2** (WorldView-2's order, "
                                "as the file describes it)",
              "landsat8-reflectance": "the 4 bands of `../shared/data/landsat8-reflectance/ms.tif` in its order "
                                      "(not described in the file; the NIR band lies outside the pan's response)",
              "landsat89-dn": "the 3 bands of `../shared/data/landsat89-dn/ms.tif` in its order (red, green, blue "
                              "by the data's README, unverified)"}
SOURCES = {"grip-wv2-8band": "a WorldView-2 test image of a research group, for non-profit research use "
                             "(`../shared/data/README.md`): so are these weights",
           "landsat8-reflectance": "a Landsat-8 scene (USGS Landsat data are distributed without restriction)",
           "landsat89-dn": "a Landsat-8/9 Collection-2 scene from an MIT-licensed repository"}


def ship(name: str, base_file: Path, rows: list[dict], folder: Path, command: str) -> Path:
    """Copy ``name``'s base model into ``folder`` (the shipped models: `--adapt` starts from the
    one of a scene's band count and ratio) with a card made from this run's measurements."""
    import shutil

    from pansharp_cli.learn.weights import load_model

    dest = folder / f"{BASE_NAMES[name]}.safetensors"
    shutil.copyfile(base_file, dest)
    net, info = load_model(dest)
    cfg = net.config
    mine = [r for r in rows if r["scene"] == name]
    base = mine[0]["base"]
    table = ["| start | steps | learning s | ERGAS | SAM (°) | ERGAS vs 1,000 from scratch | SAM vs 1,000 from scratch |",
             "|---|---|---|---|---|---|---|"]
    table += [f"| {r['start']} | {r['steps']} | {r['adapt_seconds']} | {r['ergas']:.3f} | {r['sam']:.3f} | "
              f"{100 * r['ergas_vs_1000']:+.1f} % | {100 * r['sam_vs_1000']:+.1f} % |" for r in mine]
    phys = info.get("physics", {})
    card = f"""# Model card: `{dest.stem}`

A **base model** for `pansharp infer --adapt` on scenes of {cfg.bands} bands at ratio {cfg.ratio}: the
adaptation starts from it instead of from scratch (`learn.adapt.shipped_init` picks the shipped
model of the scene's band count and ratio). Not meant to fuse scenes by itself (`--model` accepts
it, but it learnt on one half of one scene).

Weights: `models/{dest.name}` (safetensors; the metadata holds the configuration, the physics and
what the adaptation did; loading never unpickles).

## Data and learning
- Learnt by `--adapt`'s own learning (GDD + pan-tilt EI, from scratch, {base['steps']} steps of one
  128-px tile, Adam at 1e-3, seed 0; {base['seconds']} s on {mine[0]['cpu']}) on the
  {mine[0]['base_area']} half of `../shared/data/{name}` at full
  resolution, with no reference: `benchmarks/base_start.py` cuts the scene in two halves on its MS grid.
- Source: {SOURCES[name]}.
- Bands, in this order: {BAND_ORDER[name]}.
- Radiometry: the scene's level is normalised (`input_level` {info.get('input_level')}), so any bit depth or
  scale works the same (see the README).
- Physics it learnt under (its own estimate from the pair, `--sigma auto`): {json.dumps(phys.get('mtf'))};
  SRF ({phys.get('srf_mode')}) {[round(v, 4) for v in phys.get('srf', [])]}.
- Model: {json.dumps(cfg.to_dict())}; {sum(p.numel() for p in net.parameters()):,} parameters.

## What it buys (measured by the command below, {mine[0]['date']})
On the *other* half of the scene at reduced resolution (degraded with its sensor's MTF; `--adapt`
learns under its own estimate, never told the degradation), ERGAS and SAM against the reference:

{chr(10).join(table)}

## Limits
- One scene of this kind exists in `../shared/data`: the test half is other ground of the same
  delivery (same sensor, date and light), the easiest case for a base model. On another sensor
  with this band count, or another season, the adaptation still learns from the scene itself;
  how much this start helps there is not measured.
- Band order matters: a scene whose bands come in another order starts from a model that
  expects this one.

## Reproduce
```
{command}
```
"""
    dest.with_suffix(".md").write_text(card)
    print(f"shipped {dest} and its card", flush=True)
    return dest


def default_start(base_file: Path) -> Path | None:
    """The shipped default model when it has the band count and ratio of ``base_file``'s model."""
    from pansharp_cli.learn.weights import default_model, load_model

    ref, _ = load_model(base_file)
    path = default_model()
    net, _ = load_model(path)
    same = (net.config.bands, net.config.ratio) == (ref.config.bands, ref.config.ratio)
    return path if same else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default="osman-urban,grip-wv2-8band,landsat8-reflectance,landsat89-dn")
    ap.add_argument("--base-steps", type=int, default=1000)
    ap.add_argument("--steps", default="150,300")
    ap.add_argument("--base-options", nargs="*", default=[], metavar="JSON",
                    help='more runs from the base model, as AdaptOptions fields: \'{"steps": 150, "lr": 0.0003}\'')
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-base"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--ship", type=Path, default=None, metavar="DIR",
                    help="copy each scene's base model into DIR (models/) with a card made from this run")
    args = ap.parse_args()
    if not SHARED.is_dir():
        sys.exit(f"{SHARED} not found: the benchmark runs on the shared data")
    rows = []
    for name in args.scenes.split(","):
        parts = halves(name, args.work)
        base_file = args.work / name / "base.safetensors"
        base = base_model(parts["base"], args.base_steps, base_file)
        red = reduced(parts["test"], name)
        key = next(iter(json.loads((red / "manifest.json").read_text())["tiles"]))
        configs = [("scratch", {"steps": 1000})] + [
            (start, {"steps": int(n)}) for n in args.steps.split(",") for start in ("scratch", "base")
            if (start, int(n)) != ("scratch", 1000)] + [("base", json.loads(x)) for x in args.base_options]
        default = default_start(base_file)
        if default is not None:
            configs += [("default", {"steps": int(n)}) for n in args.steps.split(",")]
        ref = None
        for start, extra in configs:
            fields = extra | {"init": {"scratch": "scratch", "default": str(default)}.get(start, str(base_file))}
            steps = fields["steps"]
            tag = "_".join(f"{k}{v}" for k, v in extra.items() if k != "steps")
            out = args.work / name / f"{start}_{steps}{'_' + tag if tag else ''}.tif"
            info = adapt_library(red / key, out, fields)
            rec = score_files([out], red)[0]
            if ref is None:
                ref = rec
            row = {"scene": name, "start": start + (f" ({tag})" if tag else ""), "options": extra, **info, "ergas": rec["ergas"], "sam": rec["sam"],
                   "ergas_vs_1000": rec["ergas"] / ref["ergas"] - 1, "sam_vs_1000": rec["sam"] / ref["sam"] - 1,
                   "base": base, "base_area": parts["base"].name, "cpu": cpu(), "threads": os.environ.get("OMP_NUM_THREADS", str(os.cpu_count())),
                   "date": time.strftime("%Y-%m-%d")}
            rows.append(row)
            print(json.dumps({k: row[k] for k in ("scene", "start", "steps", "adapt_seconds", "ergas", "sam",
                                                  "ergas_vs_1000", "sam_vs_1000")}), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "base_start.jsonl").write_text("".join(json.dumps(stamped(r)) + "\n" for r in rows))
    lines = [f"# A base model's start for `--adapt` ({rows[0]['date']}, {rows[0]['cpu']}, {rows[0]['threads']} threads)", "",
             "Made by `" + shlex.join(["python", "benchmarks/base_start.py", *sys.argv[1:]]) + "` (its docstring: the "
             "protocol). Base: learnt on the top (left) half at full resolution; test: the other half at reduced "
             "resolution, degradation blur ≠ learning blur. vs 1,000: relative to 1,000 steps from scratch on the "
             "test half. default: from the shipped default model (where it has the scene's band count and ratio: "
             "4 bands ×4). osman-urban is cut at MS row 128, below the rows the default model learnt on; its test "
             "area learns on 72-px tiles (its reduced pan is 72×200).", "",
             "| scene | start | steps | learning s | ERGAS | SAM° | ERGAS vs 1,000 | SAM vs 1,000 |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['start']} | {r['steps']} | {r['adapt_seconds']} | {r['ergas']:.3f} | "
                     f"{r['sam']:.3f} | {100 * r['ergas_vs_1000']:+.1f} % | {100 * r['sam_vs_1000']:+.1f} % |")
    bases = {r["scene"]: r["base"] for r in rows}
    lines += ["", "Base models: " + "; ".join(f"{s} {b['steps']} steps in {b['seconds']} s" for s, b in bases.items())]
    (args.out / "base_start.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if args.ship is not None:
        for name in (n for n in args.scenes.split(",") if n in BASE_NAMES):
            ship(name, args.work / name / "base.safetensors", rows, args.ship,
                 shlex.join(["python", "benchmarks/base_start.py", *sys.argv[1:]]))


if __name__ == "__main__":
    main()
