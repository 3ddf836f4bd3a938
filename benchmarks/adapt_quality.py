"""How `infer --adapt` compares with the classical methods and the shipped default, on every real scene.

    .venv/bin/python benchmarks/adapt_quality.py [--scenes osman-urban,grip-wv2-8band,landsat89-dn,
        landsat8-reflectance,spacenet4] [--adapt-steps N] [--seed 0] [--work /tmp/pansharp-adapt]
        [--adapt-balance W] [--out benchmarks/results] [--name adapt_quality]

For each real pair in ../shared/data, with the tool's own commands (each is printed):

* **Reduced resolution** (Wald's protocol): `pansharp prepare MS OUT --mode reduced` keeps the
  scene whole as one tile (the MS becomes the reference, the LR-MS is A_SR(MS), the pan is
  degraded by its MTF); every method fuses that tile, `--adapt` learning on the reduced pair
  itself (legitimate: adaptation never sees the reference); `pansharp score --tiles` gives
  PSNR, ERGAS and SAM.
* **Full resolution**: every method fuses the real pair; `pansharp score` gives the QNR family
  (no reference exists).
* **SpaceNet-4 test tiles**: `prepare` simulates the paper's protocol at 256 px on the authors'
  split; each method fuses each of the 5 test tiles (adapting on the tile's own LR-MS and pan);
  the scores are means over the tiles.

Each `--adapt` run is timed and its peak resident memory taken (ru_maxrss of the infer
process, which also fuses). Finished outputs are reused (delete `--work` to start over).
Results: OUT/NAME.jsonl, OUT/NAME.md and the adaptations' loss curves, OUT/NAME_curves.png.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import MEASURE, PANSHARP, cpus, run  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
CLASSICAL = ("interp", "brovey", "gs", "hcs")
REAL = ("osman-urban", "grip-wv2-8band", "landsat89-dn", "landsat8-reflectance")


def methods_for(bands: int, ratio: int) -> list[str]:
    return list(CLASSICAL) + (["default"] if (bands, ratio) == (4, 4) else []) + ["adapt"]


def fuse(src: list[str], out: Path, method: str, args) -> dict:
    """Fuse with one method unless ``out`` exists; returns the adaptation's measurements."""
    meta = out.with_suffix(".json")
    if out.is_file() and meta.is_file():
        return json.loads(meta.read_text())
    cmd = ["infer", *src, "-o", str(out), "--overwrite", "-q", "--json", "--device", "cpu"]
    if method == "adapt":
        cmd += ["--adapt", "--seed", str(args.seed)] + (["--adapt-steps", str(args.adapt_steps)] if args.adapt_steps else [])
        cmd += ["--adapt-balance", str(args.adapt_balance)] if args.adapt_balance is not None else []
    elif method != "default":
        cmd += ["--method", method]
    stdout, rss, secs = run(cmd, measure=method == "adapt")
    rep = json.loads(stdout)
    info = {"peak_rss_mb": round(rss, 1), "seconds": round(secs, 1),
            "adapt": {k: rep["adapted"][k] for k in ("steps", "seconds", "first_loss", "last_loss", "init", "tiles",
                                                     "tile", "curve", "curve_every")}} if method == "adapt" else {}
    meta.write_text(json.dumps(info))
    return info


def score(paths: list[Path], extra: list[str]) -> list[dict]:
    stdout, _, _ = run(["score", *map(str, paths), "--format", "json", *extra])
    return [json.loads(x) for x in stdout.splitlines()]


def real_scene(name: str, work: Path, args) -> list[dict]:
    import rasterio

    src = SHARED / name
    ms, pan = src / "ms.tif", src / "pan.tif"
    with rasterio.open(ms) as a:
        bands = a.count
    d = work / name
    d.mkdir(parents=True, exist_ok=True)
    red = d / "reduced"
    if not (red / "manifest.json").is_file():
        run(["prepare", str(ms), str(red), "--mode", "reduced", "--pan", str(pan), "--test-fraction", "0",
             "--tile-size", "100000", "-q"])
    manifest = json.loads((red / "manifest.json").read_text())
    ratio = manifest["parameters"]["ratio"]
    tile = red / next(iter(manifest["tiles"]))
    rows = []
    for method in methods_for(bands, ratio):
        r_info = fuse([str(tile)], d / f"reduced_{method}.tif", method, args)
        f_info = fuse([str(ms), "--pan", str(pan)], d / f"full_{method}.tif", method, args)
        rec_r = score([d / f"reduced_{method}.tif"], ["--tiles", str(red)])[0]
        rec_f = score([d / f"full_{method}.tif"], [])[0]
        rows.append({"scene": name, "bands": bands, "ratio": ratio, "method": method,
                     **{k: rec_r.get(k) for k in ("psnr", "ergas", "sam", "ssim", "q")},
                     "qnr": rec_f.get("qnr"), "qnr_paper": rec_f.get("qnr_paper"),
                     "reduced_adapt": r_info or None, "full_adapt": f_info or None})
        print(rows[-1], flush=True)
    return rows


def spacenet(work: Path, args) -> list[dict]:
    src = SHARED / "spacenet4-subset"
    tiles = work / "spacenet4" / "tiles"
    tiles.parent.mkdir(parents=True, exist_ok=True)
    if not (tiles / "manifest.json").is_file():
        run(["prepare", str(src), str(tiles), "--split", str(src / "split.json"), "--size", "256", "-q"])
    test = json.loads((tiles / "manifest.json").read_text())["split"]["test"]
    rows = []
    for method in methods_for(4, 4):
        outs, infos = [], []
        for key in test:
            out = work / "spacenet4" / f"{key}_{method}.tif"
            infos.append(fuse([str(tiles / key)], out, method, args))
            outs.append(out)
        recs = score(outs, ["--tiles", str(tiles)])
        mean = lambda k: sum(r[k] for r in recs) / len(recs)  # noqa: E731
        adapt = None
        if method == "adapt":
            adapt = {"seconds": round(sum(i["adapt"]["seconds"] for i in infos) / len(infos), 1),
                     "peak_rss_mb": max(i["peak_rss_mb"] for i in infos), "steps": infos[0]["adapt"]["steps"],
                     "init": infos[0]["adapt"]["init"], "curves": [i["adapt"]["curve"] for i in infos],
                     "curve_every": infos[0]["adapt"]["curve_every"]}
        rows.append({"scene": f"spacenet4 ({len(test)} test tiles, 256 px, simulated)", "bands": 4, "ratio": 4,
                     "method": method, **{k: mean(k) for k in ("psnr", "ergas", "sam", "ssim", "q", "qnr", "qnr_paper")},
                     "reduced_adapt": adapt, "full_adapt": None})
        print(rows[-1], flush=True)
    return rows


def table(rows: list[dict]) -> list[str]:
    lines = ["| scene | method | PSNR | ERGAS | SAM (°) | QNR (full res.) | adapt: time (s), peak RSS (MB) |",
             "|---|---|---|---|---|---|---|"]
    for scene in dict.fromkeys(r["scene"] for r in rows):
        group = [r for r in rows if r["scene"] == scene]
        best_e = min(r["ergas"] for r in group)
        best_s = min(r["sam"] for r in group)
        for r in group:
            e = f"**{r['ergas']:.2f}**" if r["ergas"] == best_e else f"{r['ergas']:.2f}"
            s = f"**{r['sam']:.2f}**" if r["sam"] == best_s else f"{r['sam']:.2f}"
            a = r["reduced_adapt"]
            cost = ""
            if a:
                cost = f"reduced {a['seconds']:.0f}, {a['peak_rss_mb']:.0f}"
                if r["full_adapt"]:
                    cost += f"; full {r['full_adapt']['seconds']:.0f}, {r['full_adapt']['peak_rss_mb']:.0f}"
            name = "default model" if r["method"] == "default" else ("--adapt" if r["method"] == "adapt" else r["method"])
            qnr = "–" if r.get("qnr") is None else f"{r['qnr']:.3f}"
            lines.append(f"| {scene} | {name} | {r['psnr']:.2f} | {e} | {s} | {qnr} | {cost} |")
    return lines


def plot_curves(rows: list[dict], png: Path) -> None:
    """One panel per scene: the adaptation's loss (block means) against the step, reduced and
    full resolution (SpaceNet: one curve per test tile)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in rows if r["method"] == "adapt"]
    if not runs:
        return
    fig, axes = plt.subplots(1, len(runs), figsize=(4 * len(runs), 3.2), squeeze=False)
    for ax, r in zip(axes[0], runs, strict=True):
        for label, a in (("reduced", r["reduced_adapt"]), ("full", r["full_adapt"])):
            if not a:
                continue
            curves = a.get("curves") or [a["adapt"]["curve"]]
            every = a.get("curve_every") or a["adapt"]["curve_every"]
            for k, c in enumerate(curves):
                ax.plot([every * (i + 0.5) for i in range(len(c))], c, lw=1,
                        color="C0" if label == "reduced" else "C1", label=label if k == 0 else None)
        ax.set_yscale("log")
        ax.set_title(r["scene"].split(" (")[0], fontsize=9)
        ax.set_xlabel("step")
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("loss (GDD + EI + balance)")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(REAL + ("spacenet4",)))
    ap.add_argument("--adapt-steps", type=int, default=None, help="default: the tool's default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--adapt-balance", type=float, default=None, help="default: the tool's default")
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-adapt"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--name", default="adapt_quality", help="results file names")
    args = ap.parse_args()
    if not SHARED.is_dir():
        sys.exit(f"the real data is not available at {SHARED}; this benchmark needs it")
    args.work.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.scenes.split(","):
        rows += spacenet(args.work, args) if name == "spacenet4" else real_scene(name, args.work, args)
    meta = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {cpus()} CPUs",
            "adapt_steps": args.adapt_steps or "default", "seed": args.seed,
            "adapt_balance": "default" if args.adapt_balance is None else args.adapt_balance}
    with open(args.out / f"{args.name}.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps(r | meta) + "\n")
    lines = [f"`infer --adapt` against the other methods, {meta['machine']}, {meta['date']}, seed {args.seed}, "
             f"adaptation steps: {meta['adapt_steps']}, band balance: {meta['adapt_balance']}. PSNR, ERGAS and SAM at reduced resolution (Wald: the MS "
             "is the reference; SpaceNet: the simulated protocol against the pan-sharpened product), QNR "
             "(standard: UIQI blocks, α = β = 1) at full resolution; best ERGAS and SAM of each scene in bold. "
             "The adaptation's cost is the whole `infer --adapt` process (learning and fusing).", "", *table(rows), "",
             "Command: " + " ".join([Path(sys.executable).name, "benchmarks/adapt_quality.py", *sys.argv[1:]])]
    plot_curves(rows, args.out / f"{args.name}_curves.png")
    lines += ["", f"Loss curves of the adaptations: `{args.name}_curves.png`."]
    (args.out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
