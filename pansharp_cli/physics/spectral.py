"""The spectral response of the pan: ``pan ≈ Σ_c w_c ms_c`` (``SPEC.md`` §1), the SRF choices
(average, fixed, regressed on the scene) and the least squares they need.

Convention: weights ``(C,)`` float64, ``w ≥ 0``, not renormalised; a regression fits the pan
degraded by ``A_SR`` on the LR-MS with a free constant that stays out of the weights.
"""

from __future__ import annotations

import math

import torch

from ..errors import PansharpError, UsageError, check_shape


def apply_srf(x: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Synthetic pan ``R_pan x = Σ_c w_c x_c``: ``(B, C, H, W)``, ``(C,)`` → ``(B, 1, H, W)``."""
    c = check_shape(x, ["B", "C", "H", "W"], "x")["C"]
    check_shape(weights, [c], "srf weights")
    return torch.einsum("bchw,c->bhw", x, weights.to(x.dtype)).unsqueeze(1)


def srf_average(bands: int) -> torch.Tensor:
    """Flat SRF ``w_c = 1/C`` (the paper's default), ``(C,)`` float64."""
    return torch.full((bands,), 1.0 / bands, dtype=torch.float64)


def check_srf_weights(weights: list[float] | tuple[float, ...]) -> None:
    """Refuse SRF weights that cannot describe a pan (:class:`UsageError` naming
    ``--srf-weights``): non-finite, negative, or all zero. They need not sum to 1."""
    text = ",".join(f"{w:g}" for w in weights)
    if not weights or not all(math.isfinite(w) for w in weights):
        raise UsageError(f"--srf-weights {text}: every weight must be a finite number")
    if any(w < 0 for w in weights):
        raise UsageError(f"--srf-weights {text}: weights must not be negative (a pan is a non-negative "
                         "combination of the bands)")
    if not any(w > 0 for w in weights):
        raise UsageError(f"--srf-weights {text}: at least one weight must be positive")


def srf_fixed(weights: list[float] | tuple[float, ...], bands: int) -> torch.Tensor:
    """User-given SRF weights (checked by :func:`check_srf_weights`), used as given (not
    renormalised), ``(C,)`` float64."""
    check_srf_weights(weights)
    if len(weights) != bands:
        raise PansharpError(f"{len(weights)} SRF weights given for {bands} bands")
    return torch.tensor(list(weights), dtype=torch.float64)


def solve_normal_equations(xtx: torch.Tensor, xty: torch.Tensor) -> torch.Tensor:
    """Least-squares coefficients from accumulated normal equations ``XᵀX β = Xᵀy``.

    Args:
        xtx: ``(P, P)``; xty: ``(P,)``; both float64 (accumulated over windows).

    Returns:
        ``(P,)`` float64. Uses ``lstsq`` so that collinear bands still give an answer.
    """
    check_shape(xtx, ["P", "P"], "XtX")
    return torch.linalg.lstsq(xtx, xty.unsqueeze(-1)).solution.squeeze(-1)


def solve_nonnegative(xtx: torch.Tensor, xty: torch.Tensor, tol: float = 1e-12) -> torch.Tensor:
    """Non-negative least squares from normal equations: ``argmin_{β ≥ 0} ‖Xβ − y‖²`` given
    ``XᵀX`` ``(P, P)`` and ``Xᵀy`` ``(P,)`` float64 (Lawson & Hanson 1974, active set).

    A spectral response is non-negative; unconstrained least squares on strongly correlated
    bands (8-band WorldView, Landsat) returns large weights of both signs, and a synthetic pan
    built from them matches the pan only by cancellation. Returns ``(P,)`` float64.
    """
    check_shape(xtx, ["P", "P"], "XtX")
    p = xty.shape[0]
    scale = float(torch.diagonal(xtx).max()) or 1.0
    w = torch.zeros(p, dtype=torch.float64)
    passive = torch.zeros(p, dtype=torch.bool)
    for _ in range(3 * p + 10):
        grad = xty - xtx @ w
        free = ~passive
        if not free.any() or float(grad[free].max()) <= tol * scale:
            break
        j = int(torch.where(free, grad, torch.tensor(-math.inf, dtype=torch.float64)).argmax())
        passive[j] = True
        while True:
            z = torch.zeros(p, dtype=torch.float64)
            idx = passive.nonzero().squeeze(-1)
            z[idx] = torch.linalg.lstsq(xtx[idx][:, idx], xty[idx].unsqueeze(-1)).solution.squeeze(-1)
            if bool((z[idx] > 0).all()):
                w = z
                break
            neg = idx[z[idx] <= 0]
            alpha = float(torch.min(w[neg] / (w[neg] - z[neg]).clamp_min(1e-300)))
            w = w + alpha * (z - w)
            passive &= w > tol
            w[~passive] = 0.0
    return w


def srf_sums(ms_lr: torch.Tensor, pan_lr: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Normal-equation sums of the pan on the MS bands **and a constant** (last column):
    ``ms_lr (C, N)``, ``pan_lr (N,)`` → ``(XᵀX (C+1, C+1), Xᵀy (C+1,))`` float64, ``X = [ms, 1]``.
    Sums of several tiles add up; :func:`srf_from_sums` solves them."""
    x = torch.cat([ms_lr.double(), torch.ones(1, ms_lr.shape[-1], dtype=torch.float64)])
    return x @ x.T, x @ pan_lr.double()


def srf_from_sums(xtx: torch.Tensor, xty: torch.Tensor) -> tuple[torch.Tensor, float]:
    """The SRF ``w ≥ 0`` and the intercept ``b`` (free in sign) minimising
    ``‖pan − Σ w_c ms_c − b‖²``, from :func:`srf_sums`: the constant is eliminated by centring
    (``b = μ_pan − w·μ_ms``), then non-negative least squares (:func:`solve_nonnegative`) on the
    centred sums. A dark-level offset then stays in ``b`` and out of the weights (pan =
    0.5·b1 + 0.5·b2 + 0.2 gives ``w = (0.5, 0.5)``, ``b = 0.2``). Returns ``((C,) float64, b)``."""
    c = xtx.shape[0] - 1
    n = float(xtx[c, c])
    if n <= c:
        raise PansharpError(f"too few valid pixels ({n:.0f}) to regress the pan on {c} MS bands")
    mu_x, mu_y = xtx[:c, c] / n, float(xty[c]) / n
    cxx = xtx[:c, :c] - n * torch.outer(mu_x, mu_x)
    cxy = xty[:c] - n * mu_x * mu_y
    w = solve_nonnegative(cxx, cxy)
    return w, mu_y - float(w @ mu_x)


def srf_from_samples(samples) -> torch.Tensor:
    """The SRF of :func:`srf_from_sums` fitted on every ``(ms_lr (C, N), pan_lr (N,))`` pair of
    ``samples`` together (tiles, windows): their sums added, then solved once. ``(C,)`` float64."""
    sums = [srf_sums(x, y) for x, y in samples]
    return srf_from_sums(sum(s[0] for s in sums), sum(s[1] for s in sums))[0]


def srf_regress(ms_lr: torch.Tensor, pan_lr: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """SRF by non-negative least squares of the pan on the MS at reduced resolution, with a
    free constant that is dropped from the SRF (:func:`srf_from_sums`).

    Args:
        ms_lr: ``(B, C, h, w)`` the LR-MS; pan_lr: ``(B, 1, h, w)`` the pan degraded by ``A_SR``.
        mask: optional ``(B, 1, h, w)`` bool, True where valid.

    Returns:
        ``(C,)`` float64 weights ``w ≥ 0`` minimising ``‖pan_lr − Σ w_c ms_c − b‖²``.
    """
    c = check_shape(ms_lr, ["B", "C", "h", "w"], "ms_lr")["C"]
    check_shape(pan_lr, [ms_lr.shape[0], 1, ms_lr.shape[2], ms_lr.shape[3]], "pan_lr")
    x = ms_lr.permute(1, 0, 2, 3).reshape(c, -1)
    y = pan_lr.reshape(-1)
    if mask is not None:
        keep = mask.reshape(-1)
        x, y = x[:, keep], y[keep]
    return srf_from_sums(*srf_sums(x, y))[0]


def srf_for_tiles(mode: str, bands: int, tiles, mtf, weights: tuple[float, ...] | None = None,
                  grid=None) -> torch.Tensor:
    """The SRF a training run or an adaptation learns with, ``(C,)`` float64.

    Args:
        mode: ``"average"`` (:func:`srf_average`), ``"fixed"`` (``weights``, :func:`srf_fixed`)
            or ``"regress"``: :func:`srf_from_samples` of every tile's LR-MS against its pan
            degraded by ``A_SR`` with ``mtf``'s pan kernel (float64).
        tiles: dicts with ``ms`` ``(C, h, w)`` and ``pan`` ``(1, r·h, r·w)`` tensors; optional
            ``ms_valid`` ``(1, h, w)`` and ``pan_valid`` ``(1, r·h, r·w)`` (1 valid, 0 not): an LR
            pixel then counts where its MS is valid and the pan kernel's footprint is
            (:func:`operators.valid_after_blur`).
        mtf: a :class:`kernels.MTF` (its ratio, pan kernel and padding).
        grid: the LR grid the tiles' MS is on (:class:`tiling.grid.Grid`; None: the center grid),
            where the pan is degraded (:func:`operators.a_sr_on`).
    """
    from .operators import a_sr_on, valid_after_blur
    from ..tiling.grid import Grid

    if mode == "fixed":
        return srf_fixed(list(weights or ()), bands)
    if mode == "average":
        return srf_average(bands)
    if mode != "regress":
        raise PansharpError(f"unknown SRF mode {mode!r}")
    grid = grid if grid is not None else Grid(mtf.ratio)
    sigma = (mtf.pan_sigma(),)

    def sample(t: dict) -> tuple[torch.Tensor, torch.Tensor]:
        x = t["ms"].reshape(bands, -1)
        y = a_sr_on(t["pan"][None].double(), sigma, grid, mtf.padding).reshape(-1)
        if "ms_valid" in t:
            pan_bad = a_sr_on(1.0 - t["pan_valid"][None].double(), sigma, grid, mtf.padding)[0]
            keep = ((t["ms_valid"] > 0) & valid_after_blur(pan_bad)).reshape(-1)
            x, y = x[:, keep], y[keep]
        return x, y
    return srf_from_samples(sample(t) for t in tiles)
