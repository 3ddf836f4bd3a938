"""What an adaptation starts from (:mod:`learn.adapt`): the shipped model of the scene's band
count and ratio, the weights it is told (``init``), or a network from scratch; and, on a
classical base (:class:`methods.glp.HPMBase`), that network with its detail zeroed, so that learning
starts from the classical method's result.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch

from ..errors import PansharpError
from .nets import PanNet, PanNetConfig, highpass_size

DEFAULT_LEVEL = 0.25  # the input level of a model trained from scratch


def shipped_init(bands: int, ratio: int) -> Path | None:
    """The shipped model with this band count and ratio (the default model first), if any."""
    from .weights import default_model, load_model, model_dirs

    candidates = []
    try:
        candidates.append(default_model())
    except PansharpError:
        pass
    for d in model_dirs():
        if d.is_dir():
            candidates += sorted(d.glob("*.safetensors"))
    for path in candidates:
        try:
            net, _ = load_model(path)
        except PansharpError:
            continue
        if (net.config.bands, net.config.ratio) == (bands, ratio):
            return path
    return None


def starting_weights(opts) -> list[Path]:
    """The weights files an adaptation with ``opts`` may start from (inputs: never an output):
    ``init`` when given, else the installed default model (the shipped ones live in the models
    folders, which no output may enter)."""
    from .weights import default_model

    if opts.init == "scratch":
        return []
    if opts.init:
        return [Path(opts.init)]
    try:
        return [default_model()]
    except PansharpError:
        return []


def initial_model(opts, bands: int, ratio: int, side: int) -> tuple[PanNet, str, float, Path | None]:
    """``(model, what it started from, its input level, its weights file or None)`` for the
    :class:`adapt.AdaptOptions` ``opts``; on a classical base (``opts.base``), that network
    moved onto the base with its detail zeroed (:func:`on_base`): its output is the base."""
    from .weights import load_model

    path = None if opts.init == "scratch" else Path(opts.init) if opts.init else shipped_init(bands, ratio)
    if path is None:
        torch.manual_seed(opts.seed)
        net = PanNet(PanNetConfig(bands=bands, ratio=ratio, highpass=highpass_size(side), detail=opts.detail))
        return on_base(net, opts.base), f"scratch (seed {opts.seed})" + _on(opts.base), DEFAULT_LEVEL, None
    net, info = load_model(path)
    if (net.config.bands, net.config.ratio) != (bands, ratio):
        raise PansharpError(f"{path}: the initial model has {net.config.bands} bands at ratio {net.config.ratio}; "
                            f"the scene has {bands} at ratio {ratio}")
    return (on_base(net, opts.base), f"{info.get('id', path.stem)} ({info['path']})" + _on(opts.base),
            float(info.get("input_level") or DEFAULT_LEVEL), Path(info["path"]))


def on_base(net: PanNet, base: str) -> PanNet:
    """``net`` as it is on the ``interp`` base; else the same weights in a network on ``base``
    with its last convolution zeroed (:func:`zero_detail`), whose output is the base."""
    if base == net.config.base:
        return net
    moved = PanNet(replace(net.config, base=base))
    moved.load_state_dict(net.state_dict())
    if base != "interp":
        zero_detail(moved)
    return moved


def _on(base: str) -> str:
    return "" if base == "interp" else f", on the {base} base (its detail zeroed)"


def zero_detail(net: nn.Module) -> None:
    """Zero the network's last convolution, so that its output is its base exactly (``+ 0`` or
    ``· exp(0)``): where an adaptation on a classical base starts."""
    with torch.no_grad():
        net.tail.weight.zero_()
        if net.tail.bias is not None:
            net.tail.bias.zero_()
