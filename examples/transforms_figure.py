"""The paper's transformation figure: each subgroup's random transforms of one real tile.

    .venv/bin/python examples/transforms_figure.py [OUT.png] [--range-fraction 0.1] [--seed 0]

Uses tile Atlanta_nadir42_tile000 of ../shared/data/spacenet4-subset (the pan-sharpened product,
resized to 256 px, natural colours); without that folder, a synthetic scene, and says so.
Each row is a subgroup of SPEC §2, each column one draw from its default (10 %) ranges.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from pansharp_cli.transforms.groups import GROUPS, Group, warp
from pansharp_cli.io.rasters import open_raster, radiometry, read_window
from pansharp_cli.physics.resample import resize

ROOT = Path(__file__).resolve().parents[1]
TILE = ROOT.parent / "shared" / "data" / "spacenet4-subset" / "Pan-Sharpen" / "Pan-Sharpen_Atlanta_nadir42_tile000.tif"


def load_tile(size: int) -> tuple[torch.Tensor, str]:
    if TILE.is_file():
        with open_raster(TILE) as ds:
            a = radiometry(ds, TILE).to_unit(read_window(ds, None, TILE))
        x, label = torch.from_numpy(a)[None], f"SpaceNet-4 {TILE.stem.split('_', 1)[1]}"
    else:
        from pansharp_cli.experiments.synthetic import synthetic_hrms
        print("../shared/data not found: using a SYNTHETIC scene")
        x, label = torch.from_numpy(synthetic_hrms(size, 0))[None], "synthetic scene (not real imagery)"
    return resize(x, (size, size)).clamp(0, 1), label


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", default=str(ROOT / "demo-out" / "transforms.png"))
    ap.add_argument("--range-fraction", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--draws", type=int, default=4)
    args = ap.parse_args()
    x, label = load_tile(256)
    rgb = lambda t: np.clip(t[0, [2, 1, 0]].permute(1, 2, 0).numpy() * 2.2, 0, 1)  # noqa: E731
    gen = torch.Generator().manual_seed(args.seed)
    fig, axes = plt.subplots(len(GROUPS), args.draws + 1, figsize=(2 * (args.draws + 1), 2 * len(GROUPS)))
    for i, name in enumerate(GROUPS):
        g = Group(name, args.range_fraction)
        axes[i, 0].imshow(rgb(x))
        axes[i, 0].set_ylabel(name, fontsize=11)
        for j in range(args.draws):
            axes[i, j + 1].imshow(rgb(warp(x, g.sample(256, 256, gen))))
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0, 0].set_title("original")
    fig.suptitle(f"{label}: T_g = K' R K^-1, range fraction {args.range_fraction}, seed {args.seed}")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
