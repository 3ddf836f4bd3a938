"""``score --plot``: each metric per file as a bar chart, one panel per metric."""

from __future__ import annotations

import io
import math
from pathlib import Path

from ..errors import PansharpError
from ..io.fsutil import atomic_file
from ..io.ownership import software

# The panels drawn, in order, with their label and whether higher is better.
PANELS = (("hqnr", "HQNR", True), ("d_lambda_k", "D_λ(K)", False), ("d_s", "D_s", False),
          ("rqnr", "RQNR", True), ("d_s_r", "D_S^R", False), ("r_q2n", "R-Q2n", True),
          ("r_sam", "R-SAM (°)", False), ("r_ergas", "R-ERGAS", False), ("d_rho", "D_ρ", False),
          ("qnr", "QNR (classic)", True), ("qnr_paper", "QNR (paper)", True),
          ("psnr", "PSNR (dB)", True), ("ergas", "ERGAS", False), ("sam", "SAM (°)", False),
          ("q2n", "Q2n", True), ("scc", "SCC", True))


def labels(paths: list[str], n: int = 28) -> list[str]:
    """The shortest trailing part of each path that tells the files apart (``gs/t1.tif`` and
    ``hcs/t1.tif`` for ``fused/gs/t1.tif`` and ``fused/hcs/t1.tif``; the basename when it is
    unique), cut to its last ``n`` characters."""
    parts = [Path(p).parts or (p,) for p in paths]
    depth = 1
    while depth < max(len(q) for q in parts):
        tails = [q[-depth:] for q in parts]
        if len(set(tails)) == len(tails):
            break
        depth += 1
    out = []
    for q in parts:
        name = str(Path(*q[-depth:]))
        out.append(name if len(name) <= n else "…" + name[-(n - 1):])
    return out


def plot_scores(records: list[dict], png: Path, overwrite: bool = False) -> Path:
    """Draw every metric present in ``records`` (``score_job`` records), one horizontal bar per
    file, the best file's bar highlighted; written atomically to ``png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(k, label, hib) for k, label, hib in PANELS if any(r.get(k) is not None for r in records)]
    if not panels:
        raise PansharpError(f"{png}: no metric to plot (every value is null)")
    if any(r.get("q2n") is not None for r in records):
        name = records[0].get("config", {}).get("q2n_name", "Q2n")
        panels = [(k, name if k == "q2n" else label, hib) for k, label, hib in panels]
    cols = min(4, len(panels))
    rows = math.ceil(len(panels) / cols)
    names = labels([r["path"] for r in records])
    height = max(2.2, 0.28 * len(records) + 1.2)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, height * rows), squeeze=False)
    for ax, (key, label, hib) in zip(axes.flat, panels):
        vals = [r.get(key) for r in records]
        known = [v for v in vals if v is not None]
        best = (max(known) if hib else min(known)) if known else None
        ys = list(range(len(records)))[::-1]
        ax.barh(ys, [v if v is not None else 0 for v in vals],
                color=["tab:green" if v is not None and v == best else "tab:gray" for v in vals])
        for y, v in zip(ys, vals):
            ax.text(v if v is not None else 0, y, f" {v:.4g}" if v is not None else " n/a", va="center", fontsize=8)
        ax.set_yticks(ys, names, fontsize=8)
        ax.set_title(f"{label} ({'higher' if hib else 'lower'} is better)", fontsize=9)
        ax.margins(x=0.25)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle("pansharp score: green is the best file per metric", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()  # encoded in memory: a full disk then fails in one plain write
    try:
        fig.savefig(buf, format="png", dpi=110, metadata={"Software": software()})
    finally:
        plt.close(fig)
    with atomic_file(png, overwrite) as tmp:
        tmp.write_bytes(buf.getvalue())
    return png
