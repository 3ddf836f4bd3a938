"""The network's arithmetic at inference: one context manager for fp32, tf32 and bf16.

- ``fp32``: IEEE float32 everywhere. On GPUs this turns off the TensorFloat-32 convolutions
  that cuDNN uses by default, so that ``fp32`` means the same on every device.
- ``tf32``: float32 tensors, convolutions and matrix products on TensorFloat-32 tensor cores
  (10-bit mantissa; NVIDIA Ampere and later). A GPU format: refused on other devices.
- ``bf16``: bfloat16 autocast (oneDNN's AMX kernels on CPUs that have them, tensor cores on
  GPUs). Its effect on quality is measured in ``benchmarks/README.md``.

The flags are torch's process-wide ``fp32_precision`` settings (torch ≥ 2.9; the older
``allow_tf32`` flags before), restored on exit.

Also here, since it is the same kind of per-CPU choice: the memory layout of the network's
convolutions while they learn (:func:`training_layout`).
"""
from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import torch

from ..choices import PRECISIONS
from ..errors import UsageError

CPUINFO = Path("/proc/cpuinfo")
LAYOUTS = ("channels_last", "nchw")
LAYOUT_ENV = "PANSHARP_TRAIN_LAYOUT"  # overrides training_layout(), for measuring
FAST_BF16_FLAGS = ("amx_bf16", "avx512_bf16")  # the CPU flags that make bfloat16 arithmetic fast


def cpu_bf16_fast(cpuinfo: Path = CPUINFO) -> bool | None:
    """Whether this CPU does bfloat16 in hardware (AMX-BF16 or AVX512-BF16, from the Linux
    ``/proc/cpuinfo`` flags): True, False, or None where it cannot tell (no such file).

    Measured (benchmarks/README.md): bf16 inference is about 2.6× faster than fp32 with AMX,
    and 6.5× slower on an AMD EPYC with AVX2 only, where the bf16 arithmetic is emulated.
    """
    try:
        text = cpuinfo.read_text()
    except OSError:
        return None
    flags = set()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags |= set(line.split(":", 1)[-1].split())
    if not flags:
        return None
    return any(f in flags for f in FAST_BF16_FLAGS)


def resolve(precision: str, device: torch.device | str, cpuinfo: Path = CPUINFO) -> tuple[str, str | None]:
    """The arithmetic ``auto`` stands for on ``device``, and a note saying why (None for the
    other choices, which stand for themselves): ``bf16`` where the hardware does bfloat16
    (a CPU with AMX-BF16 or AVX512-BF16, a CUDA GPU that supports it), else ``fp32``."""
    if precision != "auto":
        return precision, None
    device = torch.device(device)
    if device.type == "cuda":
        fast = torch.cuda.is_bf16_supported()
        why = "this GPU supports bfloat16" if fast else "this GPU lacks bfloat16"
    else:
        fast = cpu_bf16_fast(cpuinfo) is True
        cap = torch.backends.cpu.get_cpu_capability()
        why = (f"this CPU ({cap}) has AMX-BF16 or AVX512-BF16" if fast else
               f"this CPU ({cap}) has neither AMX-BF16 nor AVX512-BF16, where bf16 is emulated and slower")
    chosen = "bf16" if fast else "fp32"
    return chosen, f"--precision auto: {chosen} ({why})"


def notes(precision: str, device: torch.device | str, learning: bool = False) -> list[str]:
    """What to say about ``precision`` on ``device`` before running: bf16 on a CPU without
    hardware bfloat16 is several times slower than fp32 (``learning``: far more so)."""
    if precision != "bf16" or torch.device(device).type != "cpu" or cpu_bf16_fast() is not False:
        return []
    slower = ("fusing about 6.5x and learning about 18x slower than fp32 on an AMD EPYC with AVX2 (measured)"
              if learning else "about 6.5x slower than fp32 on an AMD EPYC with AVX2 (measured)")
    return [f"--precision bf16 on this CPU ({torch.backends.cpu.get_cpu_capability()}, no AMX-BF16 or "
            f"AVX512-BF16) is emulated: {slower}; bf16 pays only on CPUs with AMX or AVX512-BF16 and on GPUs"]



def check(precision: str, device: torch.device | str) -> None:
    """Raise :class:`UsageError` unless ``precision`` is known and runs on ``device``."""
    if precision not in PRECISIONS:
        raise UsageError(f"unknown precision {precision!r}; choose from {', '.join(PRECISIONS)}")
    kind = torch.device(device).type
    if precision == "tf32" and kind != "cuda":
        raise UsageError(f"--precision tf32 is a GPU format (TensorFloat-32 tensor cores) and the network runs "
                         f"on {kind} here: use fp32, or bf16 on a CPU with AMX")


def _flag_owners() -> tuple[tuple[object, str], tuple[object, str]]:
    """The (object, attribute) of the convolution and the matrix-product TF32 flags: the
    ``fp32_precision`` settings where torch has them ("tf32" / "ieee"), else ``allow_tf32``."""
    conv = getattr(torch.backends.cudnn, "conv", None)
    if conv is not None and hasattr(conv, "fp32_precision"):
        return (conv, "fp32_precision"), (torch.backends.cuda.matmul, "fp32_precision")
    return (torch.backends.cudnn, "allow_tf32"), (torch.backends.cuda.matmul, "allow_tf32")


@contextmanager
def arithmetic(precision: str, device: torch.device | str) -> Iterator[None]:
    """Run the enclosed network calls in ``precision`` on ``device`` (see the module's doc)."""
    check(precision, device)
    device = torch.device(device)
    owners = _flag_owners()
    saved = [getattr(o, a) for o, a in owners]
    tf32 = precision == "tf32"
    for o, a in owners:
        setattr(o, a, ("tf32" if tf32 else "ieee") if a == "fp32_precision" else tf32)
    try:
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
            yield
    finally:
        for (o, a), v in zip(owners, saved):
            setattr(o, a, v)


@functools.cache
def training_layout() -> str:
    """The memory layout of the convolutions on a CPU while gradients are on: ``"nchw"`` where
    torch's CPU kernels top out at AVX2 (``torch.backends.cpu.get_cpu_capability()`` is
    ``AVX2`` or ``DEFAULT``), else ``"channels_last"``; ``$PANSHARP_TRAIN_LAYOUT`` overrides it.

    Why: on the 2-core AMD EPYC with AVX2 only (2026-12-20, torch 2.13; ``python
    benchmarks/layouts.py``, ``benchmarks/results/layouts.md``) a 3×3 32→32 convolution's
    forward is faster channels-last (155 against 133 GFLOP/s at 256², 161 against 56 at 128²),
    but forward and backward together are slower (49 against 78 GFLOP/s at 256²): PanNet's
    learning step took 847 ms in NCHW against 1,270 channels-last at 256², 223 against 283 at
    128², and ``--adapt``'s 150 steps 31.4 s against 39.4 (osman-urban) and 27.9 against 39.0
    (grip-wv2-8band), with ERGAS and SAM equal to 3 digits. On the AMX machine of 2026-12-15
    channels-last training ran 1.36× deepinv's NCHW step. Rerun at c749273 (2026-12-24, the result
    file now): the learning step 535 ms in NCHW against 734 channels-last at 256², 164 against 173
    at 128²; the forward still faster channels-last (137 against 61 GFLOP/s at 256²); the
    conclusion stands. Inference stays channels-last
    everywhere. Decided from the CPU, not by a timing probe, so the same seed gives the same
    weights on the same machine.
    """
    chosen = os.environ.get(LAYOUT_ENV, "").strip().lower()
    if chosen:
        if chosen not in LAYOUTS:
            raise UsageError(f"${LAYOUT_ENV}={chosen!r}: choose from {', '.join(LAYOUTS)}")
        return chosen
    return "nchw" if torch.backends.cpu.get_cpu_capability() in ("AVX2", "DEFAULT") else "channels_last"


def memory_format(device: torch.device) -> torch.memory_format:
    """The layout for the network's convolutions now: :func:`training_layout` on a CPU with
    gradients on in float32, channels-last otherwise: also for bf16 learning, unless
    ``$PANSHARP_TRAIN_LAYOUT`` says otherwise (on the AVX2 machine bf16 steps took 3.2 s
    channels-last and 13.2 s in NCHW, 2026-12-24: ``benchmarks/results/bf16_steps.md``)."""
    if device.type != "cpu" or not torch.is_grad_enabled():
        return torch.channels_last
    if torch.is_autocast_enabled("cpu") and not os.environ.get(LAYOUT_ENV, "").strip():
        return torch.channels_last
    return torch.contiguous_format if training_layout() == "nchw" else torch.channels_last


LEARN_PRECISIONS = ("fp32", "bf16")  # the arithmetic of the network while it learns


def learning_network(net: Callable[..., torch.Tensor], precision: str,
                     device: torch.device | str) -> Callable[..., torch.Tensor]:
    """The network as the losses call it while learning: ``net`` itself for ``fp32``; for
    ``bf16`` the network alone under bfloat16 autocast, its output cast back to float32, so the
    physics (blur, decimation, warps), the losses and the weights' gradients and Adam stay in
    float32 (the weights are float32; autocast casts them per convolution).

    Why the network alone: a trial of 2026-12-14 that ran the whole loss under autocast lost
    0.9 dB (``benchmarks/README.md``). Its effect on ``--adapt``: ``benchmarks/results/bf16_learning.md``
    (quality) and ``bf16_steps.md`` (speed), made by ``benchmarks/bf16_steps.py``'s commands.
    """
    if precision not in LEARN_PRECISIONS:
        raise UsageError(f"learning precision {precision!r}: choose from {', '.join(LEARN_PRECISIONS)}")
    if precision == "fp32":
        return net
    kind = torch.device(device).type

    def bf16_net(*args: torch.Tensor, **kw) -> torch.Tensor:
        with torch.autocast(kind, dtype=torch.bfloat16):
            out = net(*args, **kw)
        return out.float()

    return bf16_net
