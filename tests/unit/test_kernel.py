"""The Gaussian kernel of the engine against independent quadrature (PHYSICS.md §2.1)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, special

from conftest import engine

SURFACE = {1: 2.0, 2: 2.0 * np.pi, 3: 4.0 * np.pi}  # area of the unit sphere in D dimensions


def kernel(ndim: int, r: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    r = np.atleast_1d(np.asarray(r, dtype=np.float64))
    w, g = engine().asph_api.api_kernel(ndim, r**2, h)
    return w, g


@pytest.mark.parametrize("ndim", [1, 2, 3])
@pytest.mark.parametrize("h", [0.3, 1.0, 2.5])
def test_normalised_including_truncation(ndim: int, h: float) -> None:
    # radial quadrature of W over the kernel's support, r < 3h
    val, _ = integrate.quad(lambda r: SURFACE[ndim] * r ** (ndim - 1) * kernel(ndim, r, h)[0][0],
                            0.0, 3.0 * h, epsabs=1e-13, epsrel=1e-13, limit=200)
    assert val == pytest.approx(1.0, abs=1e-10)
    assert kernel(ndim, 3.0 * h * (1 + 1e-12), h)[0][0] == 0.0


@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_second_moment_matches_truncated_gaussian(ndim: int) -> None:
    h = 0.7
    m2, _ = integrate.quad(lambda r: SURFACE[ndim] * r ** (ndim + 1) * kernel(ndim, r, h)[0][0],
                           0.0, 3.0 * h, epsabs=1e-13, epsrel=1e-12, limit=200)
    # <r^2> of exp(-r^2/h^2) cut at 3h: (D/2) h^2 P(D/2 + 1, 9) / P(D/2, 9), P regularised
    a = ndim / 2.0
    expected = a * h**2 * special.gammainc(a + 1, 9.0) / special.gammainc(a, 9.0)
    assert m2 == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_centroid_is_the_centre(ndim: int) -> None:
    # midpoint quadrature on a grid that does not share the kernel's centre
    h, step = 1.0, 0.04
    c = np.array([0.0123, -0.0271, 0.0317][:ndim])
    axis = np.arange(-3.5, 3.5, step) + step / 2
    grid = np.stack(np.meshgrid(*([axis] * ndim), indexing="ij"), axis=-1).reshape(-1, ndim)
    w, _ = kernel(ndim, np.linalg.norm(grid - c, axis=1), h)
    mass = w.sum() * step**ndim
    centroid = (w[:, None] * grid).sum(axis=0) * step**ndim / mass
    assert mass == pytest.approx(1.0, abs=2e-3)      # the grid cuts the edge at eta = 3
    assert np.allclose(centroid, c, atol=2e-3 * h)


@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_gradient_matches_finite_differences(ndim: int) -> None:
    rng = np.random.default_rng(4)
    h, eps = 0.8, 1e-6
    for _ in range(20):
        x = rng.uniform(-2.0, 2.0, ndim)
        if not 0.05 < np.linalg.norm(x) < 2.3:
            continue
        _, g = kernel(ndim, np.linalg.norm(x), h)
        for d in range(ndim):
            e = np.zeros(ndim)
            e[d] = eps
            wp, _ = kernel(ndim, np.linalg.norm(x + e), h)
            wm, _ = kernel(ndim, np.linalg.norm(x - e), h)
            assert g[0] * x[d] == pytest.approx((wp[0] - wm[0]) / (2 * eps), rel=1e-6, abs=1e-10)


@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_lattice_sum_is_the_number_density(ndim: int) -> None:
    # Poisson summation: on a unit lattice the untruncated Gaussian sums to
    # 1 + 2 D exp(-pi^2 h^2) + ...; the cut at 3h moves the sum by a few W(3h) ~ 1e-4
    h = 1.2
    axis = np.arange(-5, 6, dtype=float)
    pts = np.stack(np.meshgrid(*([axis] * ndim), indexing="ij"), axis=-1).reshape(-1, ndim)
    w, _ = kernel(ndim, np.linalg.norm(pts, axis=1), h)
    assert w.sum() == pytest.approx(1.0, abs=2 * ndim * np.exp(-np.pi**2 * h**2) + 3e-4 * ndim)
