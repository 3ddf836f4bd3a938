"""Tests of pansharp_cli.transforms.groups: the group facts of SPEC §2 and the warp convention."""

import math

import pytest
import torch

from pansharp_cli.transforms import groups
from pansharp_cli.errors import PansharpError
from pansharp_cli.transforms.groups import CameraParams, Group


def _smooth(h=64, w=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, 2, h // 8, w // 8, generator=g)
    return torch.nn.functional.interpolate(x, size=(h, w), mode="bicubic", align_corners=False)


def test_identity_at_zero_parameters():
    t = groups.homography(CameraParams(), 64, 48)
    assert torch.allclose(t, torch.eye(3, dtype=torch.float64), atol=1e-12)
    x = _smooth()
    assert torch.allclose(groups.warp(x, t.float()[None]), x, atol=1e-5)


def test_closure_of_camera_rotations():
    # T(R1) T(R2) = T(R1 R2) for 3D camera rotations with fixed intrinsics (paper Theorem 2).
    h = w = 128
    f, c = groups.focal_length(h), (w - 1) / 2
    k = groups.intrinsics(f, c, c)
    r1, r2 = groups.rotation(0.1, -0.05, 0.3), groups.rotation(-0.07, 0.12, -0.2)
    t = lambda r: k @ r @ torch.linalg.inv(k)  # noqa: E731
    lhs, rhs = t(r1) @ t(r2), t(r1 @ r2)
    assert torch.allclose(lhs / lhs[2, 2], rhs / rhs[2, 2], atol=1e-12)
    assert torch.allclose(r1 @ r1.T, torch.eye(3, dtype=torch.float64), atol=1e-12)


def test_inverse_undoes_the_warp_away_from_borders():
    # f = 100·96/1024 ≈ 9.4 px, so even small pan/tilt angles bend the frame strongly (the
    # paper's ±9° is close to its no-horizon bound atan(f/v0)); keep the centre in view.
    x = _smooth(96, 96, seed=1)
    t = groups.homography(CameraParams(theta_x=0.02, theta_y=-0.015, theta_z=0.2, zoom=1.1, du=3, dv=-2), 96, 96)
    back = groups.warp(groups.warp(x, t.float()[None]), torch.linalg.inv(t).float()[None])
    inner = (slice(None), slice(None), slice(24, 72), slice(24, 72))
    assert (back - x)[inner].abs().max() < 0.05  # two bilinear resamplings: ~0.026 measured
    assert (back - x)[inner].abs().mean() < 0.005


@pytest.mark.parametrize("tx,ty", [(0.0, 0.0), (0.1, 0.0), (0.0, -0.1), (0.05, 0.05)])
def test_pan_tilt_is_affine_iff_both_angles_are_zero(tx, ty):
    t = groups.homography(CameraParams(theta_x=tx, theta_y=ty, theta_z=0.3, zoom=1.3), 64, 64)
    affine = bool(abs(t[2, 0]) < 1e-12 and abs(t[2, 1]) < 1e-12)
    assert affine == (tx == 0 and ty == 0)


def test_warp_convention_against_hand_computed_points():
    # Source to destination: a shift of the principal point by (+3, -2) moves content by (+3, -2).
    x = torch.zeros(1, 1, 32, 32)
    x[0, 0, 10, 12] = 1.0  # row v=10, column u=12
    t = groups.homography(CameraParams(du=3.0, dv=-2.0), 32, 32)
    y = groups.warp(x, t.float()[None])
    assert (y[0, 0] == y.max()).nonzero().tolist() == [[8, 15]]
    # A 90° rotation about the centre c = 15.5: (u, v) -> (c - (v - c), c + (u - c)).
    t = groups.homography(CameraParams(theta_z=math.pi / 2), 32, 32)
    p = t @ torch.tensor([12.0, 10.0, 1.0], dtype=torch.float64)
    assert torch.allclose(p[:2] / p[2], torch.tensor([21.0, 12.0], dtype=torch.float64), atol=1e-9)
    y = groups.warp(x, t.float()[None])
    assert (y[0, 0] == y.max()).nonzero().tolist() == [[12, 21]]


def test_warp_keeps_float32_and_batches():
    x = _smooth().repeat(3, 1, 1, 1)
    out = groups.warp(x, Group("perspective").sample(64, 64, torch.Generator().manual_seed(0)))
    assert out.dtype == torch.float32 and out.shape == x.shape
    with pytest.raises(PansharpError, match="homographies for a batch"):
        groups.warp(x, torch.eye(3).expand(2, 3, 3))


@pytest.mark.parametrize("name", groups.GROUPS)
def test_each_group_samples_within_its_ranges_and_only_its_parameters(name):
    gen = torch.Generator().manual_seed(3)
    g = Group(name)
    free = groups.FREE[name]
    for _ in range(50):
        p = g.sample_params(256, 256, gen)
        assert (p.du != 0) == ("shift" in free) and abs(p.du) <= 0.1 * 256
        assert (p.theta_z != 0) == ("rotation" in free) and abs(p.theta_z) <= math.radians(18) + 1e-12
        assert (p.zoom != 1) == ("zoom" in free) and 1 <= p.zoom <= 2
        assert (p.skew != 0) == ("skew" in free) and abs(p.skew) <= groups.focal_length(256) / 2
        assert ((p.mx, p.my) != (1, 1)) == ("stretch" in free) and 0.5 <= p.mx <= 1
        assert (p.theta_x != 0) == ("pantilt" in free) and abs(p.theta_x) <= math.radians(9) + 1e-12


def test_sampling_is_seeded_and_range_fraction_scales():
    a = Group("pan-tilt").sample(64, 64, torch.Generator().manual_seed(9))
    b = Group("pan-tilt").sample(64, 64, torch.Generator().manual_seed(9))
    assert torch.equal(a, b)
    gen = torch.Generator().manual_seed(0)
    big = max(abs(Group("pan-tilt", 1.0).sample_params(64, 64, gen).theta_x) for _ in range(200))
    assert math.radians(60) < big <= math.pi / 2
    with pytest.raises(PansharpError, match="unknown group"):
        Group("mirror")
    with pytest.raises(PansharpError, match="range fraction"):
        Group("shift", 0.0)


def _past_horizon(t: torch.Tensor, height: int, width: int) -> float:
    """Fraction of destination pixels whose source lies behind the camera (w <= 0)."""
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64),
                          indexing="ij")
    p = torch.stack([u.flatten(), v.flatten(), torch.ones(height * width, dtype=torch.float64)])
    return float(((torch.linalg.inv(t) @ p)[2] <= 0).double().mean())


def test_a_wide_tile_is_a_crop_of_the_square_one():
    # f scales with the larger side (SPEC §2), so a 256×512 tile under the largest pan/tilt of
    # the paper's range sees past the horizon no more than the 512×512 tile it is cut from
    # (1.8 % of its pixels, against 7.5 % for the square; with f from the height it was 19 %).
    p = CameraParams(theta_x=math.pi / 20, theta_y=math.pi / 20)  # ±9°: the range's corner
    wide, square = groups.homography(p, 256, 512), groups.homography(p, 512, 512)
    assert groups.focal_length(256, 512) == groups.focal_length(512, 512) == 50.0
    assert _past_horizon(wide, 256, 512) <= _past_horizon(square, 512, 512)
