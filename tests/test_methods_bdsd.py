"""Tests of pansharp_cli.methods.bdsd: BDSD-PC's constrained fit and its fusion."""

import pytest
import torch

from pansharp_cli.methods import bdsd
from pansharp_cli.metrics import indices as metrics
from pansharp_cli.tiling.grid import Grid

from test_methods_glp import _fuse, _pair


def _problem(n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(200, n, generator=g, dtype=torch.float64)
    return a, torch.randn(200, generator=g, dtype=torch.float64)


def test_a_feasible_least_squares_solution_is_returned_as_it_is():
    a, _ = _problem(5, 0)
    x_true = torch.tensor([0.7, -0.2, -0.1, -0.05, -0.3], dtype=torch.float64)
    signs = torch.tensor([1, -1, -1, -1, -1], dtype=torch.float64)
    b = a @ x_true
    x = bdsd.constrained_lsq(a.T @ a, a.T @ b, signs)
    assert torch.allclose(x, x_true, atol=1e-10)


@pytest.mark.parametrize("seed", range(5))
def test_the_constrained_solution_satisfies_the_optimality_conditions(seed):
    """KKT: every variable on its side; where one is free the gradient vanishes, where one is at
    its bound (0) the gradient pushes it outwards."""
    a, b = _problem(6, seed)
    signs = torch.tensor([1, -1, -1, -1, -1, -1], dtype=torch.float64)
    x = bdsd.constrained_lsq(a.T @ a, a.T @ b, signs)
    assert bool((signs * x >= -1e-12).all())
    grad = 2 * (a.T @ (a @ x - b))
    free = x.abs() > 1e-12
    assert torch.allclose(grad[free], torch.zeros_like(grad[free]), atol=1e-8)
    assert bool((signs[~free] * grad[~free] >= -1e-8).all())  # moving into the feasible side does not help


@pytest.mark.parametrize("bands,ratio", [(4, 4), (8, 4), (4, 2), (8, 2)])
def test_bdsd_pc_beats_interpolation_and_keeps_its_constraints(bands, ratio):
    """Wald's protocol on a synthetic scene with per-band blurs: ERGAS at most 0.7 × bicubic
    interpolation's; the fitted pan gains are ≥ 0 and the MS weights ≤ 0 (``γ``)."""
    from pansharp_cli.methods.classical import ClassicalOptions
    from pansharp_cli.methods.fusers import ClassicalFuser, fuse_whole
    import numpy as np

    truth, ms, pan, mtf = _pair(bands, ratio)
    base = metrics.ergas(_fuse("interp", ms, pan, mtf, Grid(ratio)), truth, ratio).item()
    fuser = ClassicalFuser(ClassicalOptions(method="bdsd-pc"), mtf)
    ones = lambda x: np.ones(x.shape[1:], dtype=bool)  # noqa: E731
    out, _ = fuse_whole(ms.float().numpy(), ones(ms), pan.float().numpy(), ones(pan), Grid(ratio), fuser, mtf)
    got = metrics.ergas(out.double(), truth, ratio).item()
    assert got < 0.7 * base, (got, base)
    gamma = fuser.params.gamma
    assert gamma.shape == (bands + 1, bands) and bool((gamma[0] >= 0).all()) and bool((gamma[1:] <= 0).all())
    assert bool((gamma[0] > 0).any())  # the pan's detail is injected


def test_a_gain_of_the_pan_changes_nothing():
    truth, ms, pan, mtf = _pair(4, 4, size=128)
    a = _fuse("bdsd-pc", ms, pan, mtf, Grid(4))
    b = _fuse("bdsd-pc", ms, 1.7 * pan, mtf, Grid(4))
    assert (a - b).abs().max() < 1e-4
