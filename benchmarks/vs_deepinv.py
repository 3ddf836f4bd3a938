"""Speed side by side with the reference implementation (deepinv 0.5), in one process.

    # a venv with deepinv (it needs torchvision, which the tool's own torch lacks) and this tool:
    python3 -m venv /tmp/bench-venv
    /tmp/bench-venv/bin/pip install torch==2.14.1 torchvision==0.29.1 deepinv==0.5.0
    /tmp/bench-venv/bin/pip install -e .
    /tmp/bench-venv/bin/python benchmarks/vs_deepinv.py [--threads 2] [--repeats 5] [--sizes 256,1024]
        [--scene4k PATH_MS PATH_PAN] [--out benchmarks]

Both sides are built the same way: PanNet with 32 features and 4 residual blocks (no batch
norm), the Gaussian MTF with σ = 4 at ratio 4, batch 1, Adam, EI under pan-tilt homographies
(±9°, the tool's default 10 % range; in deepinv a `Homography` with every other parameter
fixed, `no_grad=True`). deepinv: `physics.Pansharpen(filter="gaussian")`, `models.PanNet`
over `ResNet(32, 4, batch_norm=False)`, `loss.MCLoss` + `loss.EILoss`. The measures are
interleaved (deepinv, pansharp, deepinv, …) with the same threads; each figure is a median.
Without deepinv the pansharp side runs alone and says so. Also measured: the network forward
in pan Mpx/s, a 3×3 32→32 convolution in GFLOP/s (the machine's ceiling for this network,
about 152 kFLOP per pan pixel), `pansharp infer` end to end on a 4k² scene with the default
model, and `pansharp score` on a 1024² image. Writes OUT/results/vs_deepinv.jsonl and the table
in OUT/README.md (between its markers).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import SHIPPED_ALONE, cpu, cpus, make_scene, source_arrays, stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- vs_deepinv:begin -->", "<!-- vs_deepinv:end -->"


def _median(f, repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        f()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def pannet_flops(bands: int = 4, features: int = 32, blocks: int = 4) -> float:
    """Multiply-adds × 2 of the convolutions, per pan pixel."""
    convs = [(bands + 1, features)] + [(features, features)] * (2 * blocks) + [(features, bands)]
    return sum(2 * 9 * a * b for a, b in convs)


def conv_gflops(size: int, repeats: int) -> float:
    conv = torch.nn.Conv2d(32, 32, 3, padding=1)
    x = torch.rand(1, 32, size, size).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        t = _median(lambda: conv(x), repeats)
    return 2 * 9 * 32 * 32 * size * size / t / 1e9


# ---------------------------------------------------------------- pansharp


class Ours:
    def __init__(self, size: int, loss: str):
        from pansharp_cli.physics import operators as physics, kernels, spectral
        from pansharp_cli.learn.losses import TrainPhysics
        from pansharp_cli.learn.nets import PanNet, PanNetConfig, highpass_size
        from pansharp_cli.learn.objectives import build_loss

        torch.manual_seed(0)
        mtf = kernels.MTF(ratio=4)
        self.net = PanNet(PanNetConfig(bands=4, ratio=4, highpass=highpass_size(size)))
        self.phys = TrainPhysics(4, mtf.ms_kernel(4), mtf.pan_kernel(), spectral.srf_average(4).float())
        self.loss = build_loss(loss, "pan-tilt", 0.1, 1.0, bands=4)
        self.opt = torch.optim.Adam(self.net.parameters(), 1e-3)
        x = torch.rand(1, 4, size, size)
        self.ms = physics.a_sr(x, mtf.ms_kernel(4), 4)
        self.pan = x.mean(1, keepdim=True)
        self.gen, self.dev_gen = torch.Generator().manual_seed(1), torch.Generator().manual_seed(2)

    def step(self) -> None:
        from pansharp_cli.learn.losses import LossContext

        ctx = LossContext(self.net, self.ms, self.pan, self.phys, self.gen, self.dev_gen, None)
        total = sum(self.loss(ctx).values())
        self.opt.zero_grad(set_to_none=True)
        total.backward()
        self.opt.step()

    def forward(self) -> None:
        with torch.inference_mode():
            self.net(self.ms, self.pan)


# ---------------------------------------------------------------- deepinv


class Theirs:
    def __init__(self, size: int):
        import deepinv as dinv
        from deepinv.models.multispectral import ResNet

        torch.manual_seed(0)
        self.dinv = dinv
        self.physics = dinv.physics.Pansharpen(img_size=(4, size, size), filter="gaussian", factor=4)
        self.model = dinv.models.PanNet(backbone_net=ResNet(32, 4, batch_norm=False), hrms_shape=(4, size, size),
                                        scale_factor=4, highpass_kernel_size=13)
        t = dinv.transform.Homography(theta_max=9.0, theta_z_max=0.0, zoom_factor_min=1.0, shift_max=0.0,
                                      skew_max=0.0, x_stretch_factor_min=1.0, y_stretch_factor_min=1.0)
        # The measurement is a TensorList (MS, pan): an MSE over both parts (torch's MSELoss and
        # dinv.metric.MSE do not take TensorLists in 0.5).
        self.mc = dinv.loss.MCLoss(metric=lambda a, b: sum(torch.nn.functional.mse_loss(u, v) for u, v in zip(a, b)))
        self.ei = dinv.loss.EILoss(t, no_grad=True)
        self.opt = torch.optim.Adam(self.model.parameters(), 1e-3)
        x = torch.rand(1, 4, size, size)
        self.y = self.physics(x)

    def step(self) -> None:
        x_net = self.model(self.y, self.physics)
        loss = self.mc(self.y, x_net, self.physics) + self.ei(x_net, self.physics, self.model)
        self.opt.zero_grad(set_to_none=True)
        loss.mean().backward()
        self.opt.step()

    def forward(self) -> None:
        with torch.inference_mode():
            self.model(self.y, self.physics)


def _have_deepinv() -> bool:
    try:
        import deepinv  # noqa: F401
    except Exception:  # noqa: BLE001 - any import failure means: not available here
        return False
    return True


def _interleaved(pairs: list[tuple[str, callable]], repeats: int) -> dict[str, float]:
    """Medians of each callable, run in turn (a, b, a, b, …) after one warm-up each."""
    for _, f in pairs:
        f()
    times: dict[str, list[float]] = {name: [] for name, _ in pairs}
    for _ in range(repeats):
        for name, f in pairs:
            t = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in times.items()}


def _end_to_end(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", default="256,1024")
    ap.add_argument("--scene4k", nargs=2, type=Path, default=None, metavar=("MS", "PAN"),
                    help="a 4k² scene for infer (default: benchmarks/infer_scale.py's, made if missing)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    have = _have_deepinv()
    if not have:
        print("deepinv is not importable here: measuring pansharp alone (see the docstring for the venv)")
    rows = []
    flop = pannet_flops()
    ceiling = {s: conv_gflops(s, args.repeats) for s in (256, 1024)}
    print(f"3x3 32->32 conv, channels-last: {ceiling[256]:.0f} GFLOP/s at 256², {ceiling[1024]:.0f} at 1024²", flush=True)
    for size in map(int, args.sizes.split(",")):
        reps = args.repeats if size <= 512 else max(3, args.repeats // 2)
        ours_gdd, ours_mc = Ours(size, "gdd"), Ours(size, "mc")
        pairs = [("pansharp mc+ei", ours_mc.step), ("pansharp gdd+ei", ours_gdd.step)]
        theirs = Theirs(size) if have else None
        if theirs:
            pairs = [("deepinv mc+ei", theirs.step)] + pairs
        t = _interleaved(pairs, reps)
        for name in ("mc+ei", "gdd+ei"):
            ref = t.get("deepinv mc+ei")
            rows.append({"measure": f"training step, {name.upper().replace('+', ' + ')} pan-tilt", "size": size,
                         "deepinv": ref if name == "mc+ei" else None, "pansharp": t[f"pansharp {name}"],
                         "unit": "s", "ratio": (ref / t[f"pansharp {name}"]) if ref else None,
                         "per_mpx": t[f"pansharp {name}"] / (size * size / 1e6)})
        fw = [("pansharp", ours_gdd.forward)] + ([("deepinv", theirs.forward)] if theirs else [])
        t = _interleaved(fw, args.repeats)
        mpx = size * size / 1e6
        ours_rate = mpx / t["pansharp"]
        their_rate = mpx / t["deepinv"] if theirs else None
        rows.append({"measure": "network forward", "size": size, "deepinv": their_rate, "pansharp": ours_rate,
                     "unit": "Mpx/s", "ratio": ours_rate / their_rate if their_rate else None,
                     "of_ceiling": ours_rate * 1e6 * flop / (ceiling[256] * 1e9)})
        print(rows[-3:], flush=True)
    # end to end, pansharp only
    pansharp = str(Path(sys.executable).with_name("pansharp"))
    if args.scene4k:
        ms, pan = args.scene4k
    else:
        ms, pan = make_scene(Path("/tmp/pansharp-bench/scene4096"), 4096, source_arrays())
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "f.tif"
        secs = _end_to_end([pansharp, "infer", str(ms), "--pan", str(pan), "-o", str(out), "-q", "--device", "cpu",
                            *SHIPPED_ALONE])  # the shipped model alone (harness.SHIPPED_ALONE)
        rate = 4096 * 4096 / 1e6 / secs
        fwd256 = next(r["pansharp"] for r in rows if r["measure"] == "network forward" and r["size"] == 256) \
            if any(r["measure"] == "network forward" and r["size"] == 256 for r in rows) else None
        rows.append({"measure": "infer end to end, default model", "size": 4096, "deepinv": None, "pansharp": rate,
                     "unit": "Mpx/s", "ratio": None, "of_forward_256": rate / fwd256 if fwd256 else None})
        small = Path(tmp) / "s.tif"
        ms1, pan1 = make_scene(Path("/tmp/pansharp-bench/scene1024"), 1024, source_arrays())
        subprocess.run([pansharp, "infer", str(ms1), "--pan", str(pan1), "-o", str(small), "-q", "--method", "hcs"],
                       check=True)
        secs = statistics.median(_end_to_end([pansharp, "score", str(small), "--format", "json"]) for _ in range(3))
        rows.append({"measure": "score, every metric", "size": 1024, "deepinv": None, "pansharp": secs,
                     "unit": "s", "ratio": None})

    meta = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {cpus()} CPUs", "cpu": cpu(),
            "threads": args.threads, "torch": torch.__version__, "deepinv": _version("deepinv") if have else None,
            "conv_gflops_256": round(ceiling[256], 1), "conv_gflops_1024": round(ceiling[1024], 1),
            "pannet_kflop_per_px": round(flop / 1e3, 1)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results").mkdir(exist_ok=True)
    with open(args.out / "results" / "vs_deepinv.jsonl", "w") as f:
        for r in rows:
            # the version as deepinv_version: under "deepinv" it overwrote the row's deepinv timing (until 2026-12-25)
            f.write(json.dumps(stamped(r | {k: v for k, v in meta.items() if k != "deepinv"}
                                       | {"deepinv_version": meta["deepinv"]})) + "\n")
    table = _table(rows, meta, args)
    print(table)
    readme = args.out / "README.md"
    text = readme.read_text() if readme.is_file() else ""
    if BEGIN in text and END in text:
        text = text[: text.index(BEGIN)] + table + text[text.index(END) + len(END):]
    else:
        text = text + "\n" + table + "\n"
    readme.write_text(text)


def _fmt(v, unit: str) -> str:
    if v is None:
        return "—"
    return f"{v:.3f} s" if unit == "s" else f"{v:.2f} Mpx/s"


def _table(rows: list[dict], meta: dict, args) -> str:
    lines = [BEGIN, "",
             f"Measured {meta['date']} on {meta.get('cpu', 'an unnamed CPU')}, {meta['machine']}, {meta['threads']} threads, torch {meta['torch']}, "
             f"deepinv {meta['deepinv'] or 'not installed'}; medians. A 3×3 32→32 convolution (channels-last) ran "
             f"at {meta['conv_gflops_256']} GFLOP/s at 256² and {meta['conv_gflops_1024']} at 1024²; PanNet costs "
             f"{meta['pannet_kflop_per_px']} kFLOP per pan pixel.", "",
             "| measure | size | deepinv | pansharp | ratio | note |", "|---|---|---|---|---|---|"]
    for r in rows:
        note = ""
        if "of_ceiling" in r:
            note = f"{r['of_ceiling']:.0%} of the 256² conv ceiling"
        elif "of_forward_256" in r and r["of_forward_256"]:
            note = f"{r['of_forward_256']:.0%} of the 256² forward"
        elif "per_mpx" in r:
            note = f"{r['per_mpx']:.2f} s per Mpx"
        ratio = f"{r['ratio']:.2f}×" if r.get("ratio") else "—"
        lines.append(f"| {r['measure']} | {r['size']}² | {_fmt(r['deepinv'], r['unit'])} | "
                     f"{_fmt(r['pansharp'], r['unit'])} | {ratio} | {note} |")
    cmd = " ".join(["python", "benchmarks/vs_deepinv.py", *sys.argv[1:]])
    lines += ["", f"Command: `{cmd}` (in the venv of the docstring).", "", END]
    return "\n".join(lines)


def _version(name: str) -> str:
    from importlib.metadata import version
    return version(name)


if __name__ == "__main__":
    main()
