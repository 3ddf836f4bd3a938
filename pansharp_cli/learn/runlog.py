"""A training run's log: ``metrics.jsonl`` (one JSON object per line) and ``curve.png``.

Records: ``{"kind": "train", "step", "epoch", "lr", "loss", <terms>...}`` after every step and
``{"kind": "eval", "step", "epoch", "split": "test", "tiles", <metrics>...}`` after evaluations.
Steps count from 1; a record with step ``s`` describes the state after ``s`` optimiser steps.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import PansharpError
from ..io.fsutil import atomic_file

METRICS_FILE = "metrics.jsonl"
CURVE_FILE = "curve.png"


def append(run: Path, record: dict) -> None:
    with open(Path(run) / METRICS_FILE, "a") as f:
        f.write(json.dumps(record) + "\n")


def read(run: Path) -> list[dict]:
    """The records of a run. A last line cut short (the process was killed while appending it)
    is dropped; any other unreadable line is an error naming the file."""
    path = Path(run) / METRICS_FILE
    if not path.is_file():
        return []
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    records = []
    for i, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as e:
            if i == len(lines) - 1:
                break
            raise PansharpError(f"{path}: line {i + 1} is not JSON ({e})") from None
    return records


def truncate(run: Path, step: int) -> None:
    """Drop records after ``step`` (a resumed run replays them), atomically."""
    keep = [r for r in read(run) if r["step"] <= step]
    with atomic_file(Path(run) / METRICS_FILE, overwrite=True) as tmp:
        tmp.write_text("".join(json.dumps(r) + "\n" for r in keep))


def write_curve(run: Path) -> Path | None:
    """Plot the training loss (and its terms) and the evaluation metrics against the step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = read(run)
    train = [r for r in records if r["kind"] == "train"]
    evals = [r for r in records if r["kind"] == "eval"]
    if not train:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    ax = axes[0]
    steps = [r["step"] for r in train]
    terms = [k for k in train[-1] if k not in ("kind", "step", "epoch", "lr")]
    for k in terms:
        vals = [r.get(k, math.nan) for r in train]
        ax.plot(steps, vals, lw=1.5 if k == "loss" else 0.8, label=k)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_title("training loss (log scale)")
    ax.legend(fontsize=7)
    ax = axes[1]
    if evals:
        at = [r["step"] for r in evals]
        val = lambda k: [r.get(k) if r.get(k) is not None else math.nan for r in evals]  # noqa: E731
        qax = ax
        if "psnr" in evals[-1]:
            ax.plot(at, val("psnr"), marker="o", color="tab:blue", label="psnr (dB)")
            ax.set_ylabel("PSNR (dB)")
            qax = ax.twinx()
        for k, colour in (("qnr", "tab:orange"), ("qnr_paper", "tab:green")):
            if k in evals[-1]:
                qax.plot(at, val(k), marker="s", color=colour, label=k)
        qax.set_ylabel("QNR")
        ax.set_xlabel("step")
        ax.set_title(f"test split ({evals[-1].get('tiles', '?')} tiles)")
        lines = ax.get_lines() + (qax.get_lines() if qax is not ax else [])
        ax.legend(lines, [ln.get_label() for ln in lines], fontsize=7)
    else:
        ax.text(0.5, 0.5, "no evaluation yet", ha="center", va="center")
    fig.tight_layout()
    out = Path(run) / CURVE_FILE
    with atomic_file(out, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return out
