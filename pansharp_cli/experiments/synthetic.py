"""A small synthetic, georeferenced scene in the SpaceNet layout, for the demo and the tests.

It stands in for real data where ``../shared/data`` is absent (a user's fresh machine). The
scene is procedural: blocks of "buildings" with their own spectra and shadows, a road grid,
"vegetation" bright in NIR, and fine texture. It is **not** real imagery; outputs made from it
say so in their key (``synthetic_...``).

Physics: the HRMS ``x`` is drawn first; the pan is ``R_pan x`` with fixed weights; the MS is
``A_SR x`` (Gaussian MTF, σ = ratio, reflect padding), so the MS lies on the LR grid derived
from the pan (:func:`pairing.lr_grid_transform`). Values are written as 11-bit uint16.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from rasterio.crs import CRS
from rasterio.transform import Affine

from ..physics import operators as physics, kernels, spectral
from ..io.pairing import lr_grid_transform
from ..io.writing import write_array

BANDS = ("blue", "green", "red", "nir")
PAN_WEIGHTS = (0.15, 0.3, 0.3, 0.25)
CRS_UTM = CRS.from_epsg(32616)  # UTM 16N (Atlanta)


def synthetic_hrms(size: int, seed: int = 0, bands: int = 4) -> np.ndarray:
    """A procedural ``(bands, size, size)`` float32 HRMS in [0, 1]."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    base = np.array([0.25, 0.28, 0.3, 0.35], np.float32)[:bands]
    img = np.empty((bands, size, size), np.float32)
    img[:] = base[:, None, None]
    # vegetation: low-frequency blobs, dark in red, bright in NIR
    veg = np.zeros((size, size), np.float32)
    for _ in range(6):
        cy, cx, s = rng.uniform(0, size, 2).tolist() + [rng.uniform(size / 16, size / 6)]
        veg += np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * s * s))
    veg = np.clip(veg, 0, 1)
    veg_spec = np.array([0.08, 0.15, 0.07, 0.6], np.float32)[:bands]
    img = img * (1 - veg) + veg_spec[:, None, None] * veg
    # roads
    step = max(size // 6, 8)
    for k in range(step // 2, size, step):
        w = max(size // 64, 1)
        img[:, k - w:k + w, :] = 0.45
        img[:, :, k - w:k + w] = 0.45
    # buildings with shadows
    for _ in range(max(size // 8, 6)):
        h, w = rng.integers(max(size // 32, 2), max(size // 10, 4), 2)
        y0, x0 = rng.integers(0, size - h), rng.integers(0, size - w)
        roof = rng.uniform(0.3, 0.9, bands).astype(np.float32)
        sh = max(h // 3, 1)
        img[:, y0 + h:min(size, y0 + h + sh), x0:x0 + w] *= 0.35
        img[:, y0:y0 + h, x0:x0 + w] = roof[:, None, None]
    img += rng.normal(0, 0.01, img.shape).astype(np.float32)
    return np.clip(img, 0.01, 1.0)


def turned(x: np.ndarray, size: int, degrees: float = 13.0):
    """``(C, S, S)`` → ``(1, C, size, size)`` torch float32: the centre of ``x`` turned by
    ``degrees`` (bilinear; at 13° a ``size`` up to 0.8·S keeps every corner inside). :func:`synthetic_hrms` draws
    its roads and roofs along the pixel grid, so at some phases of an LR grid every edge falls on
    an LR sample, which no real scene does; turned, no edge follows the grid."""
    import math

    import torch
    import torch.nn.functional as F

    a, s = math.radians(degrees), size / x.shape[-1]
    theta = torch.tensor([[[math.cos(a) * s, -math.sin(a) * s, 0.0], [math.sin(a) * s, math.cos(a) * s, 0.0]]])
    grid = F.affine_grid(theta, (1, x.shape[0], size, size), align_corners=False)
    return F.grid_sample(torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))[None], grid, align_corners=False)


def write_synthetic_scene(root: Path, size: int = 256, ratio: int = 4, seed: int = 0,
                          key: str | None = None, pixel: float = 0.5) -> dict[str, Path]:
    """Write one scene as ``root/PAN/PAN_<key>.tif``, ``MS/MS_<key>.tif``, ``Pan-Sharpen/...``.

    Returns the paths by role. The pan grid has ``pixel``-metre pixels in UTM 16N.
    """
    key = key or f"synthetic_{size}_seed{seed}"
    root = Path(root)
    x = synthetic_hrms(size, seed)
    xt = torch.from_numpy(x)[None]
    pan = spectral.apply_srf(xt, torch.tensor(PAN_WEIGHTS[: x.shape[0]]))[0].numpy()
    ms = physics.a_sr(xt, kernels.MTF(ratio=ratio).ms_kernel(x.shape[0]), ratio)[0].numpy()
    pan_t = Affine(pixel, 0, 741000.0, 0, -pixel, 3737000.0)
    to_dn = lambda a: np.clip(np.rint(a * 2047), 0, 2047).astype(np.uint16)  # noqa: E731
    out = {}
    for role, folder, arr, t, desc in (("pan", "PAN", pan, pan_t, ("pan",)),
                                       ("ms", "MS", ms, lr_grid_transform(pan_t, ratio), BANDS),
                                       ("ref", "Pan-Sharpen", x, pan_t, BANDS)):
        (root / folder).mkdir(parents=True, exist_ok=True)
        path = root / folder / f"{folder}_{key}.tif"
        write_array(path, to_dn(arr), CRS_UTM, t, overwrite=True, descriptions=desc,
                    tags={"SYNTHETIC": "pansharp procedural scene, not real imagery"})
        out[role] = path
    return out
