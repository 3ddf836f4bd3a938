"""A trial of per-band MTF gains from the pair alone (issue 32, item 3), kept as a negative result.

    .venv/bin/python benchmarks/mtf_per_band_trial.py [--out benchmarks/results]

`physics.mtf_estimate` fits one blur for every band. Per band, the pan cannot be degraded by each
band's own blur and compared with that band alone: the pan mixes every band, and the others'
content biases a single-band fit (found 10-19 % too blurry on 2026-12-23). The model tried here
keeps the pan degraded once, at a common blur σ_c = F·σ̂ above every band's (σ̂ the common estimate,
F = 1.9), and brings each MS band to σ_c at the MS scale: band c blurred by a Gaussian of variance
(σ_c² − σ_c,band²)/r² LR pixels², then `A_SR(pan; σ_c) ≈ Σ_c w_c blur(ms_c) + b`. Each band's σ is
searched on a grid of 15 (0.5 σ̂ … F σ̂; the normal equations of all candidates precomputed, so a
coordinate descent over the bands is cheap), refined by a parabola. The MS-scale blur of an
aliased band is not the pan-scale blur decimated, and that approximation is of the size of the
differences sought. On synthetic pairs (`experiments.synthetic`, a pan of uneven band weights;
noise-free and with noise 0.003) it tells the blurrier NIR from the rest, but the worst band of a
pair comes back 25-35 % off, on pairs of equal blurs too, where the common estimate is within a
few percent for every band (table): it does not resolve per-band gains well enough to be used.
Not shipped; kept so the next attempt starts from a measured baseline. CPU and commit recorded.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from datetime import date
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mtf_estimates import commit, cpu  # noqa: E402

from pansharp_cli.experiments.synthetic import synthetic_hrms  # noqa: E402
from pansharp_cli.physics import kernels, mtf_estimate  # noqa: E402
from pansharp_cli.physics.operators import a_sr_on  # noqa: E402
from pansharp_cli.tiling.grid import Grid, gaussian_at_centres  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GAIN_SETS = {"QuickBird-like (NIR blurrier)": (0.34, 0.32, 0.30, 0.22, 0.28, 0.36, 0.25, 0.30),
             "equal": (0.3,) * 8, "wide (0.15-0.45)": (0.45, 0.35, 0.25, 0.15, 0.40, 0.30, 0.20, 0.45)}
CASES = ((4, 4, 1), (8, 4, 1), (4, 2, 1), (4, 4, 2), (8, 2, 3), (4, 4, 4))  # bands, ratio, seed
NOISES = (0.0, 0.003)
FACTOR, PREFILTER, CANDIDATES = 1.9, 0.5, 15  # the best of a sweep of F 1.4-3.2 and prefilters 0.25-2 LR px²


def simulated(bands: int, ratio: int, gains, noise: float, size: int = 384, seed: int = 1):
    """``(ms (C, h, w), pan (1, H, W), true σ per band)``, Gaussian ``noise`` on both: bands > 4
    mix a second scene in."""
    x = synthetic_hrms(size, seed=seed, bands=4)
    if bands > 4:
        x2 = synthetic_hrms(size, seed=seed + 50, bands=4)
        x = np.concatenate([0.7 * x + 0.3 * x2, 0.5 * x[::-1] + 0.5 * x2])[:bands]
    xt = torch.from_numpy(np.ascontiguousarray(x[:bands])).float()[None]
    sig = tuple(kernels.sigma_from_gain(g, ratio) for g in gains[:bands])
    ms = a_sr_on(xt, sig, Grid(ratio))[0]
    w = torch.rand(bands, generator=torch.Generator().manual_seed(seed)) + 0.2
    pan = (xt[0] * (w / w.sum())[:, None, None]).sum(0, keepdim=True)
    g = torch.Generator().manual_seed(seed + 9)
    return ms + noise * torch.randn(ms.shape, generator=g), pan + noise * torch.randn(pan.shape, generator=g), sig


def lr_blur(ms: torch.Tensor, var: float) -> torch.Tensor:
    """``(C, h, w)`` blurred by a Gaussian of variance ``var`` LR pixels² (reflect padding)."""
    if var <= 1e-6:
        return ms
    rad = max(1, math.ceil(3 * math.sqrt(var)))
    d = torch.arange(-rad, rad + 1, dtype=torch.float64)
    t = torch.exp(-d * d / (2 * var))
    t = (t / t.sum()).to(ms.dtype)
    c = ms.shape[0]
    p = F.pad(ms[None], (rad,) * 4, mode="reflect")
    p = F.conv2d(p, t.view(1, 1, 1, -1).repeat(c, 1, 1, 1), groups=c)
    return F.conv2d(p, t.view(1, 1, -1, 1).repeat(c, 1, 1, 1), groups=c)[0]


def per_band(ms: torch.Tensor, pan: torch.Tensor, ratio: int, sigma0: float) -> list[float]:
    c, h, w = ms.shape
    sc = sigma0 * FACTOR
    cands = sigma0 * np.geomspace(0.5, FACTOR * 0.995, CANDIDATES)
    radius = kernels.kernel_radius(sc)
    pad = radius + ratio + 1
    y = gaussian_at_centres(F.pad(pan[None].float(), (pad,) * 4, mode="reflect"), sc, ratio, (0.0, 0.0), radius, h, w)
    y = lr_blur(y[0].double(), PREFILTER)[0]  # a common low-pass at the MS scale, on both sides, tempers the aliasing
    reach = -(-(radius + ratio + 1) // ratio) + 1
    keep = torch.zeros(h, w, dtype=torch.bool)
    keep[reach:-reach, reach:-reach] = True
    cols = [lr_blur(lr_blur(ms.double(), (sc ** 2 - s ** 2) / ratio ** 2), PREFILTER)[:, keep] for s in cands]
    x = torch.cat([torch.stack(cols, 1).reshape(c * CANDIDATES, -1), torch.ones(1, int(keep.sum()), dtype=torch.float64)])
    yk = y[keep]
    gram, cy, yy = x @ x.T, x @ yk, yk @ yk

    def rss(sel):
        idx = torch.tensor([b * CANDIDATES + k for b, k in enumerate(sel)] + [c * CANDIDATES])
        a, b = gram[idx][:, idx], cy[idx]
        return float(yy - b @ torch.linalg.solve(a, b))

    sel = [int(np.argmin(abs(cands - sigma0)))] * c
    for _ in range(4):
        before = list(sel)
        for b in range(c):
            sel[b] = int(np.argmin([rss(sel[:b] + [k] + sel[b + 1:]) for k in range(CANDIDATES)]))
        if sel == before:
            break
    out = []
    for b in range(c):
        res = np.array([rss(sel[:b] + [k] + sel[b + 1:]) for k in range(CANDIDATES)])
        _, v = mtf_estimate._vertex(np.log(cands), res)
        out.append(math.exp(v))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    rows = []
    for label, gains in GAIN_SETS.items():
        for noise in NOISES:
            for bands, ratio, seed in CASES:
                ms, pan, truth = simulated(bands, ratio, gains, noise, seed=seed)
                valid = (torch.ones(ms.shape[1:], dtype=torch.bool), torch.ones(pan.shape[1:], dtype=torch.bool))
                common = mtf_estimate.estimate([(ms, valid[0], pan, valid[1])], ratio)
                found = per_band(ms, pan, ratio, common.sigma)
                rows.append({"gains": label, "noise": noise, "bands": bands, "ratio": ratio, "seed": seed,
                             "true_sigma": [round(v, 3) for v in truth], "common_sigma": round(common.sigma, 3),
                             "per_band_sigma": [round(v, 3) for v in found],
                             "error_percent": [round(100 * (f / t - 1), 1) for f, t in zip(found, truth)],
                             "common_error_percent": [round(100 * (common.sigma / t - 1), 1) for t in truth]})
    machine, at = cpu(), commit()
    args.out.mkdir(parents=True, exist_ok=True)
    lines = [f"# Per-band MTF from the pair: a trial, not shipped ({date.today().isoformat()})", "",
             f"CPU: {machine}, commit {at}. Command: `python benchmarks/mtf_per_band_trial.py` (method: its docstring). "
             "σ in pan pixels, noise-free synthetic pairs.", "",
             f"Per-band σ against the truth, over {len(CASES)} pairs × noise {NOISES} per set of gains: the "
             "errors (%) of the trial's σ per band, and of the common estimate taken for every band.", "",
             "| gains | trial: mean abs | 90th pct | max | bias | common: mean abs | max |", "|---|---|---|---|---|---|---|"]
    for label in GAIN_SETS:
        e = np.array([v for r in rows if r["gains"] == label for v in r["error_percent"]])
        c = np.array([v for r in rows if r["gains"] == label for v in r["common_error_percent"]])
        lines.append(f"| {label} | {np.abs(e).mean():.1f} | {np.percentile(np.abs(e), 90):.1f} | {np.abs(e).max():.1f} | "
                     f"{e.mean():+.1f} | {np.abs(c).mean():.1f} | {np.abs(c).max():.1f} |")
    (args.out / "mtf_per_band_trial.md").write_text("\n".join(lines) + "\n")
    with open(args.out / "mtf_per_band_trial.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps({**r, "cpu": machine, "commit": at}) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
