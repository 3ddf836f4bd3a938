"""The torch device a ``--device`` name means."""

from __future__ import annotations

import torch

from ..errors import PansharpError


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise PansharpError("--device cuda requested but no CUDA device is available")
    if name not in ("cpu", "cuda") and not (name.startswith("cuda:") and name[5:].isdigit()):
        raise PansharpError(f"unknown device {name!r}; choose auto, cpu or cuda")
    return torch.device(name)
