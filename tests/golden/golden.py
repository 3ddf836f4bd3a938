"""Golden outputs: a fixed list of `pansharp` commands on ../shared/data and digests of all they write.

    .venv/bin/python tests/golden/golden.py [--work /tmp/pansharp-golden] [--out FILE] [--check FILE]

Made for restructuring the package with behaviour unchanged (issue 19): record before the change
(`--out before.json`), check after it (`--check before.json`). The commands cover every `infer`
method on osman-urban and on a 256² crop of grip-wv2-8band (the classical methods, both HCS modes,
the shipped models, a preview and a COG), `prepare` in its three modes, a 20-step `train`, two
20-step `--adapt` runs (from the default model and from scratch) and `score` as table, JSON and CSV,
with and without a reference.

What is recorded, per command: its exit code; for every file it wrote, a digest that leaves out
only what may differ between two runs of the same code: a raster's band data (sha256 of each
band's bytes), dtype, shape, CRS, transform, nodata and tags (every JSON value with the keys in
VOLATILE dropped, the work folder and repository written as $WORK and $ROOT, and numbers to 12
significant digits: a float64 sum such as a regressed SRF weight varies in its last bits between
two runs of the same code, as numpy's pairwise sums follow memory alignment); a PNG's pixels;
the tensors of a safetensors file (sha256 each) and its metadata treated as a JSON tag; any other
JSON by its normalised content; `score`'s standard output line by line, normalised the same way (a table's runs of spaces and
rules collapsed, as its column widths follow the work folder's name).
Network outputs are float computations: byte identity holds on one machine and one torch build,
not across CPUs (the recording names the CPU). The commands run this repository's code (its
folder first on PYTHONPATH), so a `git worktree` of the commit before a change records that
commit. Needs ../shared/data.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # this repository's package, in this process too (benchmarks/ imports it)
DATA = ROOT.parent / "shared" / "data"
# the CLI of the repository this script sits in (a worktree of an older commit records that one)
PANSHARP = [sys.executable, "-c", "import sys; from pansharp_cli.cli import app; sys.argv[0] = 'pansharp'; app()"]
VOLATILE = {"seconds", "created", "elapsed", "wall_s", "started", "finished", "time", "date",
            "manifest_sha256",  # a hash of a manifest, which holds its creation time
            "git_commit"}  # of the code that ran, which the change being checked changes
CLASSICAL = ("interp", "brovey", "gs", "hcs")
MODELS = ("spacenet4-gdd-pan-tilt", "spacenet4-osman-gdd-pan-tilt")  # beside the default model


def commands(w: Path) -> list[tuple[str, list[str]]]:
    """``(name, pansharp arguments)``: the fixed list; paths under the work folder ``w``."""
    osman, sn = DATA / "osman-urban", DATA / "spacenet4-subset"
    o = ["infer", str(osman / "ms.tif"), "--pan", str(osman / "pan.tif")]
    g = ["infer", str(w / "grip256" / "ms.tif"), "--pan", str(w / "grip256" / "pan.tif")]
    out: list[tuple[str, list[str]]] = []
    for name, base in (("osman", o), ("grip256", g)):
        for m in CLASSICAL:
            out.append((f"infer-{name}-{m}", base + ["--method", m, "-o", str(w / f"{name}-{m}.tif")]))
        out.append((f"infer-{name}-hcs-naive", base + ["--method", "hcs", "--hcs-mode", "naive",
                                                      "-o", str(w / f"{name}-hcs-naive.tif")]))
        four = ["-b", "2,3,5,7"] if name == "grip256" else []
        out.append((f"infer-{name}-default", base + four + ["-o", str(w / f"{name}-default.tif"),
                                                           "--preview", str(w / f"{name}-default.png")]))
        for k in MODELS:
            out.append((f"infer-{name}-{k}", base + four + ["--model", str(ROOT / "models" / f"{k}.safetensors"),
                                                           "-o", str(w / f"{name}-{k}.tif")]))
    out.append(("infer-osman-gs-cog", o + ["--method", "gs", "--cog", "-o", str(w / "osman-gs-cog.tif")]))
    out += [
        ("prepare-simulate", ["prepare", str(sn), str(w / "sim"), "--size", "128", "--split", str(sn / "split.json"),
                              "--gain", "0.02", "--seed", "0"]),
        ("prepare-full", ["prepare", str(osman / "ms.tif"), str(w / "full"), "--mode", "full",
                          "--pan", str(osman / "pan.tif"), "--tile-size", "256"]),
        ("prepare-reduced", ["prepare", str(osman / "ms.tif"), str(w / "red"), "--mode", "reduced",
                             "--pan", str(osman / "pan.tif"), "--test-fraction", "0", "--tile-size", "100000"]),
        ("train", ["train", "--tiles", str(w / "sim"), "--group", "pan-tilt", "--steps", "20", "--batch-size", "2",
                   "--seed", "0", "--device", "cpu", "--out", str(w / "run")]),
        ("adapt-osman", o + ["--adapt", "--adapt-steps", "20", "--seed", "0", "--device", "cpu",
                             "-o", str(w / "osman-adapt.tif")]),
        ("adapt-grip256-scratch", g + ["--adapt", "--adapt-steps", "20", "--seed", "0", "--device", "cpu",
                                       "-o", str(w / "grip256-adapt.tif")]),
        ("infer-reduced-gs", ["infer", str(w / "red" / "osman-urban_r00000_c00000"), "-o", str(w / "red-gs.tif"),
                              "--method", "gs"]),
    ]
    fused = [str(w / f"osman-{m}.tif") for m in ("gs", "hcs", "default")]
    for fmt in ("table", "json", "csv"):
        out.append((f"score-osman-{fmt}", ["score", *fused, "--format", fmt]))
    out.append(("score-reduced-json", ["score", str(w / "red-gs.tif"), "--tiles", str(w / "red"), "--format", "json"]))
    return [(n, a + (["-q"] if a[0] != "score" else [])) for n, a in out]


def normalise(value, w: Path):
    """A JSON value with VOLATILE keys dropped and the work folder / repository named."""
    if isinstance(value, dict):
        return {k: normalise(v, w) for k, v in sorted(value.items()) if k not in VOLATILE}
    if isinstance(value, list):
        return [normalise(v, w) for v in value]
    if isinstance(value, str):
        return value.replace(str(w), "$WORK").replace(str(ROOT), "$ROOT")
    if isinstance(value, float) and math.isfinite(value):
        return float(f"{value:.12g}")  # the last bits of float64 sums vary from run to run
    return value


def tag(text: str, w: Path):
    try:
        return normalise(json.loads(text), w)
    except (ValueError, TypeError):
        return normalise(text, w)


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def digest(path: Path, w: Path):
    """What of one written file must not change (see the module docstring)."""
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        import rasterio

        with rasterio.open(path) as src:
            return {"dtype": src.dtypes[0], "shape": [src.count, src.height, src.width],
                    "crs": str(src.crs), "transform": list(src.transform)[:6], "nodata": src.nodata,
                    "tags": {k: tag(v, w) for k, v in sorted(src.tags().items())},
                    "bands": [sha(np.ascontiguousarray(src.read(b)).tobytes()) for b in range(1, src.count + 1)]}
    if suffix == ".png":
        import matplotlib.image as mpimg

        img = mpimg.imread(path)
        return {"shape": list(img.shape), "pixels": sha(np.ascontiguousarray(img).tobytes())}
    if suffix == ".safetensors":
        from safetensors import safe_open

        with safe_open(str(path), "np") as f:
            return {"metadata": {k: tag(v, w) for k, v in sorted((f.metadata() or {}).items())},
                    "tensors": {k: sha(np.ascontiguousarray(f.get_tensor(k)).tobytes()) for k in sorted(f.keys())}}
    if suffix in (".json", ".jsonl"):
        lines = path.read_text().splitlines() if suffix == ".jsonl" else [path.read_text()]
        return [tag(x, w) for x in lines]
    return {"bytes": sha(path.read_bytes())}


def table_line(line: str) -> str:
    """A line of a Rich table with its runs of spaces and rules collapsed: column widths follow
    the length of the work folder's path."""
    return re.sub(r"([ ─━])\1+", r"\1", line)


def snapshot(w: Path) -> dict[str, int]:
    return {str(p): p.stat().st_mtime_ns for p in w.rglob("*") if p.is_file()}


def crop(src: Path, dst: Path, side: int) -> None:
    """The top-left ``side``² pixels of a raster (grip-wv2-8band has no geotransform to crop by)."""
    import rasterio
    from rasterio.windows import Window

    dst.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(src) as s:
        prof = s.profile | {"height": side, "width": side}
        with rasterio.open(dst, "w", **prof) as d:
            d.write(s.read(window=Window(0, 0, side, side)))


def record(w: Path) -> dict:
    """Run every command in a fresh ``w``; returns ``{name: {rc, files, stdout}}``."""
    if w.exists():
        shutil.rmtree(w)
    w.mkdir(parents=True)
    grip = DATA / "grip-wv2-8band"  # ratio 4: pan 1280², MS 320²
    crop(grip / "pan.tif", w / "grip256" / "pan.tif", 256)
    crop(grip / "ms.tif", w / "grip256" / "ms.tif", 64)
    out = {}
    for name, args in commands(w):
        print("$ pansharp " + " ".join(args), flush=True)
        before = snapshot(w)
        env = os.environ | {"PYTHONPATH": str(ROOT)}
        res = subprocess.run([*PANSHARP, *args], capture_output=True, text=True, cwd=w, env=env)
        after = snapshot(w)
        written = sorted(p for p, t in after.items() if before.get(p) != t)
        if res.returncode != 0:
            print(res.stderr[-2000:], file=sys.stderr)
        stdout = [tag(table_line(x), w) for x in res.stdout.splitlines()] if args[0] == "score" else []
        out[name] = {"rc": res.returncode, "stdout": stdout,
                     "files": {str(Path(p).relative_to(w)): digest(Path(p), w) for p in written}}
    return out


def differences(old: dict, new: dict, where: str = "") -> list[str]:
    """Paths at which two recordings differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        diffs = [f"{where}/{k}: only in the recording" for k in old.keys() - new.keys()]
        diffs += [f"{where}/{k}: only in this run" for k in new.keys() - old.keys()]
        for k in sorted(old.keys() & new.keys()):
            diffs += differences(old[k], new[k], f"{where}/{k}")
        return diffs
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        return [d for i, (a, b) in enumerate(zip(old, new)) for d in differences(a, b, f"{where}[{i}]")]
    if isinstance(old, float) and isinstance(new, float) and math.isnan(old) and math.isnan(new):
        return []  # nodata NaN
    return [] if old == new else [f"{where}: {json.dumps(old)[:120]} -> {json.dumps(new)[:120]}"]


def cpu() -> str:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from harness import cpu as name

    return name()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-golden"))
    ap.add_argument("--out", type=Path, help="write the recording here")
    ap.add_argument("--check", type=Path, help="compare with this recording; exit 1 on any difference")
    args = ap.parse_args()
    if not DATA.is_dir():
        sys.exit(f"{DATA} not found: the golden set is made from the shared data")
    import torch

    rec = {"cpu": cpu(), "torch": torch.__version__, "python": platform.python_version(),
           "commands": normalise(record(args.work.resolve()), args.work.resolve())}
    failed = [n for n, r in rec["commands"].items() if r["rc"] != 0]
    if failed:
        print(f"commands that failed: {', '.join(failed)}", file=sys.stderr)
    if args.out:
        args.out.write_text(json.dumps(rec, indent=1, sort_keys=True) + "\n")
        print(f"wrote {args.out}: {len(rec['commands'])} commands, "
              f"{sum(len(r['files']) for r in rec['commands'].values())} files")
    if args.check:
        old = json.loads(args.check.read_text())
        old["commands"] = normalise(old["commands"], args.work.resolve())  # VOLATILE may have grown since
        for r in old["commands"].values():
            r["stdout"] = [table_line(x) if isinstance(x, str) else x for x in r["stdout"]]
        if (old["cpu"], old["torch"]) != (rec["cpu"], rec["torch"]):
            print(f"note: recorded on {old['cpu']} / torch {old['torch']}, run on {rec['cpu']} / torch {rec['torch']}")
        diffs = differences(old["commands"], rec["commands"])
        for d in diffs:
            print(d)
        print(f"{len(diffs)} differences from {args.check}")
        return 1 if diffs or failed else 0
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
