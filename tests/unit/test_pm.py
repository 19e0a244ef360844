"""Unit tests of the PM Poisson solver (src/fortran/gravity/asph_pm.f90, PHYSICS.md §9), one rank.

Code units of PHYSICS.md §1.6: 4 pi G = 3/2, box side L.  The solver returns the
mean-subtracted comoving acceleration g~ = -grad Phi~, lap Phi~ = 4 pi G (rho~ - rho~bar).

Run: cd /work/main && PYTHONPATH=builddir:src/python python -m pytest tests/unit/test_pm.py -q
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI  # initialises MPI before the engine is used

FOUR_PI_G = 1.5
ASSIGNMENTS = {"cic": 0, "tsc": 1}     # pm_api_create's assignment argument
G_NEWTON = FOUR_PI_G / (4.0 * np.pi)


# --------------------------------------------------------------------------- engine access
def load_engine():
    """$ASPH_ENGINE_DIR/_engine*.so if set (e.g. a -Dchecks=true build), else asph._engine if
    installed, else builddir/_engine*.so."""
    if os.environ.get("ASPH_ENGINE_DIR"):
        sys.path.insert(0, os.environ["ASPH_ENGINE_DIR"])
        import _engine  # type: ignore[import-not-found]
        return _engine
    try:
        from asph import _engine  # type: ignore[attr-defined]
    except ImportError:
        builddir = Path(__file__).resolve().parents[2] / "builddir"
        if str(builddir) not in sys.path:
            sys.path.insert(0, str(builddir))
        import _engine  # type: ignore[import-not-found]
    return _engine


class PMError(RuntimeError):
    def __init__(self, ierr: int, message: str):
        super().__init__(f"PM error {ierr}: {message}")
        self.ierr = ierr
        self.message = message


class PM:
    """The module-level PM solver of asph_pm_api (one per process)."""

    def __init__(self, comm, ndim: int, n_mesh: int, box: float = 1.0, order: int = 4, influence: int = 0,
                 sigma: float = 0.5, assignment: str = "cic"):
        self.api = load_engine().asph_pm_api
        self.ndim, self.n, self.box = ndim, n_mesh, box
        self._check(self.api.pm_api_create(comm.py2f(), ndim, n_mesh, box, order, influence, sigma,
                                           ASSIGNMENTS[assignment]))

    def _check(self, ierr: int) -> None:
        if ierr != 0:
            msg = self.api.pm_api_error_message().decode().strip()
            raise PMError(int(ierr), msg)

    def _prepare(self, x, m):
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 1:
            x = x[:, None]
        x = np.asfortranarray(x.T)          # (ndim, n), as the Fortran side wants it
        m = np.ascontiguousarray(m, dtype=np.float64)
        pad = m.size == 0                   # f2py refuses zero-size arrays: one massless particle
        if pad:
            x = np.zeros((self.ndim, 1), order="F")
            m = np.zeros(1)
        return x, m, pad

    def acc(self, x, m, potential: bool = False):
        """x (n, ndim) positions, m (n,) masses -> acc (n, ndim) [, pot (n,)]."""
        xf, mf, pad = self._prepare(x, m)
        if potential:
            a, p, ierr = self.api.pm_api_accelerations_potential(xf, mf)
        else:
            a, ierr = self.api.pm_api_accelerations(xf, mf)
            p = None
        self._check(ierr)
        a = np.array(a.T)
        if pad:
            a = a[:0]
            p = None if p is None else p[:0]
        return (a, np.array(p)) if potential else a

    def mesh_shape(self):
        return tuple(self.n if d < self.ndim else 1 for d in range(3))

    def density(self, x, m):
        xf, mf, _ = self._prepare(x, m)
        rho, ierr = self.api.pm_api_density_mesh(xf, mf, *self.mesh_shape())
        self._check(ierr)
        return rho

    def potential_mesh(self):
        phi, ierr = self.api.pm_api_potential_mesh(*self.mesh_shape())
        self._check(ierr)
        return phi

    def timers(self):
        seconds, ncalls = self.api.pm_api_timers()
        names = self.api.pm_api_phase_names().decode().split()
        return dict(zip(names, seconds)), int(ncalls)

    def close(self) -> None:
        self.api.pm_api_destroy()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --------------------------------------------------------------------------- exact references
def min_image(d, box):
    return d - box * np.round(d / box)


def exact_force_1d(x, xs, ms, box=1.0):
    """PHYSICS.md §6.2: periodic, mean-subtracted sheet force."""
    d = min_image(np.asarray(x) - xs, box)
    return -FOUR_PI_G * ms * (0.5 * np.sign(d) - d / box)


def exact_force_2d(dx, dy, ms, box=1.0, rows=8):
    """Periodic, mean-subtracted force of a rod of mass ms at separation (dx, dy).

    Each row of images along x is summed in closed form (potential G m ln(cosh Y - cos X));
    the rows along y are summed symmetrically (their far-field constants cancel pairwise and
    the remainder decays like exp(-2 pi |j|)); the uniform negative background adds
    4 pi G ms y / L^2 along y.  Independent of the PM's Fourier machinery.
    """
    dx = min_image(np.asarray(dx, float), box)
    dy = min_image(np.asarray(dy, float), box)
    X = 2.0 * np.pi * dx / box
    gx = np.zeros_like(dx)
    gy = np.zeros_like(dy)
    pref = -G_NEWTON * ms * 2.0 * np.pi / box
    for j in range(-rows, rows + 1):
        Y = 2.0 * np.pi * (dy - j * box) / box
        den = np.cosh(Y) - np.cos(X)
        gx += pref * np.sin(X) / den
        gy += pref * np.sinh(Y) / den
    gy += FOUR_PI_G * ms * dy / box**2
    return np.stack([gx, gy], axis=-1)


def exact_force_3d(d, ms, box=1.0, alpha=2.0, nreal=3, nk=6):
    """Ewald sum: periodic, mean-subtracted force of a point mass ms at separations d (n, 3)."""
    d = min_image(np.asarray(d, float), box)
    alpha = alpha / box
    g = np.zeros_like(d)
    rng = np.arange(-nreal, nreal + 1)
    for i in rng:
        for j in rng:
            for k in rng:
                rn = d - box * np.array([i, j, k])
                r = np.sqrt((rn**2).sum(-1))
                fac = _erfc(alpha * r) + 2.0 * alpha * r / np.sqrt(np.pi) * np.exp(-(alpha * r) ** 2)
                g -= G_NEWTON * ms * rn * (fac / r**3)[:, None]
    h = np.arange(-nk, nk + 1)
    hx, hy, hz = np.meshgrid(h, h, h, indexing="ij")
    kv = 2.0 * np.pi / box * np.stack([hx.ravel(), hy.ravel(), hz.ravel()], axis=-1)
    kv = kv[(kv**2).sum(-1) > 0]
    k2 = (kv**2).sum(-1)
    weight = np.exp(-k2 / (4.0 * alpha**2)) / k2
    phase = np.sin(d @ kv.T)                              # (n, nk)
    g -= G_NEWTON * ms * 4.0 * np.pi / box**3 * (phase * weight) @ kv
    return g


def _erfc(x):
    try:
        from scipy.special import erfc
    except ImportError:               # scipy is optional: the (slower) scalar erfc
        from math import erfc as scalar_erfc
        erfc = np.vectorize(scalar_erfc)
    return erfc(x)


# --------------------------------------------------------------------------- helpers
SELF = MPI.COMM_SELF


def lattice(ndim, n, box, offset):
    """One particle per cell at (i + offset_d) Delta, x fastest; returns (N^ndim, ndim)."""
    delta = box / n
    idx = np.indices((n,) * ndim).reshape(ndim, -1).T      # (N^ndim, ndim), last index fastest
    return (idx + np.asarray(offset)[None, :ndim]) * delta


def fd_derivative(kd, delta, order):
    """Fourier symbol D of the central difference: FD[e^{ikx}] = i D e^{ikx}."""
    if order == 2:
        return np.sin(kd * delta) / delta
    return (8.0 * np.sin(kd * delta) - np.sin(2.0 * kd * delta)) / (6.0 * delta)


def tsc_shape(u):
    """The TSC cloud's weight at a mesh point u cells from the particle."""
    u = np.abs(u)
    return np.where(u <= 0.5, 0.75 - u**2, np.where(u < 1.5, 0.5 * (1.5 - u) ** 2, 0.0))


def lattice_window2(assignment, kvec, delta, f):
    """|W|^2 of a lattice offset by f cells: assignment multiplies a mode by
    W_d = sum_i S(i - f_d) e^{-i k_d (i - f_d) Delta} (S the cloud shape, i the mesh points),
    interpolation by conj(W_d)."""
    if assignment == "cic":
        return np.prod((1 - f) ** 2 + f**2 + 2 * f * (1 - f) * np.cos(kvec * delta))
    u = np.arange(-2, 4)[None, :] - f[:, None]                      # (ndim, points)
    w = (tsc_shape(u) * np.exp(-1j * kvec[:, None] * u * delta)).sum(1)
    return float(np.prod(np.abs(w) ** 2))


def mode_prediction(ndim, n, box, nvec, offset, order, rho_hat, assignment="cic"):
    """Acceleration amplitude vector and potential amplitude of the CIC/TSC + discrete-G mode."""
    delta = box / n
    kvec = 2.0 * np.pi * np.asarray(nvec[:ndim], float) / box
    K2 = 4.0 / delta**2 * np.sum(np.sin(np.pi * np.asarray(nvec[:ndim]) / n) ** 2)
    f = np.asarray(offset[:ndim], float)
    window = lattice_window2(assignment, kvec, delta, f)
    pot_amp = -FOUR_PI_G * rho_hat * window / K2
    acc_amp = pot_amp * fd_derivative(kvec, delta, order)  # acc_d = acc_amp_d * sin(k.x)
    return kvec, acc_amp, pot_amp


# --------------------------------------------------------------------------- tests: references
def test_reference_2d_symmetry_and_sheet_average():
    rng = np.random.default_rng(3)
    dx, dy = rng.uniform(-0.5, 0.5, (2, 200))
    g = exact_force_2d(dx, dy, 1.0)
    gs = exact_force_2d(dy, dx, 1.0)
    # x <-> y swap of a square box: an independent check of the row summation + background
    assert np.allclose(g[:, 0], gs[:, 1], rtol=1e-11, atol=1e-12)
    assert np.allclose(g[:, 1], gs[:, 0], rtol=1e-11, atol=1e-12)
    # the x-average of g_y is the 1D sheet force of mass ms/L (PHYSICS §6.2)
    xs = (np.arange(4000) + 0.5) / 4000 - 0.5
    for y in [0.03, 0.2, -0.41]:
        gy = exact_force_2d(xs, np.full_like(xs, y), 1.0)[:, 1].mean()
        assert gy == pytest.approx(exact_force_1d(y, 0.0, 1.0), rel=1e-9)


def test_reference_3d_ewald_alpha_independent():
    rng = np.random.default_rng(4)
    d = rng.uniform(-0.5, 0.5, (50, 3))
    g1 = exact_force_3d(d, 1.0, alpha=2.0)
    g2 = exact_force_3d(d, 1.0, alpha=2.6, nreal=3, nk=7)
    assert np.abs(g1 - g2).max() < 1e-9 * np.abs(g1).max()
    # close pairs: Newton
    dd = np.array([[1e-3, 0, 0], [0, -2e-3, 0]])
    g = exact_force_3d(dd, 1.0)
    assert np.allclose(g, -G_NEWTON * dd / (np.linalg.norm(dd, axis=1) ** 3)[:, None], rtol=1e-5)


# --------------------------------------------------------------------------- tests: solver
@pytest.mark.parametrize("ndim,n", [(1, 32), (2, 16), (3, 8), (2, 15), (3, 7)])
def test_cic_conserves_mass(ndim, n):
    rng = np.random.default_rng(10 + ndim)
    box = 2.5
    x = rng.uniform(0, box, (400, ndim))
    x[0] = 0.0                                # on a mesh point
    x[1] = np.nextafter(box, 0.0)             # just below L
    x[2] = -0.3 * box                         # outside the box: wrapped periodically
    x[3] = 1.7 * box
    m = rng.uniform(0.5, 2.0, 400)
    with PM(SELF, ndim, n, box) as pm:
        rho = pm.density(x, m)
        cell = (box / n) ** ndim
        assert rho.shape == pm.mesh_shape()
        assert rho.sum() * cell == pytest.approx(m.sum(), rel=1e-13)
        assert rho.min() >= 0.0
        # a particle on a mesh point puts all its mass in that cell
        one = pm.density(np.full((1, ndim), 3 * box / n), [1.0])
        idx = (3,) * ndim + (0,) * (3 - ndim)
        assert one[idx] == pytest.approx(1.0 / cell, rel=1e-14)
        assert np.count_nonzero(one > 1e-12 * one.max()) == 1


@pytest.mark.parametrize("ndim,n", [(1, 32), (2, 16), (3, 8), (2, 15), (3, 7), (1, 4), (2, 4)])
def test_tsc_conserves_mass_and_spreads_over_three_points(ndim, n):
    rng = np.random.default_rng(30 + ndim)
    box = 2.5
    x = rng.uniform(0, box, (400, ndim))
    x[0] = 0.0
    x[1] = np.nextafter(box, 0.0)             # nearest mesh point: 0 (periodic)
    x[2] = -0.3 * box
    x[3] = 1.7 * box
    x[4] = (n - 0.5) * box / n                # exactly between two mesh points, at the wrap
    m = rng.uniform(0.5, 2.0, 400)
    cell = (box / n) ** ndim
    with PM(SELF, ndim, n, box, assignment="tsc") as pm:
        rho = pm.density(x, m)
        assert rho.sum() * cell == pytest.approx(m.sum(), rel=1e-13)
        assert rho.min() >= 0.0
        # on a mesh point: 3/4 there and 1/8 on either side, per dimension
        one = pm.density(np.full((1, ndim), box / n), [1.0]) * cell
        w1 = np.array([0.125, 0.75, 0.125])
        expect = w1
        for _ in range(ndim - 1):
            expect = np.multiply.outer(expect, w1)
        sel = tuple(slice(0, 3) for _ in range(ndim)) + (0,) * (3 - ndim)
        assert np.abs(one[sel] - expect).max() < 1e-14
        assert np.count_nonzero(one > 1e-14) == 3**ndim
        # just below L: the cloud centres on mesh point 0 and wraps
        low = pm.density(np.full((1, ndim), np.nextafter(box, 0.0)), [1.0]) * cell
        idx = (0,) * 3
        assert low[idx] == pytest.approx(0.75**ndim, rel=1e-12)


MODES = [
    # ndim, N, n-vector, lattice offset (cells), gradient order
    (1, 32, (3,), (0.0,), 4),
    (1, 32, (5,), (0.37,), 4),
    (1, 15, (2,), (0.5,), 2),
    (2, 32, (2, -3), (0.0, 0.0), 4),
    (2, 32, (2, -3), (0.25, 0.61), 4),
    (2, 15, (1, 4), (0.5, 0.1), 4),
    (2, 16, (5, 1), (0.3, 0.8), 2),
    (3, 16, (1, -2, 3), (0.0, 0.0, 0.0), 4),
    (3, 16, (1, -2, 3), (0.13, 0.5, 0.77), 4),
    (3, 9, (2, 0, -1), (0.4, 0.2, 0.9), 2),
]


@pytest.mark.parametrize("assignment", ["cic", "tsc"])
@pytest.mark.parametrize("ndim,n,nvec,offset,order", MODES)
def test_single_mode_exact(ndim, n, nvec, offset, order, assignment):
    """A cosine mass mode on a (shifted) lattice, one particle per cell.

    CIC assignment of the lattice gives the mesh mode times W_d = (1-f) e^{ik f D} +
    f e^{-ik(1-f)D} per dimension, interpolation multiplies by conj(W_d): the result is
    the discrete-Green, finite-difference solution times |W|^2 =
    prod_d [(1-f)^2 + f^2 + 2 f (1-f) cos(k_d Delta)], exactly.  TSC: the same with
    W_d = sum_i S(i - f) e^{-i k (i - f) Delta} over its three mesh points (lattice_window2).
    """
    box = 1.0
    delta = box / n
    x = lattice(ndim, n, box, offset)
    m0, amp = 0.7, 0.3
    kvec, acc_amp, pot_amp = mode_prediction(ndim, n, box, nvec, offset, order, m0 * amp / delta**ndim,
                                             assignment)
    phase = x @ kvec
    m = m0 * (1.0 + amp * np.cos(phase))
    with PM(SELF, ndim, n, box, order, assignment=assignment) as pm:
        acc, pot = pm.acc(x, m, potential=True)
        phi = pm.potential_mesh()
    expected = np.sin(phase)[:, None] * acc_amp[None, :]
    scale = np.abs(acc_amp).max()
    assert np.abs(acc - expected).max() <= 1e-11 * scale
    # the potential at the particles (CIC interpolation of the same mesh)
    assert np.abs(pot - pot_amp * np.cos(phase)).max() <= 1e-11 * abs(pot_amp)
    if not any(offset) and assignment == "cic":
        # the mesh potential itself, at the mesh points: -4 pi G rho_k / K^2
        grid = [np.arange(n) * delta if d < ndim else np.zeros(1) for d in range(3)]
        X = np.meshgrid(*grid, indexing="ij")
        kx = sum(kvec[d] * X[d] for d in range(ndim))
        assert np.abs(phi - pot_amp * np.cos(kx)).max() <= 1e-11 * abs(pot_amp)


def test_long_mode_close_to_continuum():
    """The discrete operators approach -4 pi G rho_k / k^2 and -i k for long waves."""
    n, box = 64, 1.0
    for order, tol in [(4, 3e-3), (2, 3e-3)]:
        x = lattice(2, n, box, (0.0, 0.0))
        kvec = np.array([2.0 * np.pi, 0.0])
        m = 1.0 + 0.1 * np.cos(x @ kvec)
        with PM(SELF, 2, n, box, order) as pm:
            acc = pm.acc(x, m / n**2)
        rho_hat = 0.1
        continuum = -FOUR_PI_G * rho_hat / (2 * np.pi) * np.sin(x @ kvec)   # -(3/2) rho/k sin
        ratio = (acc[:, 0] @ continuum) / (continuum @ continuum)
        assert abs(ratio - 1.0) < tol, (order, ratio)
        assert np.abs(acc[:, 1]).max() < 1e-12


def test_1d_sheet_force_exact_beyond_four_cells():
    """In 1D the discrete Green's function is exactly the periodic sheet potential at the mesh
    points (piecewise quadratic), central differences of it are exact away from the kinks,
    and CIC interpolation of the piecewise-linear exact force is exact: beyond ~4 cells the PM
    sheet force equals PHYSICS §6.2 to round-off."""
    n, box = 64, 1.0
    delta = box / n
    rng = np.random.default_rng(5)
    for order in (4, 2):
        for _ in range(4):
            xs = rng.uniform(0, box)
            xt = rng.uniform(0, box, 500)
            x = np.concatenate([[xs], xt])
            m = np.concatenate([[1.0], np.zeros(500)])
            with PM(SELF, 1, n, box, order) as pm:
                acc = pm.acc(x, m)[1:, 0]
            exact = exact_force_1d(xt, xs, 1.0, box)
            sep = np.abs(min_image(xt - xs, box)) / delta
            far = sep > 4.0
            assert far.sum() > 400
            assert np.abs(acc[far] - exact[far]).max() < 1e-11 * FOUR_PI_G
            near = sep < 1.0       # softened inside a cell: smaller than the exact jump
            assert np.all(np.abs(acc[near]) <= 0.5 * FOUR_PI_G + 1e-12)


SEP_BINS = [(0.5, 1.0), (1.0, 1.5), (1.5, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 6.0), (8.0, 12.0)]


def pair_force_errors(ndim, n, order, nsource=8, ntest=300, seed=7, assignment="cic"):
    """Table of (bin, <F.F_exact/|F_exact|^2>, rms |F - F_exact|/|F_exact|) for one source of
    unit mass and massless test particles at random separations (uniform in r, random
    direction), random source positions relative to the mesh."""
    box = 1.0
    delta = box / n
    rng = np.random.default_rng(seed)
    rows = {b: ([], []) for b in SEP_BINS}
    for _ in range(nsource):
        xs = rng.uniform(0, box, ndim)
        r = rng.uniform(0.5, 12.0, ntest) * delta
        u = rng.normal(size=(ntest, ndim))
        u /= np.linalg.norm(u, axis=1)[:, None]
        d = r[:, None] * u
        xt = np.mod(xs[None, :] + d, box)
        x = np.vstack([xs[None, :], xt])
        m = np.concatenate([[1.0], np.zeros(ntest)])
        with PM(SELF, ndim, n, box, order, assignment=assignment) as pm:
            acc = pm.acc(x, m)[1:]
        if ndim == 2:
            ex = exact_force_2d(d[:, 0], d[:, 1], 1.0, box)
        else:
            ex = exact_force_3d(d, 1.0, box)
        e2 = (ex**2).sum(1)
        ratio = (acc * ex).sum(1) / e2
        rel2 = ((acc - ex) ** 2).sum(1) / e2
        for b in SEP_BINS:
            sel = (r / delta >= b[0]) & (r / delta < b[1])
            rows[b][0].extend(ratio[sel])
            rows[b][1].extend(rel2[sel])
    return {b: (float(np.mean(v[0])), float(np.sqrt(np.mean(v[1]))), len(v[0])) for b, v in rows.items()}


# rms relative error per separation bin (cells).  2D: PHYSICS.md §9.3 (N = 128) with ~1.5-2x
# margin (we measure 0.051/0.021/0.012/0.0035 for the 4-point gradient, 0.059/0.031/0.016/0.0044
# for the 2-point one).  3D is about twice as noisy (1/r^2 force; measured with N = 32:
# 0.10/0.042/0.024/0.008 for 4-point, 0.12/0.060/0.034/0.010 for 2-point), see docs/pm-gravity.md.
RMS_TOL = {
    2: {(2.0, 3.0): 0.12, (3.0, 4.0): 0.055, (4.0, 6.0): 0.03, (8.0, 12.0): 0.012},
    3: {(2.0, 3.0): 0.18, (3.0, 4.0): 0.09, (4.0, 6.0): 0.05, (8.0, 12.0): 0.015},
}


@pytest.mark.parametrize("assignment", ["cic", "tsc"])
@pytest.mark.parametrize("ndim,n,order", [(2, 64, 4), (2, 64, 2), (3, 32, 4), (3, 32, 2)])
def test_pair_force_accuracy(ndim, n, order, assignment):
    # TSC (measured, 2D 4-point: 0.036/0.012/0.0085/0.0028) is within the CIC bounds
    table = pair_force_errors(ndim, n, order, nsource=6 if ndim == 2 else 4, assignment=assignment)
    for b, (ratio, rms, count) in table.items():
        print(f"{ndim}D order {order} sep {b[0]:4.1f}-{b[1]:4.1f}: <F/F_ex> {ratio:.3f} rms {rms:.4f} ({count})")
    for b, tol in RMS_TOL[ndim].items():
        ratio, rms, count = table[b]
        assert count > 30
        assert rms < tol, (b, rms)
        assert abs(ratio - 1.0) < (0.05 if b[0] < 3.0 else 0.02), (b, ratio)
    # softened inside a cell, as §9.3
    assert table[(0.5, 1.0)][0] < 0.8


@pytest.mark.parametrize("assignment", ["cic", "tsc"])
@pytest.mark.parametrize("ndim,n,order", [(1, 16, 4), (2, 16, 4), (2, 13, 2), (3, 8, 4), (3, 9, 2)])
def test_momentum_conserved_and_no_self_force(ndim, n, order, assignment):
    rng = np.random.default_rng(20 + ndim)
    x = rng.uniform(0, 1.0, (300, ndim))
    m = rng.uniform(0.1, 1.0, 300)
    with PM(SELF, ndim, n, 1.0, order, assignment=assignment) as pm:
        acc = pm.acc(x, m)
        ptot = (m[:, None] * acc).sum(0)
        scale = (m[:, None] * np.abs(acc)).sum(0)
        assert np.all(np.abs(ptot) < 1e-13 * scale)
        # a lone particle feels no force, wherever it sits relative to the mesh
        typical = np.abs(acc).max()
        for _ in range(5):
            lone = pm.acc(rng.uniform(0, 1.0, (1, ndim)), [1.0])
            assert np.abs(lone).max() < 1e-13 * typical
        # periodic: shifting everything by one box or by whole cells changes nothing
        shifted = pm.acc(x + 1.0, m)
        assert np.abs(shifted - acc).max() < 1e-10 * typical
        cells = pm.acc(np.mod(x + 3.0 / n, 1.0), m)
        assert np.abs(cells - acc).max() < 1e-10 * typical


@pytest.mark.parametrize("ndim,n", [(1, 32), (2, 16), (3, 9)])
def test_optimal_influence_conserves_momentum_and_keeps_long_range(ndim, n):
    # the experimental influence = 'optimal' (pm_create, not a scene key): a real symmetric
    # G, so momentum is conserved and there is no self-force; far from a source it is the
    # exact force (2D N = 64, 8-12 cells: measured rms 0.0023 against 0.0033 for the default)
    rng = np.random.default_rng(40 + ndim)
    x = rng.uniform(0, 1.0, (300, ndim))
    m = rng.uniform(0.1, 1.0, 300)
    with PM(SELF, ndim, n, 1.0, 4, influence=1) as pm:
        acc = pm.acc(x, m)
        assert np.all(np.abs((m[:, None] * acc).sum(0)) < 1e-13 * (m[:, None] * np.abs(acc)).sum(0))
        lone = pm.acc(rng.uniform(0, 1.0, (1, ndim)), [1.0])
        assert np.abs(lone).max() < 1e-13 * np.abs(acc).max()
    if ndim == 2:
        saved = PM.__init__
        PM.__init__ = lambda self, *a, **k: saved(self, *a, **{**k, "influence": 1})
        try:
            table = pair_force_errors(2, 64, 4, nsource=3)
        finally:
            PM.__init__ = saved
        assert table[(8.0, 12.0)][1] < 0.006 and table[(4.0, 6.0)][1] < 0.02
        assert abs(table[(8.0, 12.0)][0] - 1.0) < 0.01


def test_zero_particles_and_zero_mass():
    with PM(SELF, 2, 8) as pm:
        assert pm.acc(np.zeros((0, 2)), np.zeros(0)).shape == (0, 2)
        acc = pm.acc(np.random.default_rng(1).uniform(0, 1, (5, 2)), np.zeros(5))
        assert np.all(acc == 0.0)


def test_errors_are_reported_not_fatal():
    api = load_engine().asph_pm_api
    for args, text in [((4, 16, 1.0, 4), "ndim"), ((2, 2, 1.0, 4), "at least 4"),
                       ((2, 16, -1.0, 4), "box_size"), ((2, 16, 1.0, 3), "gradient_order")]:
        with pytest.raises(PMError, match=text):
            PM(SELF, *args)
    with PM(SELF, 2, 8) as pm:
        with pytest.raises(PMError, match="no potential"):
            pm.potential_mesh()
        x = np.asfortranarray(np.zeros((3, 4)))
        acc, ierr = api.pm_api_accelerations(x, np.ones(4))   # 3 rows for a 2D solver
        assert ierr != 0 and b"shapes" in api.pm_api_error_message()
        with pytest.raises(PMError, match="not finite"):
            pm.acc(np.array([[0.1, np.nan]]), [1.0])
        # still usable after an error
        assert pm.acc(np.array([[0.1, 0.2]]), [1.0]).shape == (1, 2)
    with pytest.raises(PMError, match="not been created"):
        acc, ierr = api.pm_api_accelerations(np.zeros((2, 1), order="F"), np.ones(1))
        if ierr:
            raise PMError(ierr, api.pm_api_error_message().decode().strip())


def test_timers_and_layout():
    api = load_engine().asph_pm_api
    with PM(SELF, 3, 16) as pm:
        x = np.random.default_rng(2).uniform(0, 1, (1000, 3))
        pm.acc(x, np.ones(1000))
        pm.acc(x, np.ones(1000))
        seconds, ncalls = pm.timers()
        assert ncalls == 2
        assert list(seconds) == ["assign", "fft", "green_grad", "interp", "comm"]
        assert all(v >= 0.0 for v in seconds.values()) and seconds["fft"] > 0.0
        ready, nloc, start, nranks = api.pm_api_layout()
        assert (ready, nloc, start, nranks) == (1, 16, 0, 1)
        api.pm_api_timers_reset()
        assert pm.timers()[1] == 0
    assert api.pm_api_layout()[0] == 0
