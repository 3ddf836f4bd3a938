"""Where pansharp's own files live once installed: the folders of the shipped models.

A light module (no torch): the file-system checks (:mod:`io.fsutil`) keep every output out of these
folders, and :mod:`learn.weights` looks for the default model in them.
"""

from __future__ import annotations

import sys
from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"  # in a source checkout
DEFAULT_MODEL_NAME = "spacenet4-osman-sensor-gdd-pan-tilt"  # models/*.md: its card (examples/make_sensor_model.py)


def model_dirs() -> list[Path]:
    """Where shipped models are looked for: ``models/`` of a source checkout (editable installs),
    then ``<prefix>/share/pansharp/models`` (where a wheel installs them)."""
    return [MODELS_DIR, Path(sys.prefix) / "share" / "pansharp" / "models"]
