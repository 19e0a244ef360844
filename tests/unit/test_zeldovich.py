"""Tests of the Zel'dovich pancake (asph.reference.zeldovich) and EdS helpers (asph.reference.eds).

Code units of PHYSICS.md §1.6: H0 = 1, 4 pi G = 3/2, L = 1, mean comoving density 1.
"""
from __future__ import annotations

import numpy as np
import pytest

from asph.reference import eds
from asph.reference.zeldovich import PlaneWavePancake

A_I, A_C, A_END = 1.0 / 28.0, 1.0 / 7.0, 3.0 / 14.0


def lattice_1d(n: int, length: float = 1.0) -> np.ndarray:
    """q_j = (j + 1/2) L/n - L/2 on [-L/2, L/2) (PHYSICS.md §5.4)."""
    return (np.arange(n) + 0.5) * length / n - 0.5 * length


# --------------------------------------------------------------------------- EdS helpers
def test_tau_published_values() -> None:
    # published to 3 or 4 decimals (PHYSICS.md §5.1): agree to half a unit of the last digit
    for a, ref, tol in [(A_I, -10.583, 0.5e-3), (A_C, -5.2915, 0.5e-4), (A_END, -4.3205, 0.5e-4)]:
        assert abs(eds.tau_of_a(a) - ref) <= tol
    assert eds.tau_of_a(A_I) == pytest.approx(-4.0 * np.sqrt(7.0), rel=1e-15)
    assert eds.tau_of_a(1.0) == -2.0


def test_eds_factors_closed_forms() -> None:
    a = np.array([A_I, 0.1, A_C, 0.5, 1.0])
    np.testing.assert_allclose(eds.a_of_tau(eds.tau_of_a(a)), a, rtol=1e-14)
    a1, a2 = A_I, A_END
    # drift = tau(a2) - tau(a1) = ∫ dt/a^2 with dt = a^{1/2} da
    assert eds.drift_factor(a1, a2) == pytest.approx(eds.tau_of_a(a2) - eds.tau_of_a(a1), rel=1e-14)
    xs, ws = np.polynomial.legendre.leggauss(30)
    aa = 0.5 * (a2 - a1) * xs + 0.5 * (a2 + a1)

    def quad(f):
        return 0.5 * (a2 - a1) * np.sum(ws * f(aa))

    assert eds.drift_factor(a1, a2) == pytest.approx(quad(lambda a: a**0.5 / a**2), rel=1e-12)
    assert eds.gravity_kick_factor(a1, a2) == pytest.approx(quad(lambda a: a**0.5 / a), rel=1e-12)
    assert eds.hydro_kick_factor(a1, a2) == eds.drift_factor(a1, a2)
    # gravity kick = ∫ a dtau
    taus = 0.5 * (eds.tau_of_a(a2) - eds.tau_of_a(a1)) * xs + 0.5 * (eds.tau_of_a(a2) + eds.tau_of_a(a1))
    kick = 0.5 * (eds.tau_of_a(a2) - eds.tau_of_a(a1)) * np.sum(ws * eds.a_of_tau(taus))
    assert eds.gravity_kick_factor(a1, a2) == pytest.approx(kick, rel=1e-12)
    # dt = a^{1/2} da: t(a) and H(a)
    assert eds.t_of_a(1.0) == pytest.approx(2.0 / 3.0)
    assert eds.hubble(A_C) == pytest.approx(7.0**1.5)
    # t/t0 at a_i, a_c, a_end (PHYSICS.md §5.1)
    t0 = eds.t_of_a(1.0)
    for a, ref in [(A_I, 6.75e-3), (A_C, 5.40e-2), (A_END, 9.92e-2)]:
        assert eds.t_of_a(a) / t0 == pytest.approx(ref, abs=0.006 * ref)
    with pytest.raises(ValueError):
        eds.tau_of_a(0.0)
    with pytest.raises(ValueError):
        eds.a_of_tau(1.0)


# --------------------------------------------------------------------------- published pancake numbers
def test_published_initial_numbers() -> None:
    pk = PlaneWavePancake(A_C, (1,), (0.0,), 1)
    assert pk.b(A_I) == pytest.approx(0.25)
    q = lattice_1d(4096)
    p = pk.momenta(q, A_I)
    assert abs(np.abs(p).max() - 7.519e-3) <= 0.5e-6
    assert abs(np.abs(pk.peculiar_velocities(q, A_I)).max() - 0.2105) <= 0.5e-4
    rho = pk.density(q, A_I)
    assert rho.min() == pytest.approx(0.8, abs=1e-6)
    assert rho.max() == pytest.approx(4.0 / 3.0, abs=1e-6)
    # infall toward the centre: p < 0 for q > 0
    assert np.all(p[q > 0] < 0) and np.all(p[q < 0] > 0)
    # 2D: about 22.6 lattice spacings per half wavelength (PHYSICS.md §5.5)
    pk2 = PlaneWavePancake(A_C, (1, 1), (0.3, 0.3), 2)
    assert (pk2.wavelength / 2) / (1 / 64) == pytest.approx(22.63, abs=0.01)


# --------------------------------------------------------------------------- mass conservation
def test_mass_conservation_1d() -> None:
    pk = PlaneWavePancake(A_C, (1,), (0.0,), 1)
    n = 20_000
    q = lattice_1d(n)
    for a in (A_I, 0.1, 0.9 * A_C):
        x = pk.positions(q, a)
        # rho~ = dq/dx (mass per unit q is the mean density 1), centred differences
        rho_fd = (q[2:] - q[:-2]) / (x[2:] - x[:-2])
        rho = pk.density(q[1:-1], a)
        np.testing.assert_allclose(rho_fd, rho, rtol=2e-6 * rho.max() ** 2)
        # deformation tensor = dx/dq
        F = pk.deformation(q[1:-1], a)
        assert F.shape == (n - 2, 1, 1)
        np.testing.assert_allclose(1.0 / F[:, 0, 0], rho, rtol=1e-14)
    # total mass of a periodic wavelength conserved: x spans one wavelength
    x = pk.positions(np.array([-0.5, 0.5]), 0.9 * A_C)
    assert x[1] - x[0] == pytest.approx(1.0, rel=1e-14)


def test_mass_conservation_2d() -> None:
    pk = PlaneWavePancake(A_C, (1, 1), (0.3, 0.3), 2)
    rng = np.random.default_rng(2)
    q = rng.uniform(0, 1, (200, 2))
    a, h = 0.8 * A_C, 1e-6
    F = pk.deformation(q, a)
    for j in range(2):
        dq = np.zeros(2)
        dq[j] = h
        col = (pk.positions(q + dq, a) - pk.positions(q - dq, a)) / (2 * h)
        np.testing.assert_allclose(F[:, :, j], col, atol=1e-8)
    np.testing.assert_allclose(pk.density(q, a), 1.0 / np.linalg.det(F), rtol=1e-12)


# --------------------------------------------------------------------------- dynamics
@pytest.mark.parametrize(("wavevector", "centre"), [((1,), (0.0,)), ((2,), (0.1,)),
                                                    ((1, 1), (0.3, 0.3)), ((1, 2, 0), (0.2, 0.1, 0.4))])
def test_momentum_is_a2_dxdt(wavevector, centre) -> None:
    """p = a^2 dx/dt with dt = a^{1/2} da (EdS, H0 = 1), centred differences in a."""
    pk = PlaneWavePancake(A_C, wavevector, centre, len(wavevector))
    rng = np.random.default_rng(3)
    q = rng.uniform(-0.5, 0.5, (300, len(wavevector)))
    for a in (A_I, 0.1, A_C, A_END):
        da = 1e-5 * a
        dxda = (pk.positions(q, a + da) - pk.positions(q, a - da)) / (2 * da)
        p_fd = a**2 * dxda / a**0.5
        np.testing.assert_allclose(pk.momenta(q, a), p_fd, atol=1e-10)


@pytest.mark.parametrize(("wavevector", "centre"), [((1,), (0.0,)), ((1, 1), (0.3, 0.3)),
                                                    ((2, -1), (0.35, 0.2))])
def test_equation_of_motion(wavevector, centre) -> None:
    """dp/dtau = a g with g = -(3/2)(q - x) projected on the normal; dx/dtau = p."""
    pk = PlaneWavePancake(A_C, wavevector, centre, len(wavevector))
    khat = pk.normal
    rng = np.random.default_rng(4)
    q = rng.uniform(0.0, 1.0, (300, len(wavevector)))
    for a in (A_I, 0.5 * A_C, 0.99 * A_C):
        tau = eds.tau_of_a(a)
        h = 1e-4 * abs(tau)
        am, ap = eds.a_of_tau(tau - h), eds.a_of_tau(tau + h)
        dpdtau = (pk.momenta(q, ap) - pk.momenta(q, am)) / (2 * h)
        g = -1.5 * ((q - pk.positions(q, a)) @ khat)[:, None] * khat
        np.testing.assert_allclose(dpdtau, a * g, atol=1e-9)
        np.testing.assert_allclose(pk.accelerations(q, a), g, atol=1e-15)
        dxdtau = (pk.positions(q, ap) - pk.positions(q, am)) / (2 * h)
        np.testing.assert_allclose(dxdtau, pk.momenta(q, a), atol=1e-9)


# --------------------------------------------------------------------------- 2D tilted pancake
def test_tilted_2d_reduces_to_1d_along_normal() -> None:
    qc = np.array([0.3, 0.3])
    pk2 = PlaneWavePancake(A_C, (1, 1), qc, 2)
    lam = 1.0 / np.sqrt(2.0)
    assert pk2.wavelength == pytest.approx(lam, rel=1e-15)
    pk1 = PlaneWavePancake(A_C, (1,), (0.0,), 1, box_size=lam)
    khat = np.array([1.0, 1.0]) / np.sqrt(2.0)
    tang = np.array([-1.0, 1.0]) / np.sqrt(2.0)
    rng = np.random.default_rng(5)
    q = rng.uniform(0.0, 1.0, (500, 2))
    s = (q - qc) @ khat
    for a in (A_I, 0.7 * A_C, A_END):
        x2 = pk2.positions(q, a)
        np.testing.assert_allclose((x2 - qc) @ khat, pk1.positions(s, a), atol=1e-14)
        np.testing.assert_allclose(x2 @ tang, q @ tang, atol=1e-14)
        p2 = pk2.momenta(q, a)
        np.testing.assert_allclose(p2 @ khat, pk1.momenta(s, a), atol=1e-15)
        np.testing.assert_allclose(p2 @ tang, 0.0, atol=1e-16)
        np.testing.assert_allclose(pk2.density(q, a), pk1.density(s, a), rtol=1e-13)
    # dimensionless 1D solution: same map in units of lambda (PHYSICS.md §5.5 scaling)
    unit = PlaneWavePancake(A_C, (1,), (0.0,), 1)
    np.testing.assert_allclose(pk1.positions(s, A_I) / lam, unit.positions(s / lam, A_I), atol=1e-14)
    np.testing.assert_allclose(pk1.momenta(s, A_I) / lam, unit.momenta(s / lam, A_I), atol=1e-15)


@pytest.mark.parametrize("wavevector", [(1, 1), (2, -1), (3, 1)])
def test_tilted_map_periodic_in_box(wavevector) -> None:
    pk = PlaneWavePancake(A_C, wavevector, (0.3, 0.3), 2)
    rng = np.random.default_rng(6)
    q = rng.uniform(0.0, 1.0, (300, 2))
    a = 0.9 * A_C
    for shift in ([1.0, 0.0], [0.0, 1.0], [1.0, -2.0]):
        sh = np.array(shift)
        np.testing.assert_allclose(pk.positions(q + sh, a) - pk.positions(q, a), np.broadcast_to(sh, q.shape),
                                   atol=1e-13)
        np.testing.assert_allclose(pk.momenta(q + sh, a), pk.momenta(q, a), atol=1e-15)
        np.testing.assert_allclose(pk.density(q + sh, a), pk.density(q, a), rtol=1e-12)
    # one pancake per box for (1, 1): the overdensity maximum lies on x + y = 0.6 (mod 1)
    qq = np.stack(np.meshgrid(np.linspace(0, 1, 64, endpoint=False), [0.0]), -1).reshape(-1, 2)
    if wavevector == (1, 1):
        rho = pk.density(qq, a)
        assert qq[np.argmax(rho), 0] == pytest.approx(0.6, abs=1 / 64)


def test_rejects_bad_wavevectors() -> None:
    with pytest.raises(ValueError):
        PlaneWavePancake(A_C, (0.5, 1.0), (0.0, 0.0), 2)
    with pytest.raises(ValueError):
        PlaneWavePancake(A_C, (0, 0), (0.0, 0.0), 2)
    with pytest.raises(ValueError):
        PlaneWavePancake(A_C, (1,), (0.0,), 2)
    with pytest.raises(ValueError):
        PlaneWavePancake(-1.0, (1,), (0.0,), 1)


# --------------------------------------------------------------------------- inverse map
@pytest.mark.parametrize(("wavevector", "centre"), [((1,), (0.0,)), ((1, 1), (0.3, 0.3)),
                                                    ((2, -1, 1), (0.1, 0.2, 0.3))])
def test_lagrangian_of_inverts_positions(wavevector, centre) -> None:
    pk = PlaneWavePancake(A_C, wavevector, centre, len(wavevector))
    rng = np.random.default_rng(7)
    q = rng.uniform(-1.0, 2.0, (2000, len(wavevector)))
    q[:5] = np.asarray(centre)  # exactly on the central plane
    for b in (0.0 + 1e-3, 0.25, 0.9, 0.999):
        a = b * A_C
        q_back = pk.lagrangian_of(pk.positions(q, a), a)
        np.testing.assert_allclose(q_back, q, atol=1e-12, rtol=0)
    # Closer to the caustic the inverse is ill-conditioned (dq/dx = rho~ ~ 1e6): the round-off
    # of x itself is amplified by rho~, so check the residual in x and a conditioning bound.
    for b in (0.9999, 0.999999):
        a = b * A_C
        x = pk.positions(q, a)
        q_back = pk.lagrangian_of(x, a)
        np.testing.assert_allclose(pk.positions(q_back, a), x, atol=4e-16 * 4, rtol=0)
        bound = 16 * np.finfo(float).eps * pk.density(q, a)[:, None]
        assert np.all(np.abs(q_back - q) <= bound)
    # flat 1D arrays
    if len(wavevector) == 1:
        q1 = q[:, 0]
        assert pk.lagrangian_of(pk.positions(q1, A_I), A_I).shape == q1.shape
        np.testing.assert_allclose(pk.lagrangian_of(pk.positions(q1, A_I), A_I), q1, atol=1e-12)


def test_lagrangian_of_rejects_after_caustic() -> None:
    pk = PlaneWavePancake(A_C, (1,), (0.0,), 1)
    with pytest.raises(ValueError, match="multi-valued"):
        pk.lagrangian_of(np.array([0.1]), A_C)
    with pytest.raises(ValueError, match="multi-valued"):
        pk.lagrangian_of(np.array([0.1]), A_END)
