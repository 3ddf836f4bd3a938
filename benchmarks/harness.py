"""The one harness every benchmark in this folder runs on (issue 34): the record a result carries,
running pansharp, the scene registry, the degradations and the scoring, the writers.

A benchmark is a short script: its own argparse, its measurements, and a call to :func:`write`;
it imports from this module, never from another benchmark. Every result line it writes carries
:func:`record`: the commit (``-dirty`` when tracked files other than ``benchmarks/results/`` differ
from it), the CPU model and ISA, the threads, the torch version, the command line and the date.
"""

from __future__ import annotations

import functools
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
OSMAN = SHARED / "osman-urban"
REAL_PAIRS = ("osman-urban", "grip-wv2-8band", "landsat89-dn", "landsat8-reflectance")
# The sensor each shared scene is degraded with at reduced resolution (else `generic`): its own
# preset where one is known, never the blur a method learns under.
DEGRADE = {"grip-wv2-8band": "WV2", "spacenet4": "WV2"}
# `infer`'s arguments for the shipped network alone: since issue 33 a plain `infer` of a real pair
# learns 300 steps first, and three benchmarks kept timing that as "the shipped model" (4d27401).
SHIPPED_ALONE = ("--method", "model")
PANSHARP = str(Path(sys.executable).with_name("pansharp"))
# A child's peak RSS (kB), wall seconds and exit code, printed as its last line.
MEASURE = ("import resource, subprocess, sys, time; t = time.perf_counter(); "
           "r = subprocess.run(sys.argv[1:]); "
           "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, time.perf_counter() - t, r.returncode)")
MS_GAIN, PAN_GAIN = 0.3, 0.15  # the toolboxes' generic Nyquist gains
MARGIN = 8  # pan pixels left out at each edge when scoring in process
# Environment variables that change what a benchmark measures: written before the command it records.
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "SLURM_CPUS_PER_TASK", "GDAL_CACHEMAX", "GDAL_NUM_THREADS")


# ---------------------------------------------------------------- the record of a result


def cpu() -> str:
    """The CPU model and the vector/matrix flags that matter for speed."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    isa = [f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f in flags]
    return f"{model} ({', '.join(isa) or 'flags unknown'})"


def cpus() -> int:
    """The CPUs this process may run on (its affinity), else the machine's."""
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def commit() -> str:
    """The checkout's commit, with ``-dirty`` when its tracked files other than
    ``benchmarks/results/`` differ from it ("unknown" outside git)."""
    import subprocess

    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
        # result files are what benchmarks write, not code: a run after another in one checkout is clean
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", ".", ":(exclude)benchmarks/results"],
                               cwd=ROOT).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def record(**fields) -> dict:
    """What every result line carries (module docstring), then ``fields``."""
    return {**_base(), **fields}


def stamped(row: dict) -> dict:
    """``row`` after :func:`record` (its own fields win: a row made at another commit keeps it)."""
    return {**_base(), **row}


@functools.lru_cache(maxsize=1)
def _base() -> dict:
    try:
        import torch

        threads, version = torch.get_num_threads(), torch.__version__
    except ImportError:
        threads, version = None, None
    here = commit()
    script = Path(sys.argv[0]).resolve()
    shown = script.relative_to(ROOT) if ROOT in script.parents else script
    import os
    import shlex

    env = {k: v for k, v in sorted(os.environ.items()) if k.startswith("PANSHARP_") or k in THREAD_ENV}
    return {"commit": here.removesuffix("-dirty"), "dirty": here.endswith("-dirty"), "cpu": cpu(),
            "threads": threads, "cpus": cpus(), "torch": version,
            "command": " ".join([*(f"{k}={shlex.quote(v)}" for k, v in env.items()), "python", str(shown),
                                 *map(shlex.quote, sys.argv[1:])]),
            "date": time.strftime("%Y-%m-%d")}


def write(out: Path, name: str, rows: list[dict], lines: list[str]) -> None:
    """``out/name.jsonl`` (a line per row, each with :func:`record`) and ``out/name.md`` (``lines``)."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"{name}.jsonl", "w") as f:
        for row in rows:
            f.write(json.dumps(stamped(row)) + "\n")
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------- running pansharp


def run(cmd: list[str], measure: bool = False, refusal: str | None = None,
        cwd: Path | None = None) -> tuple[str | None, float | None, float | None]:
    """Run a pansharp command (printed); returns ``(stdout, peak RSS MB, seconds)`` (RSS and
    seconds with ``measure``). A failure exits with its stderr, except one whose message holds
    ``refusal``: printed, and ``(None, None, None)`` returned."""
    print("$ pansharp " + " ".join(cmd), flush=True)
    full = [PANSHARP, *cmd]
    if measure:
        res = subprocess.run([sys.executable, "-c", MEASURE, *full], capture_output=True, text=True, cwd=cwd)
        *lines, last = res.stdout.strip().splitlines()
        rss_kb, secs, rc = last.split()
        code, out, result = int(rc), "\n".join(lines), (int(rss_kb) / 1024, float(secs))
    else:
        res = subprocess.run(full, capture_output=True, text=True, cwd=cwd)
        code, out, result = res.returncode, res.stdout, (None, None)
    if code != 0:
        if refusal is not None and refusal in res.stderr:
            print(f"  refused: {res.stderr.strip().splitlines()[-1]}", flush=True)
            return None, None, None
        sys.exit(f"failed: {res.stderr[-3000:]}")
    return (out, *result)


def score_files(paths: list[Path], tiles: Path) -> list[dict]:
    """``pansharp score`` of ``paths`` against the reduced-resolution tiles ``tiles``: a record each."""
    stdout, _, _ = run(["score", *map(str, paths), "--tiles", str(tiles), "--format", "json"])
    return [json.loads(x) for x in stdout.splitlines()]


# ---------------------------------------------------------------- the scenes


def reduced_pair(name: str, work: Path) -> tuple[Path, int]:
    """The reduced pair of a real scene (one tile: the whole scene), made once; its folder and bands."""
    import rasterio

    src = SHARED / name
    with rasterio.open(src / "ms.tif") as a:
        bands = a.count
    red = work / name / "reduced"
    red.parent.mkdir(parents=True, exist_ok=True)
    if not (red / "manifest.json").is_file():
        run(["prepare", str(src / "ms.tif"), str(red), "--mode", "reduced", "--pan", str(src / "pan.tif"),
             "--sensor", DEGRADE.get(name, "generic"), "--test-fraction", "0", "--tile-size", "100000", "-q"])
    return red, bands


def spacenet_tiles(tiles: Path, size: int) -> list[str]:
    """The SpaceNet-4 tiles of the paper's split simulated with WV2's MTF at ``size`` pan pixels
    (0: whole, 900) into ``tiles``, made once; their test keys."""
    src = SHARED / "spacenet4-subset"
    tiles.parent.mkdir(parents=True, exist_ok=True)
    if not (tiles / "manifest.json").is_file():
        run(["prepare", str(src), str(tiles), "--split", str(src / "split.json"), "--size", str(size),
             "--sensor", DEGRADE["spacenet4"], "-q"])
    return json.loads((tiles / "manifest.json").read_text())["split"]["test"]


def reference(name: str):
    """The scene's MS on its pan's center grid (the reference, ``(1, C, h, w)``) and its pan
    degraded to that grid (``(1, 1, h, w)``), [0, 1] units, and the ratio."""
    import torch
    from rasterio.windows import Window

    from pansharp_cli.io.pairing import SceneReader
    from pansharp_cli.physics import kernels
    from pansharp_cli.physics.operators import a_sr_on
    from pansharp_cli.physics.registration import pair_registered
    from pansharp_cli.tiling.grid import Grid

    pair = pair_registered(SHARED / name / "ms.tif", SHARED / name / "pan.tif")
    r = pair.ratio
    h, w = pair.lr_shape
    with SceneReader(pair) as rd:
        ms, _ = rd.read_ms(Window(0, 0, w, h))
        pan, _ = rd.read_pan(Window(0, 0, *pair.pan_shape[::-1]))
    pan_t = torch.from_numpy(pan)[None].double()
    pan_lr = a_sr_on(pan_t, (kernels.sigma_from_gain(PAN_GAIN, r),), Grid(r))
    return torch.from_numpy(ms)[None].double(), pan_lr[..., :h, :w], r


def source_arrays() -> tuple:
    """The base pan (1, H, W) and LR-grid MS (C, H/4, W/4) as uint16, with CRS and pan transform,
    and what they are: osman-urban's (real), else a synthetic scene (said)."""
    from rasterio.transform import Affine
    from rasterio.windows import Window

    from pansharp_cli.io.pairing import SceneReader
    from pansharp_cli.physics.registration import pair_registered

    if (OSMAN / "ms.tif").is_file():
        pair = pair_registered(OSMAN / "ms.tif", OSMAN / "pan.tif")
        h, w = pair.lr_shape
        with SceneReader(pair) as r:
            ms, _ = r.read_ms(Window(0, 0, w, h))
            pan, _ = r.read_pan(Window(0, 0, *pair.pan_shape[::-1]))
        to_dn = lambda a: np.round(a * 2047).astype(np.uint16)  # noqa: E731
        return to_dn(pan), to_dn(ms), pair.crs, pair.pan_transform, "osman-urban (real), mirror-tiled"
    from pansharp_cli.experiments.synthetic import CRS_UTM, synthetic_hrms
    import torch
    from pansharp_cli.physics import operators as physics, kernels
    print("../shared/data/osman-urban not found: using a SYNTHETIC scene")
    x = torch.from_numpy(synthetic_hrms(800, 0))[None]
    ms = physics.a_sr(x, kernels.MTF().ms_kernel(4), 4)[0].numpy()
    pan = x.mean(1).numpy()
    return (np.round(pan * 2047).astype(np.uint16), np.round(ms * 2047).astype(np.uint16), CRS_UTM,
            Affine(0.5, 0, 500000.0, 0, -0.5, 4000000.0), "synthetic, mirror-tiled")


def mirror_tile(a: np.ndarray, rows: int, cols: int, r0: int, c0: int) -> np.ndarray:
    """Rows [r0, r0+rows) and cols [c0, c0+cols) of the infinite mirror tiling of ``a`` (C, h, w)."""
    h, w = a.shape[-2:]
    ri = np.arange(r0, r0 + rows) % (2 * h)
    ci = np.arange(c0, c0 + cols) % (2 * w)
    ri = np.where(ri < h, ri, 2 * h - 1 - ri)
    ci = np.where(ci < w, ci, 2 * w - 1 - ci)
    return a[:, ri][:, :, ci]


def make_scene(folder: Path, size: int, base) -> tuple[Path, Path]:
    """``folder/ms.tif`` and ``folder/pan.tif``: the arrays of ``base`` (:func:`source_arrays`)
    mirror-tiled to ``size``² pan pixels (ratio 4, tiled uint16 DEFLATE, 11-bit), made once."""
    import rasterio
    from rasterio.windows import Window

    from pansharp_cli.io.pairing import lr_grid_transform
    from pansharp_cli.io.writing import output_profile

    pan, ms, crs, pan_t, _ = base
    folder.mkdir(parents=True, exist_ok=True)
    paths = folder / "ms.tif", folder / "pan.tif"
    if all(p.is_file() for p in paths):
        return paths
    for path, arr, n, t in ((paths[0], ms, size // 4, lr_grid_transform(pan_t, 4)), (paths[1], pan, size, pan_t)):
        prof = output_profile(n, n, arr.shape[0], "uint16", crs, t, None, {"NBITS": "11", "PREDICTOR": "1"})
        with rasterio.open(path, "w", **prof) as ds:
            for r0 in range(0, n, 1024):
                rows = min(1024, n - r0)
                ds.write(mirror_tile(arr, rows, n, r0, 0), window=Window(0, r0, n, rows))
    return paths


# ---------------------------------------------------------------- learning in process


def adapt_library(tile: Path, out: Path, fields: dict) -> dict:
    """Adapt in this process with ``AdaptOptions(**fields)``, save the weights, fuse with them by
    ``infer --model``; what it did (learning seconds, the whole time), unless done."""
    meta = out.with_suffix(".json")
    if out.is_file() and meta.is_file():
        return json.loads(meta.read_text())
    from pansharp_cli.physics.registration import pair_registered
    from pansharp_cli.learn import adapt
    from pansharp_cli.physics.kernels import MTFSettings

    t0 = time.perf_counter()
    pair = pair_registered(tile / "lrms.tif", tile / "pan.tif")
    net, info, report = adapt.adapt([pair], MTFSettings(estimate=True), adapt.AdaptOptions(**fields))
    weights = out.with_suffix(".safetensors")
    adapt.save(weights, net, info, overwrite=True)
    print(f"$ (in process) adapt {tile} {json.dumps(fields)} -> {weights}", flush=True)
    _, _, secs = run(["infer", str(tile), "-o", str(out), "--overwrite", "-q", "--device", "cpu", "--model",
                      str(weights)], measure=True)
    info = {"seconds": round(time.perf_counter() - t0, 1), "adapt_seconds": round(report.seconds, 1),
            "steps": report.steps, "tiles": report.tiles, "tile": report.tile}
    meta.write_text(json.dumps(info))
    return info
