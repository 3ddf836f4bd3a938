"""Reduced-resolution evaluation that is not an inverse crime: degrade with one blur, learn with another.

    .venv/bin/python benchmarks/physics_eval.py [--scenes osman-urban,grip-wv2-8band,landsat89-dn,
        landsat8-reflectance,spacenet4] [--mismatch 0.3] [--no-mismatch] [--seed 0]
        [--mismatch-scenes osman-urban] [--crime SCENES] [--balance-scenes SCENES] [--balances 0,0.005,0.02,0.1]
        [--adapt-start WEIGHTS] [--balance-start WEIGHTS]
        [--spacenet-extra] [--work /tmp/pansharp-physics] [--out benchmarks/results] [--name physics_eval]

Wald's protocol with the sensor's MTF (SPEC.md §1): every real pair of ../shared/data is degraded
by `pansharp prepare --mode reduced --sensor S` (S = WV2 for the WorldView-2 pair, whose preset is
known; the toolboxes' `generic` gains 0.3 MS / 0.15 pan for the others), keeping the scene whole
as one tile whose reference is the original MS. The SpaceNet-4 test tiles are simulated at 256 px
with the WV2 preset (`prepare --sensor WV2`) instead of the paper's σ = 4.

Every method then fuses the reduced pair with its **own** physics, never told the degradation:
the classical methods and `--adapt` with the tool's default for a real pair (the reduced files name
no sensor, so the MTF is estimated from the pair, `--sigma auto`'s estimator); the shipped models
as they are. On the --mismatch-scenes `--adapt` is also run told a wrong blur, the degradation's
σ × (1 ± mismatch), and on the --crime scenes told the degradation's own blur (`--sensor S`, the
inverse crime: an upper bound, not a result).
`pansharp score --tiles` gives PSNR, ERGAS, SAM and Q2n against the reference. On the SpaceNet
tiles the adaptation is one `--adapt-shared` run on the 5 test tiles (learning once on all of
them, then fusing each), and only with its own estimate unless --spacenet-extra. Each adaptation
is 1,000 steps: about 3 minutes on the 2-core AMD EPYC (2026-12-25; 10–20 minutes on 2026-12-17).

Every command is printed; finished outputs are reused (delete --work to start over).
Results: OUT/NAME.jsonl and OUT/NAME.md, with the CPU model and ISA.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import DEGRADE, SHIPPED_ALONE, cpu, run, score_files, spacenet_tiles, stamped  # noqa: E402

from pansharp_cli.learn.losses import BALANCE_WEIGHT  # noqa: E402  (the --adapt default)

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
CLASSICAL = ("interp", "brovey", "gs", "hcs")
REAL = ("osman-urban", "grip-wv2-8band", "landsat89-dn", "landsat8-reflectance")
MODELS = {"default model": None, "paper model": ROOT / "models" / "spacenet4-gdd-pan-tilt.safetensors"}
FORMER = ROOT / "models" / "spacenet4-osman-gdd-pan-tilt.safetensors"  # the default until 2026-12-17
METRICS = ("psnr", "ergas", "sam", "q2n")


def methods_for(bands: int, ratio: int, sigma: float, sensor: str, args, extra: bool = True,
                scene: str = "") -> list[tuple[str, list[str]]]:
    """``(label, infer arguments)`` of every method run on a reduced pair; ``extra``: also the
    adaptations told a wrong blur and told the degradation's own."""
    out = [(m, ["--method", m]) for m in CLASSICAL]
    if (bands, ratio) == (4, 4):
        out += [(k, ["--model", str(v)] if v else [*SHIPPED_ALONE]) for k, v in MODELS.items()]  # harness.SHIPPED_ALONE
    start = ["--model", str(args.adapt_start)] if args.adapt_start and (bands, ratio) == (4, 4) else []
    adapt = ["--adapt", "--seed", str(args.seed)]  # the band-balance weight always explicit: it names the cache
    own = ["--adapt-balance", f"{BALANCE_WEIGHT:g}"] + start
    out.append(("--adapt (its own estimate)", adapt + own))
    if not extra:
        return out
    if not args.no_mismatch and scene in args.mismatch_scenes.split(","):
        for f in (1 - args.mismatch, 1 + args.mismatch):
            out.append((f"--adapt --sigma {f * sigma:.3f} (σ_deg × {f:g})", adapt + ["--sigma", f"{f * sigma:.4f}"] + own))
    if scene in args.crime.split(","):
        out.append((f"--adapt --sensor {sensor} (told the degradation: inverse crime)", adapt + ["--sensor", sensor] + own))
    if (bands, ratio) == (4, 4) and FORMER.is_file():
        out.append(("former default (fine-tuned under σ = 4)", ["--model", str(FORMER)]))
    if scene in args.balance_scenes.split(","):  # the band-balance sweep (the default weight: the row above)
        other = ["--model", str(args.balance_start)] if args.balance_start and (bands, ratio) == (4, 4) else start
        named = f" (from `{args.balance_start.name}`)" if other != start else ""
        out += [(f"--adapt --adapt-balance {w:g}{named}", adapt + ["--adapt-balance", f"{w:g}"] + other)
                for w in map(float, args.balances.split(",")) if w != BALANCE_WEIGHT or other != start]
    return out


def cache_tag(margs: list[str], bands: int, ratio: int) -> str:
    """The name of a row's cached output: what its result depends on, the ``infer`` arguments with
    every weights file by its bytes, and the default model's bytes where the row uses it (4 bands
    at ratio 4, no --method or --model: the fuser, or the start of --adapt)."""
    from pansharp_cli.io.fsutil import sha256
    from pansharp_cli.learn.weights import default_model

    weights = [a for a in margs if a.endswith(".safetensors")]
    if "--method" not in margs and "--model" not in margs and (bands, ratio) == (4, 4):
        weights.append(str(default_model()))
    doc = [[a for a in margs if not a.endswith(".safetensors")], [sha256(Path(w)) for w in weights]]
    return hashlib.sha256(json.dumps(doc).encode()).hexdigest()[:12]


def fuse(tile: Path, out: Path, margs: list[str]) -> dict:
    """``infer`` one reduced tile unless done; returns what it said about its MTF and adaptation."""
    meta = out.with_suffix(".json")
    if out.is_file() and meta.is_file():
        return json.loads(meta.read_text())
    stdout, _, secs = run(["infer", str(tile), "-o", str(out), "--overwrite", "-q", "--json", "--device", "cpu",
                           *margs], measure=True)
    import rasterio

    rep = json.loads(stdout)
    with rasterio.open(out) as ds:
        mtf = json.loads(ds.tags().get("PANSHARP_MTF", "null"))
    info = {"seconds": round(secs, 1), "mtf": mtf, "adapt_steps": (rep.get("adapted") or {}).get("steps")}
    meta.write_text(json.dumps(info))
    return info


def degradation(manifest: dict) -> tuple[float, list[float]]:
    """Mean MS σ (pan pixels) of the degradation a prepare folder records, and its MS gains."""
    mtf = manifest["parameters"]["mtf"]
    sig = mtf["ms_sigmas"]
    return sum(sig) / len(sig), mtf.get("ms_gains") or []


def fuse_shared(tiles: Path, keys: list[str], outdir: Path, margs: list[str]) -> list[dict]:
    """``infer --adapt-shared`` on the tiles ``keys`` (one adaptation on all, then each fused)."""
    done = outdir / "done.json"
    if done.is_file():
        return json.loads(done.read_text())
    outdir.mkdir(parents=True, exist_ok=True)
    listing = outdir.parent / f"{outdir.name}.txt"
    listing.write_text("".join(f"{tiles / k}\n" for k in keys))
    _, _, secs = run(["infer", str(listing), "-o", str(outdir), "--overwrite", "-q", "--device", "cpu",
                      *margs, "--adapt-shared"], measure=True)
    infos = [{"seconds": round(secs / len(keys), 1), "mtf": None}] * len(keys)
    done.write_text(json.dumps(infos))
    return infos


def evaluate(scene: str, tiles: Path, keys: list[str], bands: int, ratio: int, sensor: str, work: Path,
             args, extra: bool = True, shared: bool = False) -> list[dict]:
    manifest = json.loads((tiles / "manifest.json").read_text())
    sigma, gains = degradation(manifest)
    rows = []
    for label, margs in methods_for(bands, ratio, sigma, sensor, args, extra, scene):
        if shared and "--adapt" in margs:
            tag = cache_tag(margs, bands, ratio)
            infos = fuse_shared(tiles, keys, work / f"shared_{tag}", margs)
            outs = [work / f"shared_{tag}" / f"{k}.tif" for k in keys]
            label += f", --adapt-shared on the {len(keys)} tiles"
        else:
            outs, infos = [], []
            tag = cache_tag(margs, bands, ratio)
            for key in keys:
                out = work / f"{key}_{tag}.tif"
                infos.append(fuse(tiles / key, out, margs))
                outs.append(out)
        recs = score_files(outs, tiles)
        row = {"scene": scene, "bands": bands, "ratio": ratio, "method": label,
               "degradation": {"sensor": sensor, "ms_gains": gains, "ms_sigma_mean": round(sigma, 4)},
               **{k: sum(r[k] for r in recs) / len(recs) for k in METRICS},
               "learning_mtf": [i.get("mtf") for i in infos][:1],
               "seconds": round(sum(i["seconds"] for i in infos) / len(infos), 1), "tiles": len(keys)}
        rows.append(row)
        print(json.dumps({k: row[k] for k in ("scene", "method", *METRICS, "seconds")}), flush=True)
    return rows


def real_scene(name: str, work: Path, args) -> list[dict]:
    import rasterio

    src = SHARED / name
    ms, pan = src / "ms.tif", src / "pan.tif"
    with rasterio.open(ms) as a:
        bands = a.count
    sensor = DEGRADE.get(name, "generic")
    d = work / name
    d.mkdir(parents=True, exist_ok=True)
    red = d / "reduced"
    if not (red / "manifest.json").is_file():
        run(["prepare", str(ms), str(red), "--mode", "reduced", "--pan", str(pan), "--sensor", sensor,
             "--test-fraction", "0", "--tile-size", "100000", "-q"])
    manifest = json.loads((red / "manifest.json").read_text())
    return evaluate(name, red, list(manifest["tiles"]), bands, manifest["parameters"]["ratio"], sensor, d, args)


def spacenet(work: Path, args) -> list[dict]:
    d = work / "spacenet4"
    tiles = d / "tiles"
    test = spacenet_tiles(tiles, 256)
    return evaluate(f"spacenet4 ({len(test)} test tiles, 256 px)", tiles, test, 4, 4, DEGRADE["spacenet4"], d, args,
                    extra=args.spacenet_extra, shared=True)


def table(rows: list[dict]) -> list[str]:
    lines = ["| scene (degraded with) | method | PSNR | ERGAS | SAM (°) | Q2n | time (s) |", "|---|---|---|---|---|---|---|"]
    for scene in dict.fromkeys(r["scene"] for r in rows):
        group = [r for r in rows if r["scene"] == scene]
        fair = [r for r in group if "inverse crime" not in r["method"]]
        best = {k: (min if k in ("ergas", "sam") else max)(r[k] for r in fair) for k in METRICS}
        deg = group[0]["degradation"]
        label = f"{scene} ({deg['sensor']}, σ {deg['ms_sigma_mean']:.2f})"
        for r in group:
            cells = [(f"**{r[k]:.{3 if k == 'q2n' else 2}f}**" if r[k] == best[k] and r in fair
                      else f"{r[k]:.{3 if k == 'q2n' else 2}f}") for k in METRICS]
            lines.append(f"| {label} | {r['method']} | " + " | ".join(cells) + f" | {r['seconds']:.0f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(REAL + ("spacenet4",)))
    ap.add_argument("--mismatch", type=float, default=0.3, help="relative error of the told sigma (±)")
    ap.add_argument("--no-mismatch", action="store_true", help="skip the runs told a wrong sigma")
    ap.add_argument("--mismatch-scenes", default="osman-urban",
                    help="scenes where --adapt is also told a wrong sigma (each is 2 more adaptations)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--crime", default="",
                    help="scenes where --adapt is also told the degradation's own blur (an upper bound)")
    ap.add_argument("--balance-scenes", default="", help="scenes where the band-balance weights are swept")
    ap.add_argument("--balances", default="0,0.005,0.02,0.1", help="the swept band-balance weights")
    ap.add_argument("--adapt-start", type=Path, default=None,
                    help="weights every --adapt starts from on 4-band ratio-4 scenes (default: the default model, "
                         "as --adapt does)")
    ap.add_argument("--balance-start", type=Path, default=None,
                    help="weights the sweep's adaptations start from on 4-band ratio-4 scenes (default: as --adapt); "
                         "then every weight of --balances is run")
    ap.add_argument("--spacenet-extra", action="store_true",
                    help="also the told-sigma adaptations on each SpaceNet tile (15 more adaptations)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-physics"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--name", default="physics_eval")
    args = ap.parse_args()
    from pansharp_cli.io.fsutil import sha256

    if not SHARED.is_dir():
        sys.exit(f"the real data is not available at {SHARED}; this benchmark needs it")
    args.work.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.scenes.split(","):
        rows += spacenet(args.work, args) if name == "spacenet4" else real_scene(name, args.work, args)
    meta = {"date": time.strftime("%Y-%m-%d"), "cpu": cpu(), "seed": args.seed}
    with open(args.out / f"{args.name}.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps(stamped(r | meta)) + "\n")
    lines = [f"# Reduced resolution, degradation blur ≠ learning blur ({meta['date']}, {meta['cpu']}, seed {args.seed})",
             "", "Reference: the original MS (SpaceNet: the pan-sharpened product). PSNR in dB over [0, 1]; ERGAS "
             "with 100/ratio; SAM in degrees, zero-norm pixels skipped; Q2n on 32×32 blocks of [0, 1] values. "
             "Best of the methods not told the degradation in bold; time is the whole `infer` process. "
             + (f"On the 4-band ratio-4 scenes every `--adapt` starts from `{args.adapt_start.name}` (sha256 "
                f"{sha256(args.adapt_start)[:12]}), not from the default model." if args.adapt_start else
                "On the 4-band ratio-4 scenes `--adapt` starts from the default model."), "",
             *table(rows), "",
             "Command: " + " ".join([Path(sys.executable).name, "benchmarks/physics_eval.py", *sys.argv[1:]])]
    (args.out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
