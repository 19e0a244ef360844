"""The engine's cell-list pair search against brute force (PHYSICS.md §2.6)."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import engine


def engine_pairs(x: np.ndarray, radius: np.ndarray, box: np.ndarray, periodic: bool) -> set[tuple[int, int]]:
    n, ndim = x.shape
    maxpairs = n * (n - 1) // 2 + 1
    pi, pj, npairs, ierr = engine().asph_api.api_find_pairs(
        np.ascontiguousarray(x.T), radius, box, int(periodic), maxpairs)
    assert ierr == 0
    pairs = [tuple(sorted((int(a) - 1, int(b) - 1))) for a, b in zip(pi[:npairs], pj[:npairs])]
    assert len(pairs) == len(set(pairs)), "a pair was listed twice"
    return set(pairs)


def brute_pairs(x: np.ndarray, radius: np.ndarray, box: np.ndarray, periodic: bool) -> set[tuple[int, int]]:
    d = x[:, None, :] - x[None, :, :]
    if periodic:
        d -= box * np.round(d / box)
    r = np.sqrt((d**2).sum(axis=-1))
    cut = np.maximum(radius[:, None], radius[None, :])
    i, j = np.nonzero(np.triu(r < cut, k=1))
    return set(zip(i.tolist(), j.tolist()))


@pytest.mark.parametrize("ndim", [1, 2, 3])
@pytest.mark.parametrize("periodic", [True, False])
@pytest.mark.parametrize("layout", ["random", "lattice"])
def test_pairs_match_brute_force(ndim: int, periodic: bool, layout: str) -> None:
    rng = np.random.default_rng(10 * ndim + periodic)
    box = np.array([1.0, 0.7, 1.3][:ndim])
    n = {1: 300, 2: 600, 3: 700}[ndim]
    if layout == "random":
        x = rng.uniform(0, 1, (n, ndim)) * box
    else:
        k = int(round(n ** (1 / ndim)))
        axes = [(np.arange(k) + 0.5) / k * b for b in box]
        x = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, ndim)
    spacing = (np.prod(box) / len(x)) ** (1 / ndim)
    # radii spread over a factor 4, as in a shock tube's density contrast
    radius = 3.0 * spacing * rng.uniform(0.6, 2.4, len(x))
    radius = np.minimum(radius, 0.45 * box.min())
    assert engine_pairs(x, radius, box, periodic) == brute_pairs(x, radius, box, periodic)


def test_radius_reaching_half_the_box_is_refused() -> None:
    x = np.array([[0.1], [0.5], [0.9]])
    _, _, _, ierr = engine().asph_api.api_find_pairs(np.ascontiguousarray(x.T), np.array([0.6, 0.1, 0.1]),
                                                    np.array([1.0]), 1, 10)
    assert ierr == 2
    msg = engine().asph_api.api_error_message().decode().strip()
    assert "too few particles for the kernel" in msg


def _metrics(rng: np.random.Generator, n: int, ndim: int, h0: float) -> np.ndarray:
    """Random ellipsoid metrics M = R diag(1/h^2) R^T: lengths h0 x [0.3, 3] and aspect
    ratios up to 10 at random orientations (the tilted, compressed kernels of a pancake)."""
    m = np.empty((n, ndim, ndim))
    for k in range(n):
        q, _ = np.linalg.qr(rng.normal(size=(ndim, ndim)))
        h = h0 * rng.uniform(0.3, 3.0) * np.exp(rng.uniform(-1.15, 1.15, ndim))
        m[k] = (q / h**2) @ q.T
        m[k] = 0.5 * (m[k] + m[k].T)
    return m


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("periodic", [True, False])
def test_aniso_pairs_match_brute_force(ndim: int, periodic: bool) -> None:
    # ASPH lists a pair when either ellipsoid x^T M x < eta_cut^2 holds it; build_pairs skips
    # the cells outside each ellipse's reach (in 2D row by row), which must lose none
    rng = np.random.default_rng(7 * ndim + periodic)
    box = np.array([1.0, 0.8, 1.2][:ndim])
    n = {2: 700, 3: 1500}[ndim]
    x = rng.uniform(0, 1, (n, ndim)) * box
    spacing = (np.prod(box) / n) ** (1 / ndim)
    eta_cut = 3.6
    metric = _metrics(rng, n, ndim, {2: 1.2, 3: 0.5}[ndim] * spacing)
    longest = 1.0 / np.sqrt(np.linalg.eigvalsh(metric)[:, 0])
    keep = eta_cut * longest < 0.45 * box.min()       # build_pairs refuses a kernel reaching half the box
    x, metric, longest = x[keep], metric[keep], longest[keep]
    n = len(x)
    maxpairs = n * (n - 1) // 2 + 1
    pi, pj, npairs, ierr = engine().asph_api.api_find_pairs_aniso(
        np.ascontiguousarray(x.T), np.ascontiguousarray(metric.transpose(1, 2, 0)), eta_cut * longest,
        eta_cut, box, int(periodic), maxpairs)
    assert ierr == 0
    found = [tuple(sorted((int(a) - 1, int(b) - 1))) for a, b in zip(pi[:npairs], pj[:npairs])]
    assert len(found) == len(set(found)), "a pair was listed twice"
    d = x[:, None, :] - x[None, :, :]
    if periodic:
        d -= box * np.round(d / box)
    q_i = np.einsum("ija,iab,ijb->ij", d, metric, d)       # in particle i's metric
    inside = (q_i < eta_cut**2) | (q_i.T < eta_cut**2)
    i, j = np.nonzero(np.triu(inside, k=1))
    assert set(found) == set(zip(i.tolist(), j.tolist()))
    assert len(found) > 5 * n        # pairs to lose (2D: ~30 per particle, 3D: ~9)
