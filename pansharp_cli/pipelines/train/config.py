"""The settings of ``pansharp train`` (:class:`TrainConfig`, stored in a run's ``config.json``),
its report, the file names of a run folder, and the two ways a run ends early."""

from __future__ import annotations

import math
import subprocess
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

from ...choices import NOISE, TRAIN_SRF
from ...errors import PansharpError, UsageError
from ...learn.objectives import LOSSES
from ...physics import spectral
from ...transforms.groups import GROUPS

CONFIG_FILE, CHECKPOINT_FILE, WEIGHTS_FILE = "config.json", "checkpoint.safetensors", "model.safetensors"
DEFAULT_EPOCHS = 100
SEED_MAX = 2**63 - 1  # torch's generators take seeds in [0, 2**63)
Progress = Callable[[int, int, dict], None]  # (step, total, terms)


class TrainingInterrupted(PansharpError):
    """Ctrl-C or SIGTERM/SIGHUP during training; ``exit_code`` is ``128 + signal``. The
    checkpoint holds the last finished step (see :func:`_loop`)."""

    def __init__(self, message: str, exit_code: int = 130):
        super().__init__(message)
        self.exit_code = exit_code


class RunComplete(PansharpError):
    """``resume`` of a run that has already done all its steps (nothing to do; exit code 0)."""


@dataclass(frozen=True)
class TrainConfig:
    """Every choice of a run (stored in ``config.json``)."""

    tiles: str
    group: str = "pan-tilt"
    loss: str = "gdd"
    noise: str = "auto"
    epochs: int | None = None
    steps: int | None = None
    batch_size: int = 1
    lr: float = 1e-3
    weight_decay: float = 1e-8
    lr_decay: float = 0.9
    lr_decay_epochs: int = 500
    seed: int = 0
    eval_every: int = 1  # epochs
    checkpoint_every: int = 100  # steps
    range_fraction: float = 0.1
    ei_weight: float = 1.0
    srf: str = "average"
    srf_weights: tuple[float, ...] | None = None
    batch_norm: bool = False
    features: int = 32
    blocks: int = 4
    highpass: int | None = None  # default: scaled with the tile size
    init: str | None = None  # start from these weights (fine-tuning); the model config is theirs

    def __post_init__(self) -> None:
        if self.group not in GROUPS + ("none",):
            raise UsageError(f"unknown group {self.group!r}; choose from none, {', '.join(GROUPS)}")
        if self.loss not in LOSSES:
            raise UsageError(f"unknown loss {self.loss!r}; choose from {', '.join(LOSSES)}")
        if self.noise not in NOISE:
            raise UsageError(f"unknown noise model {self.noise!r}; choose from {', '.join(NOISE)}")
        if self.srf not in TRAIN_SRF:
            raise UsageError(f"unknown SRF mode {self.srf!r}; choose from {', '.join(TRAIN_SRF)}")
        if self.srf == "fixed" and not self.srf_weights:
            raise UsageError("--srf fixed needs --srf-weights")
        if self.srf_weights is not None:
            if self.srf != "fixed":
                raise UsageError(f"--srf-weights is used by --srf fixed only (got --srf {self.srf})")
            spectral.check_srf_weights(self.srf_weights)
        if self.epochs is not None and self.steps is not None:
            raise UsageError("give --epochs or --steps, not both")
        for name in ("batch_size", "eval_every", "checkpoint_every", "lr_decay_epochs"):
            if getattr(self, name) < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be at least 1")
        for name in ("lr", "weight_decay", "lr_decay", "ei_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise UsageError(f"--{name.replace('_', '-')} {v:g}: must be a finite number >= 0")
        if not 0 < self.range_fraction <= 1:
            raise UsageError(f"--range-fraction {self.range_fraction:g}: must be in (0, 1]")
        if not 0 <= self.seed <= SEED_MAX:
            raise UsageError(f"--seed {self.seed}: must be from 0 to 2**63 - 1 ({SEED_MAX})")

    @staticmethod
    def from_dict(d: dict) -> TrainConfig:
        known = {f.name for f in fields(TrainConfig)}
        d = {k: v for k, v in d.items() if k in known}
        if d.get("srf_weights") is not None:
            d["srf_weights"] = tuple(d["srf_weights"])
        return TrainConfig(**d)


@dataclass
class TrainReport:
    run: Path
    steps: int
    total_steps: int
    first_loss: float | None
    last_loss: float | None
    final_eval: dict | None
    seconds: float
    resumed_from: int = 0
    threads: str = ""  # the CPU threads it ran on and why (threads.Allocation.describe)


def git_commit() -> str:
    """The commit of the code that runs (``-dirty`` when modified), or ``unknown``."""
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
