"""Loading trained models: a run folder or a ``.safetensors`` weights file, never a pickle.

``load_model(path)`` accepts a ``pansharp train`` run folder (uses its ``model.safetensors``,
else the latest ``checkpoint.safetensors``) or a weights/checkpoint file, rebuilds PanNet from
the config stored in the file's metadata and loads the tensors strictly.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import PansharpError
from ..installed import DEFAULT_MODEL_NAME, MODELS_DIR, model_dirs  # noqa: F401  (MODELS_DIR, DEFAULT_MODEL_NAME: re-exported)

if TYPE_CHECKING:
    from .nets import PanNet

WEIGHTS_FILE, CHECKPOINT_FILE = "model.safetensors", "checkpoint.safetensors"


def resolve(path: Path) -> Path:
    """The weights file a path means."""
    path = Path(path)
    if path.is_dir():
        for name in (WEIGHTS_FILE, CHECKPOINT_FILE):
            if (path / name).is_file():
                return path / name
        raise PansharpError(f"{path}: no {WEIGHTS_FILE} or {CHECKPOINT_FILE} in this folder")
    if not path.exists():
        raise PansharpError(f"{path}: no such model file or run folder")
    if path.suffix != ".safetensors":
        raise PansharpError(f"{path}: expected a .safetensors file or a run folder (pickles are never loaded)")
    return path


def load_model(path: Path) -> tuple[PanNet, dict]:
    """``(model, info)``; ``info`` is the file's metadata plus ``path``, ``id`` (the file's stem)
    and ``card`` (a model card ``.md`` beside the weights, when there is one): these three are
    the file's as found, whatever its metadata recorded where it was saved."""
    from . import checkpoint
    from .nets import PanNet, PanNetConfig

    file = resolve(path)
    tensors, meta = checkpoint.load(file)
    if meta.get("kind") not in ("weights", "checkpoint") or "model" not in meta:
        raise PansharpError(f"{file}: not a pansharp model (metadata kind {meta.get('kind')!r})")
    try:
        cfg = PanNetConfig(**meta["model"])
    except TypeError as e:
        raise PansharpError(f"{file}: unknown model configuration ({e})") from None
    model = PanNet(cfg)
    state = checkpoint.unprefixed("model", tensors)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise PansharpError(f"{file}: weights do not match the stored configuration ({str(e).splitlines()[0]})") from None
    info = {"path": str(file.resolve()), "id": file.stem}
    card = file.with_suffix(".md")
    if card.is_file():
        info["card"] = str(card.resolve())
    # the file as found wins over what its metadata says (weights saved elsewhere, then moved)
    return model, {k: v for k, v in meta.items() if k != "optim"} | info


def default_model() -> Path:
    """The shipped default model (the first of :func:`model_dirs` holding it), or
    ``$PANSHARP_DEFAULT_MODEL``."""
    env = os.environ.get("PANSHARP_DEFAULT_MODEL")
    name = f"{DEFAULT_MODEL_NAME}.safetensors"
    candidates = [Path(env)] if env else [d / name for d in model_dirs()]
    for path in candidates:
        if path.is_file():
            return path
    raise PansharpError(f"the default model is not installed (looked for {', '.join(map(str, candidates))}); "
                        "pass --model RUN_OR_WEIGHTS or a classical --method (interp, brovey, gs, hcs)")


def save_weights(path: Path, model: PanNet, info: dict) -> None:
    """Final weights with everything needed to rebuild and describe the model."""
    from . import checkpoint

    checkpoint.save(path, checkpoint.prefixed("model", model.state_dict()),
                    {"kind": "weights", "model": model.config.to_dict(), **info})
