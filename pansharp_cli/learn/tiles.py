"""The windows an adaptation learns on: drawn from the scene, filled where it has nodata, some
held out of the learning, cropped for cheaper steps, stacked into a loss's inputs
(``learn.adapt`` and ``learn.stopping`` use them)."""

from __future__ import annotations

import random

import numpy as np
import torch
from rasterio.windows import Window

from ..errors import PansharpError
from ..io.pairing import SceneReader, ScenePair
from ..tiling.windows import whole_tiles
from .losses import LossContext, TrainPhysics

MAX_INVALID = 0.05  # share of a tile's MS or pan pixels that may be nodata (masked in the losses)


def tile_side(pair: ScenePair, tile: int) -> int:
    """The side of an adaptation's tiles on ``pair``: ``tile`` pan pixels or the scene's shorter
    side, a multiple of the ratio, at least four MS pixels."""
    r = pair.ratio
    side = min(tile, *pair.pan_shape)
    side -= side % r
    if side < 4 * r:
        raise PansharpError(f"{pair.pan_path}: the scene ({pair.pan_shape[0]}×{pair.pan_shape[1]}) is too small to "
                            f"learn from (tiles of at least {4 * r} pan pixels)")
    return side


def sample_tiles(pair: ScenePair, gain: float, side: int, count: int, seed: int) -> list[dict]:
    """Up to ``count`` windows of ``side`` pan pixels, drawn from ``seed``, with at most
    :data:`MAX_INVALID` of their MS or pan pixels invalid (nodata, NaN, outside the MS).

    Returns dicts of ``ms`` ``(C, side/r, side/r)`` and ``pan`` ``(1, side, side)`` float32
    tensors multiplied by ``gain``, and ``origin`` ``(row, col)`` in pan pixels; a window with invalid pixels also has ``ms_valid`` and
    ``pan_valid`` ``(1, h, w)`` float masks, and its invalid pixels hold the window's valid mean
    (fillers: the losses ignore them, :class:`losses.LossContext`). Windows without invalid
    pixels come first. Candidates: the grid of stride ``side`` and the same grid shifted by half
    a tile (both aligned to the ratio).
    """
    r = pair.ratio
    H, W = pair.pan_shape
    half = (side // 2) - (side // 2) % r
    origins = {o for off in (0, half) for o in whole_tiles(H, W, side, off)}
    order = sorted(origins)
    random.Random(seed).shuffle(order)
    clean, holed = [], []
    with SceneReader(pair) as reader:
        for y, x in order:
            pan, pv = reader.read_pan(Window(x, y, side, side))
            ms, mv = reader.read_ms(Window(x // r, y // r, side // r, side // r))
            if pv.all() and mv.all():
                clean.append({"ms": torch.from_numpy(ms) * gain, "pan": torch.from_numpy(pan) * gain, "origin": (y, x)})
                if len(clean) == count:
                    break
            elif 1 - pv.mean() <= MAX_INVALID and 1 - mv.mean() <= MAX_INVALID:
                holed.append(_filled(ms, mv, pan, pv, gain) | {"origin": (y, x)})
    return (clean + holed)[:count]


def _filled(ms: np.ndarray, mv: np.ndarray, pan: np.ndarray, pv: np.ndarray, gain: float) -> dict:
    """A window with holes: invalid pixels set to the window's valid mean, with the masks."""
    ms = np.where(mv, ms, (ms * mv).sum((1, 2), keepdims=True) / max(int(mv.sum()), 1))
    pan = np.where(pv, pan, float((pan[0] * pv).sum()) / max(int(pv.sum()), 1))
    return {"ms": torch.from_numpy(ms.astype(np.float32)) * gain, "pan": torch.from_numpy(pan.astype(np.float32)) * gain,
            "ms_valid": torch.from_numpy(mv.astype(np.float32))[None],
            "pan_valid": torch.from_numpy(pv.astype(np.float32))[None]}


def split_holdout(tiles: list[dict], count: int, held: int) -> tuple[list[dict], list[dict]]:
    """``(learning, held_out)``: the last ``held`` of ``tiles`` (from :func:`sample_tiles`) are
    held out, and up to ``count`` of the others, in their order, learn; a window that overlaps a
    held-out one by any pixel is used by neither, so the held-out loss judges ground the network
    never learnt from."""
    if held <= 0:
        return tiles[:count], []
    out = tiles[-held:] if len(tiles) > held else []

    def overlaps(a: dict, b: dict) -> bool:
        side = a["pan"].shape[-1]
        return abs(a["origin"][0] - b["origin"][0]) < side and abs(a["origin"][1] - b["origin"][1]) < side

    learn = [t for t in tiles[: len(tiles) - len(out)] if not any(overlaps(t, h) for h in out)]
    return learn[:count], out


def crop_tile(tile: dict, side: int, ratio: int, seed: int) -> dict:
    """``tile`` (from :func:`sample_tiles`) cut to ``side`` pan pixels at an offset drawn from
    ``seed``, aligned to ``ratio`` so that its MS stays the LR-MS under its pan; the whole tile
    when ``side`` is its own."""
    full = tile["pan"].shape[-1]
    if side >= full:
        return tile
    g = torch.Generator().manual_seed(seed)
    oy, ox = (int(v) * ratio for v in torch.randint(0, (full - side) // ratio + 1, (2,), generator=g))
    out = dict(tile)
    for key, scale in (("pan", 1), ("pan_valid", 1), ("ms", ratio), ("ms_valid", ratio)):
        if key in tile:
            out[key] = tile[key][..., oy // scale:(oy + side) // scale, ox // scale:(ox + side) // scale]
    return out


def tiles_context(net, group: list[dict], phys: TrainPhysics, gen: torch.Generator, dev_gen: torch.Generator,
                  dev: torch.device) -> LossContext:
    """The :class:`losses.LossContext` of ``group`` (tiles of one scene and one size) as one batch
    on ``dev``: ``ms`` ``(B, C, h, w)``, ``pan`` ``(B, 1, H, W)``, and the validity masks when any
    tile has one (all ones for the tiles without). Off the center grid (``phys.grid``), the
    context calls the network with the grid's phase."""
    masks = {}
    for key, image in (("ms_valid", "ms"), ("pan_valid", "pan")):
        if any(key in t for t in group):
            masks[key] = torch.stack([t[key] if key in t else torch.ones_like(t[image][:1]) for t in group]).to(dev)
    return LossContext(net, torch.stack([t["ms"] for t in group]).to(dev), torch.stack([t["pan"] for t in group]).to(dev),
                       phys, gen, dev_gen, **masks)
