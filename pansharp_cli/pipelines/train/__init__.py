"""The pipeline behind ``pansharp train``: :mod:`.request` (the typed request and the run),
:mod:`.config` (a run's settings and files), :mod:`.run` (the training loop, new or resumed)."""

from .config import (CHECKPOINT_FILE, CONFIG_FILE, DEFAULT_EPOCHS, WEIGHTS_FILE, RunComplete, TrainConfig,
                     TrainingInterrupted, TrainReport, git_commit)
from .request import RUN_SETTINGS, TrainRequest, run_training
from .run import check_same_settings, evaluate, resume, train

__all__ = ["CHECKPOINT_FILE", "CONFIG_FILE", "DEFAULT_EPOCHS", "RUN_SETTINGS", "WEIGHTS_FILE", "RunComplete",
           "TrainConfig", "TrainReport", "TrainRequest", "TrainingInterrupted", "check_same_settings", "evaluate",
           "git_commit", "resume", "run_training", "train"]
