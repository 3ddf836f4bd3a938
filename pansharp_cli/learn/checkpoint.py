"""Weights and training checkpoints as safetensors with JSON metadata — never pickles.

A file holds named tensors plus one metadata entry ``"pansharp"`` (a JSON document), so a
checkpoint is a single file written atomically (temporary name, then rename). Loading reads
tensors and parses JSON; it never executes code from the file.

Layouts:
* weights: ``model.<name>`` tensors; metadata ``{"kind": "weights", "model": {...config...}}``.
* checkpoint: ``model.*``, ``optim.<i>.<field>`` (Adam state per parameter index),
  ``aux.*`` (the loss's own networks), ``auxoptim.*``, ``rng.<name>`` (generator states);
  metadata holds the step, the epoch, the optimisers' param groups and the run config.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file

from ..errors import PansharpError
from ..io.fsutil import atomic_file

META_KEY = "pansharp"


def save(path: Path, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    """Write ``tensors`` and ``meta`` atomically (an existing file is replaced)."""
    flat = {k: v.detach().to("cpu").contiguous().clone() for k, v in tensors.items()}
    with atomic_file(Path(path), overwrite=True) as tmp:
        save_file(flat, str(tmp), metadata={META_KEY: json.dumps(meta)})


def load(path: Path) -> tuple[dict[str, torch.Tensor], dict]:
    """Read a file written by :func:`save`; a :class:`PansharpError` if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise PansharpError(f"{path}: no such weights file")
    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get(META_KEY)
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as e:
        raise PansharpError(f"{path}: not a safetensors file ({e})") from None
    if raw is None:
        raise PansharpError(f"{path}: safetensors file without pansharp metadata")
    try:
        return tensors, json.loads(raw)
    except json.JSONDecodeError as e:
        raise PansharpError(f"{path}: unreadable pansharp metadata ({e})") from None


def read_metadata(path: Path) -> dict | None:
    """The metadata of a file written by :func:`save`, without reading its tensors; None when
    ``path`` is not such a file (any other file, a folder, a device)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get(META_KEY)
        meta = json.loads(raw) if raw is not None else None
    except (SafetensorError, OSError, ValueError):
        return None
    return meta if isinstance(meta, dict) else None


def prefixed(prefix: str, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {f"{prefix}.{k}": v for k, v in state.items()}


def unprefixed(prefix: str, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    n = len(prefix) + 1
    return {k[n:]: v for k, v in tensors.items() if k.startswith(prefix + ".")}


def optimizer_tensors(opt: torch.optim.Optimizer, prefix: str) -> tuple[dict[str, torch.Tensor], dict]:
    """Split an optimiser's state dict into tensors and JSON (param groups, scalar state)."""
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for field, v in st.items():
            if isinstance(v, torch.Tensor):
                tensors[f"{prefix}.{idx}.{field}"] = v
            else:
                scalars[f"{idx}.{field}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def restore_optimizer(opt: torch.optim.Optimizer, prefix: str, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    state: dict[int, dict] = {}
    for k, v in unprefixed(prefix, tensors).items():
        idx, field = k.split(".", 1)
        state.setdefault(int(idx), {})[field] = v
    for k, v in meta.get("scalars", {}).items():
        idx, field = k.split(".", 1)
        state.setdefault(int(idx), {})[field] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
