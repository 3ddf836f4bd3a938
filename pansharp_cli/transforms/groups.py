"""The camera-homography group of perspective-EI and its subgroups (``SPEC.md`` §2).

``T_g = K' R K⁻¹`` in homogeneous pixel coordinates (Wang & Davies 2024, Theorem 1), with
``K = [[f·m_x, s, u0], [0, f·m_y, v0], [0, 0, 1]]`` and ``R = R_z(θz) R_y(θy) R_x(θx)``. The
principal point is the image centre; ``f = 100 · max(H, W) / 1024`` (the paper's f = 100 px at
1024 px, scaled so a given angle means the same on any tile; ``SPEC.md`` §2). Scaling with the
larger side makes a non-square tile a crop of the square one: a wide tile does not see past the
horizon where the square tile of its larger side would not.

Convention: pixel ``(u, v)`` = (column, row) with pixel centres at integers (``u = 0`` is the
centre of the first column). ``T_g`` maps **source to destination**: the warped image is
``x'(p) = x(T_g⁻¹ p)``, which is kornia's ``warp_perspective`` convention with
``align_corners=True``. Resampling is bilinear with reflection at the borders, in float32.

Subgroups fix all parameters but some (paper Table 1). Ranges, with ``a = range_fraction``
(default 0.1, the paper's 10 % ranges; 1.0 gives the full ranges of its ablation):
shift ±a·size; rotation ±a·180°; pan/tilt ±a·90° (±9° at 0.1); zoom f/f' ∈ [0.5, 1];
stretch m' ∈ [0.5, 1]; skew s' ∈ [−f/2, f/2] (zoom, stretch and skew are not scaled by ``a``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from kornia.geometry.transform import warp_perspective

from ..choices import GROUPS
from ..errors import PansharpError, check_shape

FREE: dict[str, frozenset[str]] = {
    "shift": frozenset({"shift"}),
    "rotation": frozenset({"rotation"}),
    "scale": frozenset({"zoom"}),
    "similarity": frozenset({"shift", "rotation", "zoom"}),
    "affine": frozenset({"shift", "rotation", "zoom", "stretch", "skew"}),
    "pan-tilt": frozenset({"pantilt"}),
    "perspective": frozenset({"shift", "rotation", "zoom", "pantilt"}),
    "homography": frozenset({"shift", "rotation", "zoom", "stretch", "skew", "pantilt"}),
}
DEFAULT_RANGE_FRACTION = 0.1


def focal_length(height: int, width: int | None = None) -> float:
    """The paper's f = 100 px at 1024 px, scaled with the larger side of the tile."""
    return 100.0 * max(height, width if width is not None else height) / 1024.0


@dataclass(frozen=True)
class CameraParams:
    """One draw of camera parameters; the identity is the default.

    Angles in radians; ``zoom = f'/f``; ``du, dv`` shift the principal point (pixels);
    ``mx, my`` are the stretched pixel lengths and ``skew`` the pixel skew of ``K'``.
    """

    theta_x: float = 0.0
    theta_y: float = 0.0
    theta_z: float = 0.0
    zoom: float = 1.0
    du: float = 0.0
    dv: float = 0.0
    mx: float = 1.0
    my: float = 1.0
    skew: float = 0.0


def intrinsics(f: float, u0: float, v0: float, mx: float = 1.0, my: float = 1.0, s: float = 0.0) -> torch.Tensor:
    """Camera matrix ``K``, ``(3, 3)`` float64."""
    return torch.tensor([[f * mx, s, u0], [0.0, f * my, v0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def rotation(theta_x: float, theta_y: float, theta_z: float) -> torch.Tensor:
    """``R = R_z(θz) R_y(θy) R_x(θx)``, ``(3, 3)`` float64."""
    cx, sx, cy, sy, cz, sz = (math.cos(theta_x), math.sin(theta_x), math.cos(theta_y), math.sin(theta_y),
                              math.cos(theta_z), math.sin(theta_z))
    rx = torch.tensor([[1, 0, 0], [0, cx, -sx], [0, sx, cx]], dtype=torch.float64)
    ry = torch.tensor([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]], dtype=torch.float64)
    rz = torch.tensor([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]], dtype=torch.float64)
    return rz @ ry @ rx


def homography(p: CameraParams, height: int, width: int) -> torch.Tensor:
    """``T_g = K' R K⁻¹`` for an image of ``height × width``, ``(3, 3)`` float64, normalised so
    that ``T[2, 2] = 1``."""
    f = focal_length(height, width)
    u0, v0 = (width - 1) / 2.0, (height - 1) / 2.0
    k = intrinsics(f, u0, v0)
    k2 = intrinsics(f * p.zoom, u0 + p.du, v0 + p.dv, p.mx, p.my, p.skew)
    t = k2 @ rotation(p.theta_x, p.theta_y, p.theta_z) @ torch.linalg.inv(k)
    return t / t[2, 2]


@dataclass(frozen=True)
class Group:
    """A subgroup with its sampling ranges (see the module docstring)."""

    name: str
    range_fraction: float = DEFAULT_RANGE_FRACTION

    def __post_init__(self) -> None:
        if self.name not in GROUPS:
            raise PansharpError(f"unknown group {self.name!r}; choose from {', '.join(GROUPS)}")
        if not 0 < self.range_fraction <= 1:
            raise PansharpError(f"range fraction must be in (0, 1], got {self.range_fraction}")

    def sample_params(self, height: int, width: int, generator: torch.Generator) -> CameraParams:
        """Draw one set of parameters uniformly within the ranges, from ``generator``.

        Every parameter is drawn (in a fixed order) whether or not it is free, so that the
        stream of random numbers does not depend on the group.
        """
        u = torch.rand(9, generator=generator, dtype=torch.float64).tolist()
        sym = lambda v, half: (2 * v - 1) * half  # noqa: E731
        free, a, f = FREE[self.name], self.range_fraction, focal_length(height, width)
        kw: dict[str, float] = {}
        if "shift" in free:
            kw |= {"du": sym(u[0], a * width), "dv": sym(u[1], a * height)}
        if "rotation" in free:
            kw["theta_z"] = sym(u[2], a * math.pi)
        if "zoom" in free:
            kw["zoom"] = 1.0 / (0.5 + 0.5 * u[3])  # f/f' uniform in [0.5, 1]
        if "stretch" in free:
            kw |= {"mx": 0.5 + 0.5 * u[4], "my": 0.5 + 0.5 * u[5]}
        if "skew" in free:
            kw["skew"] = sym(u[6], f / 2)
        if "pantilt" in free:
            kw |= {"theta_x": sym(u[7], a * math.pi / 2), "theta_y": sym(u[8], a * math.pi / 2)}
        return CameraParams(**kw)

    def sample(self, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
        """One homography ``(1, 3, 3)`` float32 for the current step."""
        return homography(self.sample_params(height, width, generator), height, width).float()[None]


def warp(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``x'(p) = x(T⁻¹ p)``: bilinear, reflection padding, same size, dtype kept.

    Args:
        x: ``(B, C, H, W)``.
        t: ``(B, 3, 3)`` or ``(1, 3, 3)`` (shared by the batch), source → destination pixels.
    """
    b = check_shape(x, ["B", "C", "H", "W"], "x")["B"]
    check_shape(t, ["N", 3, 3], "homography")
    if t.shape[0] not in (1, b):
        raise PansharpError(f"{t.shape[0]} homographies for a batch of {b}")
    m = t.to(dtype=x.dtype, device=x.device).expand(b, 3, 3)
    return warp_perspective(x, m, tuple(x.shape[-2:]), mode="bilinear", padding_mode="reflection",
                            align_corners=True)
