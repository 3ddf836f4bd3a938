"""pansharp's classical methods beside GDAL's own pansharpening, on the same files, in one process tree (issue 33).

    .venv/bin/python benchmarks/vs_gdal.py [--sizes 4096,8192] [--methods all] [--repeats 3]
        [--work /tmp/pansharp-gdal] [--out benchmarks/results]

The scenes are `benchmarks/infer_scale.py`'s: the real pair ../shared/data/osman-urban mirror-tiled
to SIZE² pan pixels (4 bands, ratio 4, tiled uint16 DEFLATE GeoTIFFs, georeferenced). GDAL: a
`VRTPansharpenedDataset` (weighted Brovey with equal weights, cubic resampling, NumThreads
ALL_CPUS) read through rasterio in strips of 1,024 rows and written as a GeoTIFF with the
creation options `pansharp infer` writes by default (`io/writing.py`: tiled 256², DEFLATE level
1, horizontal predictor), in a fresh Python process. pansharp: `pansharp infer MS --pan PAN -o
OUT --method M --json` in a fresh process, every classical method at its defaults (its MTF,
per band, from the pair: the files name no sensor). The commands run in `--repeats` rounds
(GDAL, then every method), the median kept, and each method's ratio to GDAL taken per round
(the machine's speed drifts over a run: GDAL's 8192² took 9.8 s in one run and 12.4 s in the
next, 2026-12-24); time is the whole process (start-up, checks, the MTF estimate and the
fusing), peak RSS that process's. Beside it: the fusing alone (the report's `seconds`: the statistics pass
and the windows) and the start-up (`import` of the CLI and the classical fusers, torch among
them), so that what remains is the checks and estimates of the pair. Results:
OUT/vs_gdal.{jsonl,md}, with the commit, the CPU and the command.

`--stages` instead times, at the first size, what a run pays before its first window, stage by
stage in a fresh process (`--repeats` of them, medians): the imports (numpy and rasterio, torch,
the CLI and its fusers), the pairing, the reading of the sample the checks share
(`io/sampling.py`), the check of the georeferencing against the content (its phase search on 4 of
the sample's windows), the band check and the MTF estimate (none of which needs torch), three
ways: one after the other; with torch imported on a thread beside them; and with them in the
forked process `infer` starts (`physics/ahead.py`) while torch imports, then found cached.
Results: OUT/vs_gdal_stages.{jsonl,md}.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import MEASURE, make_scene, record, source_arrays, write  # noqa: E402

from pansharp_cli.choices import METHODS  # noqa: E402
from pansharp_cli.io.writing import output_profile  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PANSHARP = str(Path(sys.executable).with_name("pansharp"))
GDAL_SCRIPT = r'''
import sys, rasterio
from rasterio.windows import Window
ms, pan, out, profile = sys.argv[1], sys.argv[2], sys.argv[3], eval(sys.argv[4])
with rasterio.open(ms) as m:
    n = m.count
weights = ",".join(["%.8f" % (1 / n)] * n)
bands = "".join('<SpectralBand dstBand="%d"><SourceFilename relativeToVRT="0">%s</SourceFilename>'
                '<SourceBand>%d</SourceBand></SpectralBand>' % (i + 1, ms, i + 1) for i in range(n))
vrt = ('<VRTDataset subClass="VRTPansharpenedDataset"><PansharpeningOptions><Algorithm>WeightedBrovey</Algorithm>'
       '<AlgorithmOptions><Weights>%s</Weights></AlgorithmOptions><Resampling>Cubic</Resampling>'
       '<NumThreads>ALL_CPUS</NumThreads><PanchroBand><SourceFilename relativeToVRT="0">%s</SourceFilename>'
       '<SourceBand>1</SourceBand></PanchroBand>%s</PansharpeningOptions></VRTDataset>' % (weights, pan, bands))
with rasterio.open(vrt) as src:
    profile.update(width=src.width, height=src.height, count=src.count, dtype=src.dtypes[0], crs=src.crs,
                   transform=src.transform)
    with rasterio.open(out, "w", **profile) as dst:
        for r0 in range(0, src.height, 1024):
            win = Window(0, r0, src.width, min(1024, src.height - r0))
            dst.write(src.read(window=win), window=win)
'''
IMPORTS = "import pansharp_cli.cli, pansharp_cli.methods.fusers"
STAGES = r'''
import json, sys, threading, time
from pathlib import Path
t0 = time.perf_counter(); laps = {}
def lap(name):
    global t0
    t = time.perf_counter(); laps[name] = t - t0; t0 = t
mode = sys.argv[3]
import numpy, rasterio; lap("import numpy, rasterio")
from pansharp_cli.io.pairing import pair_scene
from pansharp_cli.io.sampling import sample_windows
from pansharp_cli.physics import ahead, mtf_estimate, registration
from pansharp_cli.physics.bandcheck import check_bands
from pansharp_cli.physics.kernels import MTFSettings
ms, pan = Path(sys.argv[1]), Path(sys.argv[2])
def checks(timed):
    pair = pair_scene(ms, pan); timed("pairing")
    sample_windows(pair); timed("reading the sample")
    registration.register(pair); timed("georeferencing check (phase search)")
    check_bands(pair); timed("band check")
    mtf_estimate.mtf_for_pair(MTFSettings(), pair); timed("MTF estimate")
if mode == "sequential":
    import torch; lap("import torch")
    import pansharp_cli.cli, pansharp_cli.methods.fusers; lap("import the CLI and fusers")
    checks(lap)
elif mode == "thread":
    bg = threading.Thread(target=__import__, args=("pansharp_cli.methods.fusers",)); bg.start()
    checks(lap)
    bg.join(); lap("waiting for torch, the CLI and fusers")
else:
    assert ahead.start(ms, pan, MTFSettings(), 2); lap("forking the look-ahead")
    import torch; lap("import torch")
    import pansharp_cli.cli, pansharp_cli.methods.fusers; lap("import the CLI and fusers")
    ahead.collect(); lap("waiting for the look-ahead")
    pair = registration.pair_registered(ms, pan)  # what the pipeline calls: each finds the child's result
    check_bands(pair)
    mtf_estimate.mtf_for_pair(MTFSettings(), pair); lap("the checks and the MTF estimate, found cached")
print(json.dumps(laps))
'''


def timed(cmd: list[str]) -> tuple[float, float, str]:
    """Wall seconds, peak RSS (MB) and stdout of ``cmd`` in a fresh process (exits when it fails)."""
    res = subprocess.run([sys.executable, "-c", MEASURE, *cmd], capture_output=True, text=True)
    body, _, last = res.stdout.rstrip("\n").rpartition("\n")
    rss_kb, secs, rc = last.split()
    if int(rc) != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{res.stderr[-2000:]}")
    return float(secs), int(rss_kb) / 1024, body


def summary(runs: list[tuple[float, float, str]]) -> dict:
    """The median run of ``timed`` results (its seconds, peak RSS and stdout), with every run's seconds."""
    ordered = sorted(runs, key=lambda r: r[0])
    secs, rss, body = ordered[len(ordered) // 2]
    return {"seconds": round(secs, 2), "all_seconds": [round(r[0], 2) for r in runs], "peak_rss_mb": round(rss, 1),
            "body": body}


def median_run(cmd: list[str], repeats: int) -> dict:
    return summary([timed(cmd) for _ in range(repeats)])


def stages(ms: Path, pan: Path, size: int, repeats: int, out: Path) -> None:
    """:data:`STAGES` in fresh processes, in each of its modes (the module docstring)."""
    rows, lines = [], []
    for mode in ("sequential", "thread", "ahead"):
        runs = []
        for _ in range(repeats):
            res = subprocess.run([sys.executable, "-c", STAGES, str(ms), str(pan), mode], capture_output=True, text=True)
            if res.returncode != 0:
                sys.exit(f"failed: stages {mode}\n{res.stderr[-2000:]}")
            runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
        totals = [sum(r.values()) for r in runs]
        for name in runs[0]:
            rows.append({"size": size, "mode": mode, "stage": name,
                         "seconds": round(float(np.median([r[name] for r in runs])), 3)})
        rows.append({"size": size, "mode": mode, "stage": "total", "seconds": round(float(np.median(totals)), 3),
                     "all_seconds": [round(t, 3) for t in totals]})
    stamp = record()
    lines = [f"# What a classical run pays before its first window ({stamp['date']}, {stamp['cpu']}, "
             f"commit {stamp['commit']}{' (dirty)' if stamp['dirty'] else ''})", "",
             f"Command: `{stamp['command']}` (protocol in its docstring). Scene: the {size}² mirror-tiled "
             f"osman-urban pair of `vs_gdal`; medians of {repeats} fresh processes, seconds. Sequential: one "
             "after the other; thread: torch, the CLI and the fusers imported on a thread while the checks run "
             "(they need no torch); ahead: the checks in the forked process of `physics/ahead.py` while torch "
             "imports, what `infer` does.", "", "| mode | stage | seconds |", "|---|---|---|"]
    lines += [f"| {r['mode']} | {'**total**' if r['stage'] == 'total' else r['stage']} | {r['seconds']:.3f} |"
              for r in rows]
    write(out, "vs_gdal_stages", rows, lines)
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="4096,8192")
    ap.add_argument("--methods", default="all", help="comma-separated classical methods, or all")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-gdal"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--stages", action="store_true", help="time the stages before the first window instead")
    args = ap.parse_args()
    if args.stages:
        size = int(args.sizes.split(",")[0])
        stages(*make_scene(args.work / f"scene{size}", size, source_arrays()), size, args.repeats, args.out)
        return
    methods = list(METHODS) if args.methods == "all" else args.methods.split(",")
    base = source_arrays()
    print(f"scenes: {base[4]}", flush=True)
    startup = median_run([sys.executable, "-c", IMPORTS], args.repeats)["seconds"]
    rows = []
    for size in map(int, args.sizes.split(",")):
        ms, pan = make_scene(args.work / f"scene{size}", size, base)
        prof = output_profile(size, size, 4, "uint16", None, None, None)
        for k in ("width", "height", "count", "dtype"):
            prof.pop(k)
        out = args.work / f"gdal{size}.tif"
        gdal_cmd = [sys.executable, "-c", GDAL_SCRIPT, str(ms), str(pan), str(out), repr(prof)]
        cmds = {m: [PANSHARP, "infer", str(ms), "--pan", str(pan), "-o", str(args.work / f"{m}{size}.tif"),
                    "--overwrite", "--method", m, "--json", "-q"] for m in methods}
        runs: dict[str, list] = {m: [] for m in ["GDAL", *methods]}
        for k in range(args.repeats):  # rounds: GDAL, then every method; each ratio is to the GDAL run beside it
            print(f"round {k + 1}/{args.repeats} at {size}²: GDAL VRTPansharpenedDataset (WeightedBrovey, Cubic, "
                  f"ALL_CPUS) -> {out}, then pansharp infer ... --method M", flush=True)
            runs["GDAL"].append(timed(gdal_cmd))
            for m in methods:
                runs[m].append(timed(cmds[m]))
            print("  " + ", ".join(f"{m} {r[-1][0]:.2f} s" for m, r in runs.items()), flush=True)
        g = [r[0] for r in runs["GDAL"]]
        gdal = summary(runs["GDAL"])
        gdal.pop("body")
        rows.append({"size": size, "method": "GDAL weighted Brovey", **gdal, "ratios": [1.0] * len(g)})
        for m in methods:
            ratios = [r[0] / gk for r, gk in zip(runs[m], g)]
            row = summary(runs[m])
            fusing = json.loads(row.pop("body"))["seconds"]
            rows.append({"size": size, "method": m, **row, "fusing_seconds": round(fusing, 2),
                         "ratios": [round(x, 2) for x in ratios], "of_gdal": round(float(np.median(ratios)), 2)})
    stamp = record(startup_seconds=startup)
    lines = [f"# pansharp's classical methods beside GDAL's pansharpening ({stamp['date']}, {stamp['cpu']}, "
             f"commit {stamp['commit']}{' (dirty)' if stamp['dirty'] else ''})", "",
             f"Command: `{stamp['command']}` (protocol in its docstring). Scenes: {base[4]}, 4 bands, ratio 4. "
             f"Time: the whole process, median of {args.repeats} rounds (each round GDAL, then every method); × GDAL: "
             "the median over the rounds of the method's time over that round's GDAL time (the machine's speed "
             "drifts between rounds), with each round's in brackets; fusing: the report's seconds (statistics "
             f"pass and windows); start-up (importing the CLI and its fusers, torch among them): {startup:.2f} s. "
             "Since 874a759 the pair's checks and its MTF estimate run beside that import, in the forked process "
             "of `physics/ahead.py` (`--stages`); before, they came after it.", "",
             "| pan pixels | method | time (s) | × GDAL (rounds) | Mpx/s | fusing (s) | peak RSS (MB) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        each = ", ".join(f"{x:.2f}" for x in r["ratios"]) if r["method"] != "GDAL weighted Brovey" else \
            "runs " + ", ".join(f"{x:.2f} s" for x in r["all_seconds"])
        lines.append(f"| {r['size']}² | {r['method']} | {r['seconds']:.2f} | {r.get('of_gdal', 1.0):.2f} ({each}) | "
                     f"{r['size'] ** 2 / 1e6 / r['seconds']:.2f} | {r.get('fusing_seconds', '—')} | "
                     f"{r['peak_rss_mb']:.0f} |")
    write(args.out, "vs_gdal", [{**row, "startup_seconds": startup} for row in rows], lines)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
