"""``train`` as one typed request: a new run or a resumed one, checked when the request is made,
and the one function that runs it (in one process or, under ``torchrun``, in each of several).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from ...errors import UsageError
from ...learn import distributed
from ...learn.distributed import World
from .config import Progress, TrainConfig, TrainReport
from .run import resume, train

# Options of a new run; a resumed run keeps its own (only its length may change).
RUN_SETTINGS = ("group", "loss", "noise", "batch_size", "lr", "seed", "eval_every", "checkpoint_every",
                "range_fraction", "ei_weight", "srf", "srf_weights", "batch_norm", "init", "overwrite")


@dataclass(frozen=True)
class TrainRequest:
    """What ``pansharp train`` takes. A new run: ``tiles`` and ``settings`` (fields of
    :class:`TrainConfig`); ``out`` None names it ``runs/LOSS-GROUP-TIME``. With ``resume``:
    ``out`` is the run, ``settings`` only what was given again (compared with the recorded ones:
    equal ones are accepted), ``steps``/``epochs`` a new length. Under ``torchrun`` (read from the
    environment) every process makes the same request.

    Raises :class:`UsageError` on a contradiction between options (and :class:`TrainConfig`'s).
    """

    tiles: Path | None = None
    out: Path | None = None
    resume: bool = False
    steps: int | None = None
    epochs: int | None = None
    device: str = "auto"
    threads: int | None = None  # CPU threads (None: from the allocation, pansharp_cli/threads.py)
    overwrite: bool = False
    settings: dict = field(default_factory=dict)
    world: World = field(init=False)
    config: TrainConfig | None = field(init=False)  # a new run's

    def __post_init__(self) -> None:
        world = distributed.from_environment()  # several processes under torchrun
        object.__setattr__(self, "world", world)
        if world.parallel and self.out is None:
            raise UsageError("data-parallel training needs --out (every process must name the same run folder)")
        if self.epochs is not None and self.steps is not None:
            raise UsageError("give --epochs or --steps, not both")
        if self.resume and self.out is None:
            raise UsageError("--resume needs --out RUN_FOLDER")
        if not self.resume and self.tiles is None:
            raise UsageError("--tiles is required (a prepare folder)")
        unknown = sorted(set(self.settings) - set(RUN_SETTINGS))
        if unknown:
            raise UsageError(f"not settings of a run: {', '.join(unknown)}")
        config = None
        if not self.resume:
            s = {k: v for k, v in self.settings.items() if k != "overwrite"}
            if s.get("init") is not None:
                s["init"] = str(s["init"])
            config = TrainConfig(tiles=str(self.tiles), epochs=self.epochs, steps=self.steps, **s)
        object.__setattr__(self, "config", config)

    @property
    def run(self) -> Path:
        """The run folder: ``out``, else ``runs/LOSS-GROUP-TIME`` (a new run)."""
        if self.out is not None:
            return Path(self.out)
        return Path("runs") / f"{self.config.loss}-{self.config.group}-{time.strftime('%Y%m%d-%H%M%S')}"


def run_training(req: TrainRequest, progress: Progress | None = None) -> TrainReport:
    """Start or resume the run ``req`` names, joining and leaving the process group of a
    data-parallel run around it. Raises :class:`TrainingInterrupted` when stopped by a signal
    (the checkpoint holds the last step) and :class:`RunComplete` when a resumed run has nothing
    left to do."""
    import os

    from ... import threads
    from ...learn.device import resolve_device

    world = req.world
    local = int(os.environ.get("LOCAL_WORLD_SIZE", "1") or 1) if world.parallel else 1
    alloc = threads.apply(threads.shared(threads.resolve(req.threads), local))
    if world.parallel:
        distributed.init(world, resolve_device(distributed.device_for(world, req.device)))
    try:
        if req.resume:
            settings = dict(req.settings, **({"overwrite": True} if req.overwrite else {}))
            report = resume(req.run, steps=req.steps, epochs=req.epochs, device=req.device, progress=progress,
                            tiles=req.tiles, world=world, settings=settings)
        else:
            report = train(req.config, req.run, device=req.device, overwrite=req.overwrite, progress=progress,
                           world=world)
        return replace(report, threads=alloc.describe())
    finally:
        distributed.close(world)
