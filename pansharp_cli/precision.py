"""The network's arithmetic at inference: one context manager for fp32, tf32 and bf16.

- ``fp32``: IEEE float32 everywhere. On GPUs this turns off the TensorFloat-32 convolutions
  that cuDNN uses by default, so that ``fp32`` means the same on every device.
- ``tf32``: float32 tensors, convolutions and matrix products on TensorFloat-32 tensor cores
  (10-bit mantissa; NVIDIA Ampere and later). A GPU format: refused on other devices.
- ``bf16``: bfloat16 autocast (oneDNN's AMX kernels on CPUs that have them, tensor cores on
  GPUs). Its effect on quality is measured in ``benchmarks/README.md``.

The flags are torch's process-wide ``fp32_precision`` settings (torch ≥ 2.9), restored on exit.
"""
from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

from .errors import UsageError

PRECISIONS = ("fp32", "tf32", "bf16")


def check(precision: str, device: torch.device | str) -> None:
    """Raise :class:`UsageError` unless ``precision`` is known and runs on ``device``."""
    if precision not in PRECISIONS:
        raise UsageError(f"unknown precision {precision!r}; choose from {', '.join(PRECISIONS)}")
    kind = torch.device(device).type
    if precision == "tf32" and kind != "cuda":
        raise UsageError(f"--precision tf32 is a GPU format (TensorFloat-32 tensor cores) and the network runs "
                         f"on {kind} here: use fp32, or bf16 on a CPU with AMX")


@contextmanager
def arithmetic(precision: str, device: torch.device | str) -> Iterator[None]:
    """Run the enclosed network calls in ``precision`` on ``device`` (see the module's doc)."""
    check(precision, device)
    device = torch.device(device)
    conv, matmul = torch.backends.cudnn.conv, torch.backends.cuda.matmul
    saved = conv.fp32_precision, matmul.fp32_precision
    mode = "tf32" if precision == "tf32" else "ieee"
    conv.fp32_precision = matmul.fp32_precision = mode
    try:
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
            yield
    finally:
        conv.fp32_precision, matmul.fp32_precision = saved
