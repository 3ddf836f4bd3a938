"""Every classical method on every real pair at reduced resolution under three degradations: pansharp's
at the center phase, pansharp's at the toolboxes' phase, and the toolboxes' Wald protocol (issue 33).

    .venv/bin/python benchmarks/classical_reduced.py [--work /tmp/pansharp-classical] [--out benchmarks/results]
        [--learned osman-urban] [--learned-variants toolbox-protocol] [--adapt-steps 1000] [--spacenet]

Wald's protocol as `benchmarks/physics_eval.py` runs it: each real pair of ../shared/data degraded
whole by `pansharp prepare --mode reduced --sensor S` (S = WV2 for the WorldView-2 pair, the
toolboxes' `generic` gains 0.3 / 0.15 for the others), three ways: `--lr-phase center`
(pansharp's own decimation: each band's and the pan's Gaussian MTF), `--lr-phase toolbox` (the
same, the MS sampled at pixel r/2 of each block, where the toolboxes' datasets put it) and
`--protocol toolbox` (the toolboxes' Wald protocol: 41-tap MTF-matched Gaussians, the MS at r/2,
the pan reduced by an anti-aliased bicubic without its MTF; `pipelines/prepare.py`). Each
method then fuses the reduced pair with its **own** MTF, never told the degradation (the reduced
files name no sensor: the estimate from the pair), and `pansharp score --tiles` scores it against
the original MS. `--learned SCENES` also runs, on those scenes and `--learned-variants`, the
shipped model (`infer --method model`; it refuses scenes other than 4-band ratio 4, and the
refusal is printed) infer's default there (no method: 300 steps of learning on the mtf-glp-hpm base), `--adapt` at its
defaults (1,000 steps: about 200 s a scene on 2 cores), and
for each other count of `--adapt-steps` `--adapt --adapt-steps N` (300: about a minute of learning). Every command is printed; outputs are reused (delete --work to start over).
`--spacenet` adds the SpaceNet-4 test tiles of the paper's split, simulated (`spacenet_rows`).
Results: OUT/classical_reduced.{jsonl,md}, with the commit, the CPU and the command.

`--band-errors SCENE-DEGRADATION,...` instead breaks down, band by band, the outputs a run left in
--work for those rows (made by nothing new): each band's ERGAS term, its RMSE over the reference
band's mean (%), and the ratio of the fused band's standard deviation to the reference's (above 1:
more detail than the reference holds), over the pixels valid in both. Results:
OUT/classical_band_errors.{jsonl,md}, each row with the commit its output was made at (`timed_at`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import SHIPPED_ALONE, commit, cpu, run, stamped, write  # noqa: E402

from pansharp_cli.choices import METHODS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
REAL = ("osman-urban", "grip-wv2-8band", "landsat89-dn", "landsat8-reflectance")
DEGRADE = {"grip-wv2-8band": "WV2"}  # else generic
VARIANTS = {"center": ["--lr-phase", "center"], "toolbox": ["--lr-phase", "toolbox"],
            "toolbox-protocol": ["--protocol", "toolbox"]}  # the degradations (docstring)
SHIPPED = "shipped model"  # `--method model`: the shipped model (the default on simulated tiles)
DEFAULT = "default (learns on mtf-glp-hpm, 300 steps; nominal sharpness)"  # `infer` without a method on a real pair
DEFAULT_PAN = "default with --sharpness pan (before 2026-12-25)"  # the default as it was: all the pan's detail
# output names (the shipped model's: its old row name; the learnt runs at nominal sharpness: new names,
# beside the outputs of the runs before it, which were what --sharpness pan makes)
SLUGS = {SHIPPED: "default-model", DEFAULT: "default-hpm-300-nominal", DEFAULT_PAN: "default-hpm-300",
         "--adapt": "adapt-nominal"}
# The strongest classical methods also taken, after the fact, to the nominal MTF by the rule a learnt
# default follows (physics/sharpness.py), so that the table shows what that rule alone is worth.
POST_HOC = ("mtf-glp-hpm", "mtf-glp-fs", "bdsd-pc", "awlp")


def slug(method: str) -> str:
    """The name of a method's outputs in --work."""
    if method in SLUGS:
        return SLUGS[method]
    name = method.replace("--", "").strip().replace(" ", "-")
    return f"{name}-nominal" if method.startswith("--adapt ") else name


def post_hoc_label(method: str) -> str:
    return f"{method}, taken to the nominal MTF after the fact"


def to_nominal_file(src: Path, dst: Path) -> bool:
    """``src`` (an output of ``infer``) with each band blurred to the nominal MTF by the rule of
    ``--sharpness nominal`` (:func:`physics.sharpness.excess_sigmas` of the MTF its tags record,
    an estimate's, against the generic 0.3, at the phase the content of the pair it names gives:
    :func:`physics.sharpness.content_scale`), written at ``dst``; False (nothing written) when that
    rule leaves it as it is or it holds nodata."""
    import numpy as np
    import rasterio
    import torch

    from pansharp_cli.physics import sharpness
    from pansharp_cli.physics.kernels import MTF
    from pansharp_cli.physics.mtf_estimate import GENERIC_MS_GAIN
    from pansharp_cli.physics.registration import pair_registered

    with rasterio.open(src) as ds:
        profile, tags, data = ds.profile, ds.tags(), ds.read(masked=True)
    d = json.loads(tags["PANSHARP_MTF"])
    if d.get("gains") is None or np.ma.getmaskarray(data).any():
        return False
    mtf = MTF(ratio=d["ratio"], gains=tuple(d["gains"]), pan_gain=d["pan_gain"],
              nominal_gain=d.get("nominal_gain") or GENERIC_MS_GAIN)
    scale = sharpness.content_scale(pair_registered(tags["PANSHARP_MS"], tags["PANSHARP_PAN"]))
    excess = sharpness.excess_sigmas(mtf, data.shape[0], scale)
    if excess is None:
        return False
    x = torch.from_numpy(np.asarray(data.data, dtype=np.float64))[None]
    y = sharpness.to_nominal(x, excess)[0].numpy()
    if np.issubdtype(np.dtype(profile["dtype"]), np.integer):
        info = np.iinfo(profile["dtype"])
        y = np.clip(np.round(y), info.min, info.max)
    with rasterio.open(dst, "w", **profile) as out:
        out.write(y.astype(profile["dtype"]))
        out.update_tags(**tags, PANSHARP_POST_HOC=json.dumps({"from": src.name, "excess_sigmas": list(excess),
                                                              "content_scale": scale}))
    return True


def timed(out: Path, seconds: float) -> None:
    """Record beside ``out`` how long making it took, and at which commit (a rerun reuses both)."""
    Path(f"{out}.timing.json").write_text(json.dumps({"seconds": round(seconds, 1), "commit": commit()}))


def timing(out: Path) -> tuple[float | None, str | None]:
    """What :func:`timed` recorded beside ``out`` (None, None: nothing recorded)."""
    f = Path(f"{out}.timing.json")
    if not f.is_file():
        return None, None
    d = json.loads(f.read_text())
    return d["seconds"], d["commit"]


def spacenet_rows(args) -> list[dict]:
    """The SpaceNet-4 test tiles of the paper's split, simulated at 256 pan pixels with WV2's MTF
    (`prepare --sensor WV2`; the reference: the pan-sharpened product): every classical method on
    each tile, the shipped model (`infer`'s default on simulated tiles) and `--adapt --adapt-shared`
    (one adaptation on the test tiles, each `--adapt-steps`); metrics: the mean over the tiles."""
    src = SHARED / "spacenet4-subset"
    if not (src / "split.json").is_file():
        print(f"skipped spacenet4: {src} not found")
        return []
    tiles = args.work / "spacenet4-simulated"
    if not (tiles / "manifest.json").is_file():
        run(["prepare", str(src), str(tiles), "--split", str(src / "split.json"), "--size", "256", "--sensor", "WV2",
             "-q"])
    keys = json.loads((tiles / "manifest.json").read_text())["split"]["test"]
    scene = f"spacenet4 ({len(keys)} test tiles, 256 px, simulated)"
    runs = [(m, ["--method", m]) for m in METHODS] + [(SHIPPED + " (the default here)", [])]
    runs += [("--adapt" if n == 1000 else f"--adapt --adapt-steps {n}",
              ["--adapt", "--adapt-shared"] + ([] if n == 1000 else ["--adapt-steps", str(n)]))
             for n in map(int, args.adapt_steps.split(","))]
    rows = []
    for method, margs in runs:
        folder = args.work / f"spacenet4-{slug(method.replace(' (the default here)', ''))}"
        if timing(folder / "done")[0] is None:  # not made yet (timed() records it as done.timing.json)
            folder.mkdir(parents=True, exist_ok=True)
            t = time.perf_counter()
            if "--adapt-shared" in margs:  # one learning on every test tile, then each fused
                listing = args.work / f"{folder.name}.txt"
                listing.write_text("".join(f"{tiles / k}\n" for k in keys))
                run(["infer", str(listing), "-o", str(folder), *margs, "--overwrite", "-q", "--device", "cpu"])
            else:
                for k in keys:
                    run(["infer", str(tiles / k), "-o", str(folder / f"{k}.tif"), *margs, "--overwrite", "-q",
                         "--device", "cpu"])
            timed(folder / "done", time.perf_counter() - t)
        secs, at = timing(folder / "done")
        recs = [json.loads(x) for x in run(["score", *(str(folder / f"{k}.tif") for k in keys), "--tiles", str(tiles),
                                            "--format", "json"])[0].splitlines()]
        rows.append({"scene": scene, "degraded_with": "WV2", "degradation": "simulated", "method": method,
                     **{m: round(sum(r[m] for r in recs) / len(recs), 4) for m in ("psnr", "ergas", "sam", "q2n")},
                     "seconds": secs, "timed_at": at})
    return rows


def band_errors(args, rows: list[str]) -> None:
    """The per-band breakdown of the outputs in ``args.work`` for ``rows`` (module docstring)."""
    import numpy as np
    import rasterio

    out_rows = []
    for row in rows:
        tiles = args.work / row
        if not (tiles / "manifest.json").is_file():
            sys.exit(f"{tiles}: no prepared tiles (run this script without --band-errors first)")
        key = next(iter(json.loads((tiles / "manifest.json").read_text())["tiles"]))
        with rasterio.open(tiles / key / "ref.tif") as ds:  # both in [0, 1] units: over each one's PANSHARP_SCALE
            ref = ds.read(masked=True).astype(np.float64) / float(ds.tags().get("PANSHARP_SCALE", 1))
        longer = [d.name for d in args.work.iterdir() if d.is_dir() and d.name.startswith(f"{row}-")]
        for out in sorted(args.work.glob(f"{row}-*.tif")):
            if any(out.stem.startswith(f"{d}-") for d in longer):
                continue  # another row's (landsat8-reflectance-toolbox-protocol-… beside …-toolbox-…)
            with rasterio.open(out) as ds:
                fused = ds.read(masked=True).astype(np.float64) / float(ds.tags().get("PANSHARP_SCALE", 1))
            ok = ~(np.ma.getmaskarray(ref).any(0) | np.ma.getmaskarray(fused).any(0))
            r, f = ref.data[:, ok], fused.data[:, ok]
            rel = np.sqrt(((f - r) ** 2).mean(1)) / r.mean(1)
            out_rows.append({"row": row, "output": out.name, "method": out.stem[len(row) + 1:],
                             "rel_rmse_pct": [round(100 * float(x), 2) for x in rel],
                             "std_ratio": [round(float(x), 3) for x in f.std(1) / r.std(1)],
                             "pixels": int(ok.sum()), "timed_at": timing(out)[1]})
    stamp = stamped({})
    lines = [f"# Band by band: the outputs of classical_reduced ({stamp['date']}, {stamp['cpu']})", "",
             f"Command: `{stamp['command']}` (protocol in the script's docstring), reading the outputs a run of "
             "the script left in its --work (each row's `timed_at` in the jsonl: the commit that made it). Per band: "
             "RMSE over the reference band's mean (%, the band's ERGAS term) and the fused band's standard deviation "
             "over the reference's.", "", "| row | method | RMSE / mean (%) per band | std ratio per band |",
             "|---|---|---|---|"]
    lines += [f"| {r['row']} | {r['method']} | {' / '.join(f'{x:.2f}' for x in r['rel_rmse_pct'])} | "
              f"{' / '.join(f'{x:.3f}' for x in r['std_ratio'])} |" for r in out_rows]
    write(args.out, "classical_band_errors", out_rows, lines)
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-classical"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--learned", default="", help="scenes where the default model and --adapt run too (comma-separated)")
    ap.add_argument("--learned-variants", default="toolbox-protocol", help="their degradations (comma-separated)")
    ap.add_argument("--adapt-steps", default="1000", help="--adapt's step counts (comma-separated; 1000: its default)")
    ap.add_argument("--spacenet", action="store_true", help="also the SpaceNet-4 test tiles, simulated (docstring)")
    ap.add_argument("--band-errors", default="", help="SCENE-DEGRADATION rows whose outputs to break down by band")
    args = ap.parse_args()
    if args.band_errors:
        band_errors(args, args.band_errors.split(","))
        return
    learned = {s for s in args.learned.split(",") if s}
    learned_variants = {v for v in args.learned_variants.split(",") if v}
    rows = []
    args.work.mkdir(parents=True, exist_ok=True)
    for scene in REAL:
        src = SHARED / scene
        if not (src / "ms.tif").is_file():
            print(f"skipped {scene}: {src} not found")
            continue
        sensor = DEGRADE.get(scene, "generic")
        for phase, how in VARIANTS.items():
            tiles = args.work / f"{scene}-{phase}"
            if not (tiles / "manifest.json").is_file():
                run(["prepare", str(src / "ms.tif"), str(tiles), "--mode", "reduced", "--pan", str(src / "pan.tif"),
                     "--sensor", sensor, *how, "--test-fraction", "0", "--tile-size", "100000", "-q"])
            key = next(iter(json.loads((tiles / "manifest.json").read_text())["tiles"]))
            runs = [(m, ["--method", m]) for m in METHODS]
            if scene in learned and phase in learned_variants:
                runs.append((SHIPPED, [*SHIPPED_ALONE]))
                runs.append((DEFAULT, []))  # infer's default on a real pair: 300 steps on the mtf-glp-hpm base
                runs.append((DEFAULT_PAN, ["--sharpness", "pan"]))
                for n in map(int, args.adapt_steps.split(",")):
                    runs.append(("--adapt", ["--adapt"]) if n == 1000 else
                                (f"--adapt --adapt-steps {n}", ["--adapt", "--adapt-steps", str(n)]))
            for method, margs in runs:
                out = args.work / f"{scene}-{phase}-{slug(method)}.tif"
                if not out.is_file():
                    t = time.perf_counter()
                    if run(["infer", str(tiles / key), "-o", str(out), *margs, "-q", "--device", "cpu"],
                           refusal="the shipped default model" if method == SHIPPED else None)[0] is None:
                        continue  # the shipped model takes 4-band ratio-4 pairs only
                    timed(out, time.perf_counter() - t)
                secs, at = timing(out)
                rec = json.loads(run(["score", str(out), "--tiles", str(tiles), "--format", "json"])[0].splitlines()[0])
                rows.append({"scene": scene, "degraded_with": sensor, "degradation": phase, "method": method,
                             **{k: round(rec[k], 4) for k in ("psnr", "ergas", "sam", "q2n") if k in rec},
                             "seconds": secs, "timed_at": at})
            if scene in learned and phase in learned_variants:
                for method in POST_HOC:
                    out = args.work / f"{scene}-{phase}-{slug(method)}.tif"
                    post = args.work / f"{scene}-{phase}-{slug(method)}-post-hoc-nominal.tif"
                    if not post.is_file() and not to_nominal_file(out, post):
                        continue  # the rule leaves it as it is: its row above is the same
                    rec = json.loads(run(["score", str(post), "--tiles", str(tiles), "--format", "json"])[0]
                                     .splitlines()[0])
                    rows.append({"scene": scene, "degraded_with": sensor, "degradation": phase,
                                 "method": post_hoc_label(method),
                                 **{k: round(rec[k], 4) for k in ("psnr", "ergas", "sam", "q2n") if k in rec},
                                 "seconds": None, "timed_at": timing(out)[1]})
    if args.spacenet:
        rows += spacenet_rows(args)
    machine, at = cpu(), commit()
    command = "python benchmarks/classical_reduced.py " + " ".join(sys.argv[1:])
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "classical_reduced.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps(stamped({**r, "cpu": machine, "commit": at, "date": date.today().isoformat(),
                                        "command": command})) + "\n")
    lines = [f"# The classical methods at reduced resolution ({date.today().isoformat()}, {machine}, commit {at})", "",
             f"Command: `{command.strip()}` (protocol in its docstring). Reference: the "
             "original MS. PSNR in dB over [0, 1]; ERGAS with 100/ratio; SAM in degrees, zero-norm pixels skipped; Q2n "
             "on 32×32 blocks. Each method under its own MTF estimate; best of each scene and phase in bold; time: "
             "the `infer` process (learning included), as recorded when its output was made (the jsonl's `timed_at`: "
             "the commit it ran at; blank: not recorded).", "",
             "| scene (degraded with) | degradation | method | PSNR | ERGAS | SAM (°) | Q2n | time (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for scene, phase in dict.fromkeys((r["scene"], r["degradation"]) for r in rows):
        sel = [r for r in rows if r["scene"] == scene and r["degradation"] == phase]
        best = {k: (max if k in ("psnr", "q2n") else min)(r[k] for r in sel) for k in ("psnr", "ergas", "sam", "q2n")}
        for r in sel:
            cell = lambda k, f: (f"**{r[k]:{f}}**" if r[k] == best[k] else f"{r[k]:{f}}")  # noqa: E731
            lines.append(f"| {scene} ({r['degraded_with']}) | {phase} | {r['method']} | {cell('psnr', '.2f')} | "
                         f"{cell('ergas', '.3f')} | {cell('sam', '.3f')} | {cell('q2n', '.3f')} | "
                         f"{r['seconds'] if r['seconds'] is not None else ''} |")
    (args.out / "classical_reduced.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
