"""Tiles of a ``prepare`` folder as tensors for training and evaluation.

Each tile gives ``ms`` ``(C, h, w)``, ``pan`` ``(1, H, W)`` and, for simulated folders, ``ref``
``(C, H, W)``, float32 in [0, 1] (the files' own scale, 1 for ``prepare`` outputs). Tiles are
read from disk on demand and kept in memory up to ``cache_mb``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import PansharpError
from ..io.fsutil import sha256
from ..io.rasters import open_raster, radiometry, read_window
from ..io.layouts import MANIFEST, read_manifest


@dataclass(frozen=True)
class TileFiles:
    key: str
    ms: Path
    pan: Path
    ref: Path | None


def _read(path: Path) -> torch.Tensor:
    with open_raster(path) as ds:
        a = radiometry(ds, path).to_unit(read_window(ds, None, path))
    if not np.isfinite(a).all():
        raise PansharpError(f"{path}: holds NaN or infinite values")
    return torch.from_numpy(a)


class TileSet:
    """The tiles of one split of a ``prepare`` folder."""

    def __init__(self, folder: Path, split: str = "train", cache_mb: float = 2048):
        self.folder = Path(folder)
        self.manifest = read_manifest(self.folder)
        keys = self.manifest.get("split", {}).get(split, [])
        tiles = self.manifest.get("tiles", {})
        self.files: list[TileFiles] = []
        for key in keys:
            f = tiles.get(key, {}).get("files", {})
            if "lrms" not in f or "pan" not in f:
                raise PansharpError(f"{self.folder / MANIFEST}: tile {key} lacks lrms/pan entries")
            ref = self.folder / f["ref"]["path"] if "ref" in f else None
            self.files.append(TileFiles(key, self.folder / f["lrms"]["path"], self.folder / f["pan"]["path"], ref))
        for t in self.files:
            for p in (t.ms, t.pan) + ((t.ref,) if t.ref else ()):
                if not p.is_file():
                    raise PansharpError(f"{p}: listed in {self.folder / MANIFEST} but missing")
        self._shapes = [tuple(tiles[k]["files"]["lrms"]["shape"][-2:]) for k in keys]  # (h, w)
        self._bands = sorted({self._band_count(t.ms) for t in self.files})
        if len(self._bands) > 1:
            raise PansharpError(f"{self.folder}: tiles of mixed band counts {self._bands} in split {split!r}")
        self._cache: dict[int, dict] = {}
        self._cache_bytes, self._cache_limit = 0, cache_mb * 2**20
        self.split = split

    @staticmethod
    def _band_count(path: Path) -> int:
        with open_raster(path) as ds:
            return ds.count

    def __len__(self) -> int:
        return len(self.files)

    @property
    def bands(self) -> int | None:
        return self._bands[0] if self._bands else None

    @property
    def has_reference(self) -> bool:
        return bool(self.files) and all(t.ref is not None for t in self.files)

    @property
    def parameters(self) -> dict:
        return self.manifest.get("parameters", {})

    @property
    def ratio(self) -> int:
        return int(self.parameters.get("ratio", 4))

    @property
    def gain(self) -> float:
        return float(self.parameters.get("gain") or 0.0)

    @property
    def tile_shape(self) -> tuple[int, int] | None:
        """``(H, W)`` of the pan tiles when they all agree, else None."""
        if not self.files:
            return None
        shapes = {(s[0] * self.ratio, s[1] * self.ratio) for s in self._shapes}
        return shapes.pop() if len(shapes) == 1 else None

    def manifest_sha256(self) -> str:
        return sha256(self.folder / MANIFEST)

    def __getitem__(self, i: int) -> dict:
        if i in self._cache:
            return self._cache[i]
        t = self.files[i]
        item = {"key": t.key, "ms": _read(t.ms), "pan": _read(t.pan), "ref": _read(t.ref) if t.ref else None}
        if item["pan"].shape[0] != 1:
            raise PansharpError(f"{t.pan}: pan tile has {item['pan'].shape[0]} bands")
        size = sum(v.numel() * 4 for v in item.values() if isinstance(v, torch.Tensor))
        if self._cache_bytes + size <= self._cache_limit:
            self._cache[i] = item
            self._cache_bytes += size
        return item

    def batch(self, indices: list[int], device: torch.device | str = "cpu") -> dict:
        """Stack tiles ``indices`` into ``(B, ·, ·, ·)`` tensors on ``device``."""
        items = [self[i] for i in indices]
        shapes = {tuple(it["pan"].shape) for it in items}
        if len(shapes) > 1:
            raise PansharpError(f"{self.folder}: tiles of different sizes cannot share a batch; use --batch-size 1")
        out = {"keys": [it["key"] for it in items],
               "ms": torch.stack([it["ms"] for it in items]).to(device),
               "pan": torch.stack([it["pan"] for it in items]).to(device)}
        out["ref"] = (torch.stack([it["ref"] for it in items]).to(device)
                      if all(it["ref"] is not None for it in items) else None)
        return out
