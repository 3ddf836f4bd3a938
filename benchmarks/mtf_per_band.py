"""Each MS band's own blur as `physics.mtf_estimate` finds it (issue 32, item 3): where the truth is
known, and on the real pairs.

    .venv/bin/python benchmarks/mtf_per_band.py [--out benchmarks/results] [--tiles 6]

Three parts, every estimate with the MS grid's phase searched (`estimate(..., None)`), as for a
pair without georeferencing:

* **procedural**: `experiments.synthetic` scenes (turned 13°, `synthetic.turned`), 4 and 8 bands,
  ratios 2 and 4, two seeds, the LR grid at the center and at an off phase; per-band Nyquist gains
  QuickBird-like (NIR blurrier), equal, and wide (0.15-0.45); noise 0.003.
* **SpaceNet-4**: real textures: the first `--tiles` test tiles `prepare` makes from
  ../shared/data/spacenet4-subset (its `ref.tif`, the 4-band truth, and its pan), degraded here with
  the per-band gains above at phases (0, 0) and (1.5, 1.5).
* **real pairs**: each band's own fit on osman-urban, grip-wv2-8band, landsat89-dn,
  landsat8-reflectance as `infer` reads them (registered, the MS on its own grid), with the joint
  fine-scale σ against the full-scale one.

Errors are of σ (pan pixels) against the truth, in %, for the σ each band is given (its own where
resolved, else the common) and, beside, for the common σ given to every band. Supersedes
`mtf_per_band_trial.py` (an MS-scale-blur model, 25-35 % off; its table is in
`results/mtf_per_band_trial_superseded.md`). CPU and commit recorded.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from datetime import date
from pathlib import Path

import numpy as np
import rasterio
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import commit, cpu, stamped  # noqa: E402

from pansharp_cli.experiments.synthetic import synthetic_hrms, turned  # noqa: E402
from pansharp_cli.physics import kernels, mtf_estimate  # noqa: E402
from pansharp_cli.physics.operators import a_sr_on  # noqa: E402
from pansharp_cli.tiling.grid import Grid  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
GAIN_SETS = {"QuickBird-like (NIR blurrier)": (0.34, 0.32, 0.30, 0.22, 0.28, 0.36, 0.25, 0.30),
             "equal": (0.3,) * 8, "wide (0.15-0.45)": (0.45, 0.35, 0.25, 0.15, 0.40, 0.30, 0.20, 0.45)}
CASES = ((4, 4), (8, 4), (4, 2), (8, 2))  # bands, ratio
PHASES = {4: ((0.0, 0.0), (1.5, 1.5)), 2: ((0.0, 0.0), (0.7, -0.4))}
SEEDS = (1, 2)
PAIRS = ("osman-urban", "grip-wv2-8band", "landsat89-dn", "landsat8-reflectance")


def _ones(a: torch.Tensor) -> torch.Tensor:
    return torch.ones(a.shape[1:], dtype=torch.bool)


def degraded(x: torch.Tensor, pan: torch.Tensor, ratio: int, gains, phase, noise: float = 0.003, seed: int = 1):
    """``x (1, C, H, W)`` blurred per band (``gains``) and sampled at ``phase``; ``(ms, pan, σ per band)``."""
    c = x.shape[1]
    sig = tuple(kernels.sigma_from_gain(g, ratio) for g in gains[:c])
    ms = a_sr_on(x, sig, Grid(ratio, phase))[0]
    g = torch.Generator().manual_seed(seed + 1)
    return ms + noise * torch.randn(ms.shape, generator=g), pan + noise * torch.randn(pan.shape, generator=g), sig


def procedural(bands: int, size: int = 384, seed: int = 1):
    big = size * 3 // 2
    x = synthetic_hrms(big, seed=seed, bands=4)
    if bands > 4:
        x2 = synthetic_hrms(big, seed=seed + 50, bands=4)
        x = np.concatenate([0.7 * x + 0.3 * x2, 0.5 * x[::-1] + 0.5 * x2])[:bands]
    xt = turned(x, size)
    w = torch.rand(bands, generator=torch.Generator().manual_seed(seed)) + 0.2
    return xt, (xt[0] * (w / w.sum())[:, None, None]).sum(0, keepdim=True)


def result(part: str, scene: str, ratio: int, phase, gains_label: str, est, truth) -> dict:
    given = [b.sigma for b in est.bands]
    return {"part": part, "scene": scene, "ratio": ratio, "bands": len(truth), "phase": list(phase),
            "gains": gains_label, "phase_found": [round(p, 3) for p in est.phase], "true_sigma": [round(t, 3) for t in truth],
            "common_sigma": round(est.sigma, 3), "band_sigma": [round(s, 3) for s in given],
            "resolved": [b.resolved for b in est.bands],
            "error_percent": [round(100 * (s / t - 1), 1) for s, t in zip(given, truth)],
            "common_error_percent": [round(100 * (est.sigma / t - 1), 1) for t in truth]}


def spacenet_tiles(work: Path, count: int):
    from pansharp_cli.pipelines.prepare import PrepareOptions, prepare

    src = DATA / "spacenet4-subset"
    if not src.is_dir():
        return []
    out = work / "spacenet"
    prepare(src, out, PrepareOptions(size=512, split_file=src / "split.json"))
    found = []
    for d in sorted(p for p in out.iterdir() if p.is_dir())[:count]:
        with rasterio.open(d / "ref.tif") as ds:
            ref = ds.read().astype(np.float32)
        with rasterio.open(d / "pan.tif") as ds:
            pan = ds.read().astype(np.float32)
        scale = float(max(ref.max(), pan.max(), 1.0))
        found.append((d.name, torch.from_numpy(ref / scale)[None], torch.from_numpy(pan / scale)))
    return found


def real_pairs() -> list[dict]:
    from pansharp_cli.physics.registration import pair_registered

    rows = []
    for name in PAIRS:
        if not (DATA / name / "ms.tif").is_file():
            continue
        pair = pair_registered(DATA / name / "ms.tif", DATA / name / "pan.tif")
        est = mtf_estimate.estimate(mtf_estimate.sample_windows(pair), pair.ratio, pair.lr_phase)
        rows.append({"part": "real", "scene": name, "ratio": pair.ratio, "bands": pair.bands,
                     "phase": [round(p, 3) for p in pair.lr_phase], "common_sigma": round(est.sigma, 3),
                     "common_gain": round(est.ms_gain, 3), "fine_sigma": round(est.fine_sigma, 3),
                     "own_sigma": [None if b.own is None else round(b.own, 3) for b in est.bands],
                     "own_gain": [None if b.own is None else round(kernels.gain_from_sigma(b.own, pair.ratio), 3)
                                  for b in est.bands],
                     "halves": [None if b.halves is None else [round(h, 3) for h in b.halves] for b in est.bands],
                     "band_residual": [None if b.residual is None else round(b.residual, 3) for b in est.bands],
                     "resolved": [b.resolved for b in est.bands], "why": [b.why for b in est.bands],
                     "gains_used": [round(g, 3) for g in est.gains]})
    return rows


def summary(rows, part: str) -> list[str]:
    lines = []
    for label in GAIN_SETS:
        sel = [r for r in rows if r["part"] == part and r["gains"] == label]
        if not sel:
            continue
        e = np.array([v for r in sel for v in r["error_percent"]])
        c = np.array([v for r in sel for v in r["common_error_percent"]])
        res = sum(sum(r["resolved"]) for r in sel)
        lines.append(f"| {part} | {label} | {len(sel)} | {np.abs(e).mean():.1f} | {np.abs(e).max():.1f} | "
                     f"{res}/{e.size} | {np.abs(c).mean():.1f} | {np.abs(c).max():.1f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--tiles", type=int, default=6, help="SpaceNet-4 test tiles used")
    args = ap.parse_args()
    rows = []
    for label, gains in GAIN_SETS.items():
        for bands, ratio in CASES:
            for seed in SEEDS:
                x, pan = procedural(bands, seed=seed)
                for phase in PHASES[ratio]:
                    ms, p, truth = degraded(x, pan, ratio, gains, phase, seed=seed)
                    est = mtf_estimate.estimate([(ms, _ones(ms), p, _ones(p))], ratio, None)
                    rows.append(result("procedural", f"seed {seed}", ratio, phase, label, est, truth))
    with tempfile.TemporaryDirectory() as tmp:
        for name, x, pan in spacenet_tiles(Path(tmp), args.tiles):
            for label in ("QuickBird-like (NIR blurrier)", "equal"):
                for phase in PHASES[4]:
                    ms, p, truth = degraded(x, pan, 4, GAIN_SETS[label], phase)
                    est = mtf_estimate.estimate([(ms, _ones(ms), p, _ones(p))], 4, None)
                    rows.append(result("SpaceNet-4", name, 4, phase, label, est, truth))
    real = real_pairs()
    machine, at = cpu(), commit()
    args.out.mkdir(parents=True, exist_ok=True)
    lines = [f"# Each band's own blur, estimated from the pair ({date.today().isoformat()})", "",
             f"CPU: {machine}, commit {at}. Command: `.venv/bin/python benchmarks/mtf_per_band.py` (method: "
             "`physics/mtf_estimate.py`; cases: this script's docstring). σ in pan pixels, the phase searched.", "",
             "Errors (%) of the σ each band is given (its own where resolved, else the common) against the truth; "
             "beside, the common σ given to every band.", "",
             "| part | per-band gains | pairs | given: mean abs | max | bands resolved | common: mean abs | max |",
             "|---|---|---|---|---|---|---|---|"]
    lines += summary(rows, "procedural") + summary(rows, "SpaceNet-4")
    lines += ["", "Real pairs (as `infer` reads them): the full-scale common σ, the joint fit on the finest scales "
              "(`fine`), each band's own σ brought to the full-scale level (its Nyquist gain), and what it is given.", "",
              "| scene | ratio | phase | common σ (gain) | fine σ | band: own σ (gain), halves, residual → given |",
              "|---|---|---|---|---|---|"]
    for r in real:
        each = "; ".join(f"{i + 1}: {o} ({g}), {h[0]}/{h[1]}, {res} → {'own' if ok else 'common'}"
                         for i, (o, g, h, res, ok) in enumerate(zip(r["own_sigma"], r["own_gain"], r["halves"],
                                                                    r["band_residual"], r["resolved"])))
        lines.append(f"| {r['scene']} | {r['ratio']} | {tuple(r['phase'])} | {r['common_sigma']} ({r['common_gain']}) | "
                     f"{r['fine_sigma']} | {each} |")
    (args.out / "mtf_per_band.md").write_text("\n".join(lines) + "\n")
    with open(args.out / "mtf_per_band.jsonl", "w") as f:
        for r in rows + real:
            f.write(json.dumps(stamped({**r, "cpu": machine, "commit": at})) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
