"""Reproduce the paper's inpainting study on Urban100 (70 % of the pixels masked).

    .venv/bin/python examples/reproduce_inpainting.py [--budget small|paper] [--work runs/inpainting]
        [--out docs/results]

The same group and EI loss as pansharpening, through another operator: `inpainting.InpaintingPhysics`
(`y = M ⊙ x`, a fixed seeded mask per image) with the library's `MCLoss`, `EILoss` and the oracle
`SupervisedLoss`, on a 4-level U-Net (`experiments.inpainting.UNet`). Methods: MC, oracle supervised, and shift,
rotation, pan-tilt, similarity and perspective EI (MC + EI), each at 10 % and 100 % of the
transform ranges. Data: `../shared/data/urban100-256` (100 RGB crops of 256 px), split 90 train
/ 10 test by a seeded permutation of the sorted names. Writes OUT/inpainting.md (PSNR and SSIM
on the 10 test images, beside the paper's numbers) and OUT/inpainting.png (one test image, every
method).

Budgets: `small` (2 CPU cores, 21 minutes on 2026-12-15): U-Net with 16 base features, trained
on one random 128-pixel crop per image and step (the image and its mask cropped together), 20
epochs (1800 steps at batch 1), seed 0. `paper`: whole 256-pixel images, 2000 epochs (the paper's), for
a GPU. Adam lr 1e-3, weight decay 1e-8 (the paper's). Evaluation always on the whole test images.
Resumable: each run checkpoints every epoch (safetensors) and resumes; finished runs are kept.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pansharp_cli.learn import checkpoint

from pansharp_cli.metrics import indices as metrics
from pansharp_cli.learn.competitors import SupervisedLoss
from pansharp_cli.io.fsutil import atomic_file, write_json
from pansharp_cli.transforms.groups import Group
from pansharp_cli.experiments.inpainting import InpaintingPhysics, load_rgb, random_mask
from pansharp_cli.learn.losses import CompositeLoss, EILoss, LossContext, MCLoss
from pansharp_cli.experiments.inpainting import UNet
from pansharp_cli.learn.nets import count_parameters

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT.parent / "shared" / "data" / "urban100-256"
BUDGETS = {"small": {"epochs": 20, "crop": 128, "base": 16}, "paper": {"epochs": 2000, "crop": 0, "base": 32}}
MASKED = 0.7
GROUPS = ("shift", "rotation", "pan-tilt", "similarity", "perspective")
# SPEC.md §8: PSNR / SSIM on Urban100, 70 % masked (the 10 % ranges; pan-tilt 100 %: 26.71 dB).
PAPER = {"MC": (7.14, 0.076), "oracle supervised": (24.97, 0.838), "shift EI 10 %": (26.47, 0.865),
         "rotation EI 10 %": (26.29, 0.861), "pan-tilt EI 10 %": (27.52, 0.887),
         "similarity EI 10 %": (27.63, 0.890), "perspective EI 10 %": (27.67, 0.889), "pan-tilt EI 100 %": (26.71, None)}


def methods() -> list[tuple[str, str, str | None, float]]:
    """``(label, slug, group, range fraction)``; group None: MC alone; "oracle": supervised."""
    rows = [("MC", "mc", None, 0.0), ("oracle supervised", "oracle", "oracle", 0.0)]
    for a in (0.1, 1.0):
        rows += [(f"{g} EI {int(a * 100)} %", f"{g}-{int(a * 100)}", g, a) for g in GROUPS]
    return rows


def load_data(src: Path, n_test: int, seed: int = 0) -> tuple[dict[str, list], list[str]]:
    """Images and fixed masks, split by a seeded permutation of the sorted file names."""
    files = sorted(src.glob("*.png"))
    if len(files) <= n_test:
        sys.exit(f"{src}: {len(files)} PNG images, need more than {n_test}")
    order = torch.randperm(len(files), generator=torch.Generator().manual_seed(seed)).tolist()
    test = sorted(order[-n_test:])
    split = {"train": [], "test": []}
    for i, f in enumerate(files):
        x = load_rgb(f)
        m = random_mask(x.shape[1], x.shape[2], MASKED, seed=10_000 + i)  # the image's own fixed mask
        split["test" if i in test else "train"].append((f.name, x, m))
    return split, [f.name for f in files]


def crop(x: torch.Tensor, m: torch.Tensor, size: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    if not size or size >= min(x.shape[-2:]):
        return x, m
    i = int(torch.randint(0, x.shape[-2] - size + 1, (1,), generator=gen))
    j = int(torch.randint(0, x.shape[-1] - size + 1, (1,), generator=gen))
    return x[..., i:i + size, j:j + size], m[..., i:i + size, j:j + size]


def build_loss(group: str | None, fraction: float) -> CompositeLoss:
    if group == "oracle":
        return CompositeLoss([SupervisedLoss()])
    parts = [MCLoss()]
    if group is not None:
        parts.append(EILoss(Group(group, fraction)))
    return CompositeLoss(parts)


def train_run(run: Path, group: str | None, fraction: float, train: list, args: argparse.Namespace) -> tuple[UNet, dict]:
    """Train (or resume, or load) one method; returns the network and its record."""
    weights, ckpt = run / "model.safetensors", run / "checkpoint.safetensors"
    torch.manual_seed(args.seed)
    net = UNet(3, base=args.base, levels=4)
    if weights.is_file():
        tensors, meta = checkpoint.load(weights)
        net.load_state_dict(checkpoint.unprefixed("model", tensors))
        return net.eval(), meta["record"]
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-8)
    gen, epoch, seconds, losses = torch.Generator().manual_seed(args.seed + 1), 0, 0.0, []
    if ckpt.is_file():
        tensors, meta = checkpoint.load(ckpt)
        net.load_state_dict(checkpoint.unprefixed("model", tensors))
        checkpoint.restore_optimizer(opt, "optim", tensors, meta)
        gen.set_state(tensors["rng.gen"])
        epoch, seconds, losses = meta["epoch"], meta["seconds"], meta["losses"]
    loss = build_loss(group, fraction)
    run.mkdir(parents=True, exist_ok=True)
    while epoch < args.epochs:
        t0 = time.perf_counter()
        order = torch.randperm(len(train), generator=torch.Generator().manual_seed(args.seed * 1_000_003 + epoch))
        total = 0.0
        net.train()
        for k in order.tolist():
            x, m = crop(train[k][1][None], train[k][2], args.crop, gen)
            ph = InpaintingPhysics(m)
            terms = loss(LossContext(net, ph.A(x), None, ph, gen, ref=x))
            value = sum(terms.values())
            opt.zero_grad(set_to_none=True)
            value.backward()
            opt.step()
            total += float(value.detach())
        epoch += 1
        seconds += time.perf_counter() - t0
        losses.append(total / len(train))
        print(f"  {run.name}: epoch {epoch}/{args.epochs}, loss {losses[-1]:.5f}, {seconds:.0f} s", flush=True)
        opt_t, opt_meta = checkpoint.optimizer_tensors(opt, "optim")
        checkpoint.save(ckpt, checkpoint.prefixed("model", net.state_dict()) | opt_t | {"rng.gen": gen.get_state()},
                        opt_meta | {"epoch": epoch, "seconds": seconds, "losses": losses})
    record = {"epochs": epoch, "steps": epoch * len(train), "seconds": seconds, "losses": losses}
    checkpoint.save(weights, checkpoint.prefixed("model", net.state_dict()),
                    {"kind": "weights", "model": {"unet": {"channels": 3, "base": args.base, "levels": 4}},
                     "record": record})
    ckpt.unlink(missing_ok=True)
    return net.eval(), record


def evaluate(net: UNet, test: list) -> tuple[list[float], list[float], list[torch.Tensor]]:
    """PSNR and SSIM of ``clip(f(M ⊙ x), 0, 1)`` against ``x`` per test image, and the outputs."""
    psnrs, ssims, outs = [], [], []
    with torch.no_grad():
        for _, x, m in test:
            out = net((x[None] * m)).clamp(0, 1)
            psnrs.append(float(metrics.psnr(out, x[None])[0]))
            ssims.append(float(metrics.ssim(out, x[None])[0]))
            outs.append(out[0])
    return psnrs, ssims, outs


def figure(test: list, outputs: dict[str, torch.Tensor], png: Path, index: int = 0) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    name, x, m = test[index]
    panels = [("ground truth", x), ("measured (70 % masked)", (x * m)[0])] + list(outputs.items())
    cols = 7
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.4 * rows))
    for ax in axes.flat:
        ax.axis("off")
    for ax, (title, img) in zip(axes.flat, panels):
        ax.imshow(img.permute(1, 2, 0).clamp(0, 1).numpy())
        ax.set_title(title, fontsize=7)
    fig.suptitle(f"Urban100 {name}", fontsize=8)
    fig.tight_layout()
    with atomic_file(png, overwrite=True) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def paired(a: list[float], b: list[float]) -> str:
    """``a − b`` per test image: mean ± standard error, and on how many images ``a`` is higher."""
    d = np.asarray(a) - np.asarray(b)
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0
    return f"{d.mean():+.2f} ± {se:.2f} dB, higher on {int((d > 0).sum())} of {len(d)} images"


def claims(psnr: dict[str, float], per_image: dict[str, list[float]] | None = None) -> list[str]:
    """The paper's inpainting claims (SPEC.md §8), checked on this run's mean PSNR; with the
    per-image values, each group's paired difference from shift (the test images differ far
    more from each other than the methods do)."""
    out = []
    for a in (10, 100):
        ei = {g: psnr.get(f"{g} EI {a} %") for g in GROUPS}
        if any(v is None for v in ei.values()):
            continue
        lost = [g for g in GROUPS[1:] if ei[g] <= ei["shift"]]
        pairs = ""
        if per_image:
            pairs = " Paired against shift: " + "; ".join(
                f"{g} {paired(per_image[f'{g} EI {a} %'], per_image[f'shift EI {a} %'])}" for g in GROUPS[1:]) + "."
        out.append(f"- **Every group beats shift ({a} % ranges)**: {'held' if not lost else 'did not hold'}: shift "
                   f"{ei['shift']:.2f} dB; " + ", ".join(f"{g} {ei[g]:.2f}" for g in GROUPS[1:]) + "." + pairs)
    if "MC" in psnr:
        eis = {k: v for k, v in psnr.items() if " EI " in k}
        if eis:
            worst = min(eis, key=eis.get)
            out.append(f"- **EI beats MC**: {'held' if eis[worst] > psnr['MC'] else 'did not hold'}: MC "
                       f"{psnr['MC']:.2f} dB, the weakest EI row ({worst}) {eis[worst]:.2f} dB.")
    if "oracle supervised" in psnr:
        best = max((k for k in psnr if " EI " in k), key=psnr.get, default=None)
        if best:
            out.append(f"- **The best EI reaches the oracle (the paper: above it)**: "
                       f"{'held' if psnr[best] >= psnr['oracle supervised'] else 'did not hold'}: oracle "
                       f"{psnr['oracle supervised']:.2f} dB, {best} {psnr[best]:.2f} dB.")
    pairs = [(g, psnr.get(f"{g} EI 10 %"), psnr.get(f"{g} EI 100 %")) for g in GROUPS]
    pairs = [(g, a, b) for g, a, b in pairs if a is not None and b is not None]
    if pairs:
        worse = [g for g, a, b in pairs if b < a]
        out.append(f"- **Full ranges are worse than 10 % ranges**: "
                   f"{'held' if len(worse) == len(pairs) else 'held for ' + ', '.join(worse) if worse else 'did not hold'}"
                   ": " + ", ".join(f"{g} {a:.2f} → {b:.2f}" for g, a, b in pairs) + " dB (10 % → 100 %)."
                   + (" Paired, 100 % minus 10 %: " + "; ".join(
                       f"{g} {paired(per_image[f'{g} EI 100 %'], per_image[f'{g} EI 10 %'])}" for g, _, _ in pairs)
                      + "." if per_image else ""))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", choices=sorted(BUDGETS), default="small")
    ap.add_argument("--epochs", type=int)
    ap.add_argument("--crop", type=int, help="training crop side (0: whole images)")
    ap.add_argument("--base", type=int, help="U-Net base features")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--test", type=int, default=10, help="test images (the paper: 10 of 100)")
    ap.add_argument("--only", help="comma-separated method slugs (default: all)")
    ap.add_argument("--source", type=Path, default=SRC)
    ap.add_argument("--work", type=Path, default=ROOT / "runs" / "inpainting")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    args = ap.parse_args(argv)
    b = BUDGETS[args.budget]
    args.epochs = args.epochs or b["epochs"]
    args.crop = b["crop"] if args.crop is None else args.crop
    args.base = args.base or b["base"]
    if not args.source.is_dir():
        sys.exit(f"{args.source}: not found (this reproduction needs the Urban100 crops)")
    split, _ = load_data(args.source, args.test)
    rows = [r for r in methods() if args.only is None or r[1] in args.only.split(",")]
    t0 = time.perf_counter()
    results, outputs = [], {}
    for label, slug, group, fraction in rows:
        run = args.work / f"{slug}-s{args.seed}"
        print(f"{label}: {run}", flush=True)
        net, record = train_run(run, group, fraction, split["train"], args)
        p, s, outs = evaluate(net, split["test"])
        results.append({"label": label, "slug": slug, "psnr": p, "ssim": s, "record": record})
        outputs[label] = outs[0]
    minutes = (time.perf_counter() - t0) / 60
    write_json(args.work / "results.json", {"results": results, "test": [n for n, _, _ in split["test"]]})
    args.out.mkdir(parents=True, exist_ok=True)
    figure(split["test"], outputs, args.out / "inpainting.png")
    cmd = shlex.join(["python", "examples/reproduce_inpainting.py", *sys.argv[1:]])
    n_params = count_parameters(UNet(3, base=args.base, levels=4))
    lines = [
        "# Reproducing the paper's inpainting study (Urban100, 70 % masked)", "",
        f"Written by `examples/reproduce_inpainting.py` on {time.strftime('%Y-%m-%d')} ({platform.machine()}, "
        f"{torch.get_num_threads()} threads, torch {torch.__version__}). Command: `{cmd}` (budget `{args.budget}`; "
        f"training, all runs: {sum(r['record']['seconds'] for r in results) / 60:.0f} min; this invocation: "
        f"{minutes:.0f} min, finished runs are loaded, not retrained).", "",
        f"- Data: `{args.source}` ({len(split['train'])} train / {len(split['test'])} test images of {split['test'][0][1].shape[-1]} px, split by a "
        f"seeded permutation; test: {', '.join(n for n, _, _ in split['test'])}); 70 % of the pixels hidden by a "
        "fixed mask per image (seeded, shared by the three channels), noiseless.",
        f"- Network: U-Net, 4 levels, {args.base} base features ({n_params:,} parameters), output y + u(y). "
        f"Adam lr 1e-3, weight decay 1e-8, batch 1, {args.epochs} epochs of {len(split['train'])} steps, "
        + (f"one random {args.crop}-px crop per image and step" if args.crop else "whole images") + f", seed {args.seed}.",
        "- Losses: MC `‖M f(y) − y‖²`; EI adds `‖f(M T_g x̂) − T_g x̂‖²` with one transform per step (the "
        "library's `EILoss`, the same code as pansharpening); oracle: `‖f(y) − x‖²`.",
        "- Metrics on the whole test images, output clipped to [0, 1]: PSNR (data range 1, all channels) and "
        "SSIM (Gaussian window 11, σ 1.5, per channel then averaged), mean ± standard deviation over the test "
        "images. The paper's numbers are its full-size Urban100 images after 2000 epochs (SPEC.md §8).", "",
        "| method | PSNR (dB) | SSIM | training (s) | final loss | paper: PSNR | SSIM |", "|---|---|---|---|---|---|---|"]
    for r in results:
        pp = PAPER.get(r["label"], (None, None))
        sd = (lambda v: float(np.std(v, ddof=1)) if len(v) > 1 else 0.0)  # noqa: E731
        lines.append(f"| {r['label']} | {np.mean(r['psnr']):.2f} ± {sd(r['psnr']):.2f} | "
                     f"{np.mean(r['ssim']):.3f} ± {sd(r['ssim']):.3f} | {r['record']['seconds']:.0f} | "
                     f"{r['record']['losses'][-1]:.5f} | {'' if pp[0] is None else f'{pp[0]:.2f}'} | "
                     f"{'' if pp[1] is None else f'{pp[1]:.3f}'} |")
    lines += ["", "![one test image, every method](inpainting.png)", "", "## The paper's claims in this run", ""]
    lines += claims({r["label"]: float(np.mean(r["psnr"])) for r in results}, {r["label"]: r["psnr"] for r in results})
    text = "\n".join(lines)
    with atomic_file(args.out / "inpainting.md", overwrite=True) as tmp:
        tmp.write_text(text + "\n")
    print(text)
    print(json.dumps({"minutes": round(minutes, 2)}))


if __name__ == "__main__":
    main()
