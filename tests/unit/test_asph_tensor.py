"""The ASPH kernel and smoothing tensor against independent truth (PHYSICS.md §3)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg

from conftest import engine


def random_spd(rng: np.random.Generator, ndim: int, aspect: float, scale: float = 1.0) -> np.ndarray:
    """A metric M = R diag(1/h^2) R^T with principal lengths spanning `aspect`."""
    q, _ = np.linalg.qr(rng.normal(size=(ndim, ndim)))
    h = scale * np.geomspace(1.0, 1.0 / aspect, ndim) if ndim > 1 else np.array([scale])
    return q @ np.diag(1.0 / h**2) @ q.T


def pair_kernel(x: np.ndarray, mi: np.ndarray, mj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """W_ij = (W_i + W_j)/2 and grad_i W_ij at separations x (n, ndim), computed as the
    force loop computes them (its gradient is asph_hydro's aniso_pair_gradient)."""
    w, grad = engine().asph_api.api_kernel_aniso(np.asfortranarray(x.T), np.asfortranarray(mi),
                                                 np.asfortranarray(mj))
    return w, grad.T


def kernel(x: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One particle's kernel W_i and its gradient: the pair kernel with M_j = M_i."""
    return pair_kernel(x, m, m)


@pytest.mark.parametrize("ndim", [1, 2, 3])
@pytest.mark.parametrize("aspect", [1.0, 10.0, 1000.0])
def test_normalised_for_random_tensors(ndim: int, aspect: float) -> None:
    # integrate in eta space: x = G^-1 eta, dx = det(G)^-1 deta, on a midpoint grid of
    # the eta ball |eta| < 3 (independent of how the engine factorises M)
    rng = np.random.default_rng(ndim * 7 + int(aspect))
    m = random_spd(rng, ndim, aspect, scale=0.3)
    lam, vec = np.linalg.eigh(m)
    ginv = vec @ np.diag(lam**-0.5) @ vec.T
    step = {1: 0.001, 2: 0.02, 3: 0.06}[ndim]
    axis = np.arange(-3.0, 3.0, step) + step / 2
    eta = np.stack(np.meshgrid(*([axis] * ndim), indexing="ij"), axis=-1).reshape(-1, ndim)
    x = eta @ ginv.T
    w, _ = kernel(x, m)
    integral = w.sum() * step**ndim * np.linalg.det(ginv)
    assert integral == pytest.approx(1.0, abs={1: 1e-6, 2: 2e-3, 3: 6e-3}[ndim])


@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_gradient_matches_finite_differences(ndim: int) -> None:
    rng = np.random.default_rng(3)
    m = random_spd(rng, ndim, 50.0, scale=0.5)
    eps = 1e-7
    for _ in range(10):
        x = rng.normal(scale=0.2, size=(1, ndim))
        _, g = kernel(x, m)
        for d in range(ndim):
            e = np.zeros((1, ndim))
            e[0, d] = eps
            fd = (kernel(x + e, m)[0] - kernel(x - e, m)[0]) / (2 * eps)
            assert g[0, d] == pytest.approx(fd[0], rel=1e-5, abs=1e-9 * np.abs(g).max())


@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_pair_gradient_matches_finite_differences(ndim: int) -> None:
    # the force loop's grad_i W_ij for two different metrics against central differences of
    # W_ij = (W_i + W_j)/2, at separations inside i's kernel (|eta_i| < 2.5; j's kernel is
    # non-zero at 40-60 % of them): measured worst relative difference 1e-9 (1D), 2e-8 (2D, 3D)
    rng = np.random.default_rng(11 + ndim)
    mi = random_spd(rng, ndim, 20.0, scale=0.5)
    mj = random_spd(rng, ndim, 5.0, scale=0.3)
    lam, vec = np.linalg.eigh(mi)
    eta = rng.normal(size=(40, ndim))
    eta *= (2.5 * rng.random((40, 1)) ** (1.0 / ndim)) / np.linalg.norm(eta, axis=1, keepdims=True)
    x = eta @ (vec @ np.diag(lam**-0.5) @ vec.T).T
    w, g = pair_kernel(x, mi, mj)
    assert (w > 0).all()
    eps = 1e-7
    for d in range(ndim):
        e = np.zeros(ndim)
        e[d] = eps
        fd = (pair_kernel(x + e, mi, mj)[0] - pair_kernel(x - e, mi, mj)[0]) / (2 * eps)
        assert np.allclose(g[:, d], fd, rtol=1e-5, atol=1e-9 * np.abs(g).max())
    # grad_j W_ji = -grad_i W_ij exactly (the pair force conserves momentum): the same pair
    # seen from j is the separation -x with the metrics swapped
    w_ji, g_ji = pair_kernel(-x, mj, mi)
    assert np.array_equal(w_ji, w) and np.array_equal(g_ji, -g)


@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_isotropic_tensor_is_the_scalar_kernel(ndim: int) -> None:
    h = 0.37
    r = np.linspace(0.0, 3.2 * h, 200)
    x = np.zeros((r.size, ndim))
    x[:, 0] = r
    w_tensor, _ = kernel(x, np.eye(ndim) / h**2)
    w_scalar, _ = engine().asph_api.api_kernel(ndim, r**2, h)
    assert np.allclose(w_tensor, w_scalar, rtol=1e-14, atol=0)


def evolve(m0: np.ndarray, sigma: np.ndarray, t: float, steps: int) -> np.ndarray:
    m = np.asfortranarray(m0)
    for _ in range(steps):
        m = engine().asph_api.api_evolve_metric(t / steps, np.asfortranarray(sigma), m)
    return m


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("flow", ["compression", "rotation", "shear", "random"])
def test_metric_follows_the_exact_deformation(ndim: int, flow: str) -> None:
    # a stationary linear flow v = A x deforms material by F = expm(A t): the ellipsoid
    # x^T M0 x = 1 becomes x^T F^-T M0 F^-1 x = 1
    rng = np.random.default_rng(11)
    a = np.zeros((ndim, ndim))
    if flow == "compression":
        a[0, 0] = -2.0
    elif flow == "rotation":
        a[0, 1], a[1, 0] = -3.0, 3.0
    elif flow == "shear":
        a[0, 1] = 2.0
    else:
        a = rng.normal(size=(ndim, ndim))
    m0 = random_spd(rng, ndim, 3.0)
    t = 0.7
    f_inv = linalg.expm(-a * t)
    exact = f_inv.T @ m0 @ f_inv
    got = evolve(m0, a, t, 50)
    assert np.allclose(got, exact, rtol=1e-10, atol=1e-10 * np.abs(exact).max())
    assert np.allclose(got, got.T)
    if flow == "rotation":  # rigid rotation keeps the principal lengths
        assert np.allclose(np.linalg.eigvalsh(got), np.linalg.eigvalsh(m0), rtol=1e-12)


def test_metric_stays_positive_definite_for_any_step() -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        m = random_spd(rng, 3, 100.0)
        sigma = rng.normal(scale=4.0, size=(3, 3))
        got = evolve(m, sigma, 1.0, 1)   # |dt sigma| ~ 10: forward Euler would fail beyond ~0.5
        e = linalg.expm(-sigma)
        if np.linalg.cond(e.T @ m @ e) > 1e12:
            continue                     # not representable in double precision at all
        assert np.all(np.linalg.eigvalsh(0.5 * (got + got.T)) > 0)


@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_inversion_test_of_the_switch(ndim: int) -> None:
    fires = lambda s, t: bool(engine().asph_api.api_inverts_within(np.asfortranarray(s), t))  # noqa: E731
    comp = np.zeros((ndim, ndim))
    comp[0, 0] = -4.0              # uniaxial compression inverts at t = 1/4
    assert fires(comp, 0.26) and not fires(comp, 0.24)
    assert not fires(-comp, 100.0)  # expansion never
    if ndim >= 2:
        rot = np.zeros((ndim, ndim))
        rot[0, 1], rot[1, 0] = -5.0, 5.0
        shear = np.zeros((ndim, ndim))
        shear[0, 1] = 7.0
        assert not fires(rot, 100.0) and not fires(shear, 100.0)
    # a random gradient: compare with the smallest positive real root of det(I + t sigma)
    rng = np.random.default_rng(ndim)
    for _ in range(200):
        s = rng.normal(size=(ndim, ndim))
        ts = np.linspace(1e-6, 3.0, 3001)
        dets = np.linalg.det(np.eye(ndim) + ts[:, None, None] * s)
        crossing = ts[np.argmax(dets <= 0)] if (dets <= 0).any() else np.inf
        if np.isfinite(crossing) and crossing < 2.9:
            assert fires(s, crossing + 2e-3) and not fires(s, max(crossing - 2e-3, 1e-7))
        elif not np.isfinite(crossing):
            assert not fires(s, 3.0)
