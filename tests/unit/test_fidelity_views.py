"""The Fig. 1 view of the 1D pancake error (asph.analysis.pancake_log_view) and the glass
IC (asph.ic.cosmological.glass), against independent truths: analytic profiles and point-set
statistics."""
from pathlib import Path

import numpy as np
import pytest

from asph import SceneError
from asph.analysis import pancake_log_view
from asph.ic.cosmological import glass
from asph.scene import Scene


def test_log_view_of_exact_and_scaled_profiles():
    x = np.geomspace(1e-6, 0.5, 3000)
    f = 1e-3 * x ** -0.8
    assert pancake_log_view(x, f, x, f, 0.02) < 1e-12
    # a profile 2x off everywhere: log10 2 at every sample
    assert pancake_log_view(x, 2.0 * f, x, f, 0.02) == pytest.approx(np.log10(2.0), rel=1e-9)


def test_log_view_weights_a_flat_core_by_decades():
    # a power law rho ~ d^-1 against the same law flattened inside d0 (SPH's flat core):
    # the log-uniform mean of log10(d0/d) below d0 is L0^2 / (2 L), L0 = log10(d0/d_min),
    # L = log10(d_max/d_min), whatever the number of particles in the core
    ref_x = np.geomspace(1e-7, 0.5, 4000)
    ref = 1.0 / ref_x
    d0, d_min, d_max = 1e-3, 1e-4, 0.02
    code_x = np.geomspace(d0, 0.5, 50)             # no particle inside d0
    got = pancake_log_view(code_x, 1.0 / code_x, ref_x, ref, d_max, d_min=d_min)
    l0, lt = np.log10(d0 / d_min), np.log10(d_max / d_min)
    assert got == pytest.approx(l0**2 / (2 * lt), rel=0.02)    # measured 0.2187 vs 0.2173


@pytest.mark.parametrize("ndim,n_side", [(2, 32), (3, 8)])
def test_glass_is_uniform_isotropic_and_reproducible(ndim, n_side):
    x = glass(ndim, n_side)
    assert x.shape == (n_side**ndim, ndim) and np.all((x >= 0) & (x < 1))
    assert np.array_equal(x, glass.__wrapped__(ndim, n_side))          # seeded: the same set
    d = x[:, None, :] - x[None]
    d -= np.round(d)
    r = np.sqrt(np.sum(d * d, axis=-1))
    np.fill_diagonal(r, np.inf)
    nn = r.min(axis=1)
    # no close pairs (a Poisson set has many below 0.3 spacings), even spacing
    assert nn.min() * n_side > 0.7               # measured 0.81 (2D), 0.83 (3D)
    assert nn.std() / nn.mean() < 0.08           # measured 0.058, 0.045 (Poisson: ~0.5)
    # counts in cells of 4^D mean spacings: far below Poisson's 1/sqrt(4^D)
    nc = n_side // 4
    cells = np.bincount(np.ravel_multi_index(tuple(np.floor(x * nc).astype(int).T), (nc,) * ndim),
                        minlength=nc**ndim)
    assert cells.std() / cells.mean() < 0.4 / np.sqrt(cells.mean())   # measured 0.072, 0.028
    # no lattice rows: the nearest-neighbour directions have an isotropic second moment
    u = d[np.arange(len(x)), r.argmin(axis=1)]
    u /= np.linalg.norm(u, axis=1)[:, None]
    moment = ndim * u.T @ u / len(x)
    assert np.abs(moment - np.eye(ndim)).max() < 0.2    # measured 0.032 (2D, 1024 points), 0.11 (3D, 512)


def test_glass_refused_in_1d():
    with pytest.raises(SceneError, match="glass"):
        Scene.read(Path(__file__).resolve().parents[2] / "runs" / "pancake1d.nml", ["zeldovich.lattice='glass'"])



def _tilted_scene(n_side: int, wavevector: str) -> Scene:
    root = Path(__file__).resolve().parents[2]
    return Scene.read(root / "runs" / "pancake2d_tilted.nml",
                      [f"zeldovich.n_side={n_side}", f"pm.n_mesh={2 * n_side}", f"zeldovich.wavevector={wavevector}"])


@pytest.mark.parametrize("wavevector", ["1, 1", "1, 0", "2, 1"])
def test_rows_of_a_lattice_are_its_planes_of_equal_phase(wavevector):
    # an N x N lattice and an integer wave vector: N rows of N sites, one phase q.n mod 1 each
    from asph.analysis.errors import lattice_positions
    from asph.analysis.rows import row_index
    n_side = 16
    scene = _tilted_scene(n_side, wavevector)
    ids = np.arange(1, n_side**2 + 1)
    r = row_index(scene, ids)
    assert np.unique(r).size == n_side and np.all(np.bincount(r) == n_side)
    n = np.array([float(v) for v in wavevector.split(",")])
    turn = np.exp(2j * np.pi * (lattice_positions(scene, ids) @ n))
    for k in range(n_side):
        assert np.ptp(turn[r == k].real) < 1e-9 and np.ptp(turn[r == k].imag) < 1e-9


def test_row_scatter_separates_alternation_from_the_profile():
    from asph.analysis.rows import neighbour_scatter, row_table
    # 10 rows per side, a steep smooth entropy profile log A = 10 q (0.25 dex per row, as at
    # 32^2) plus +-0.1 dex alternation: against the profile neighbours differ by 0.2 dex and
    # each row by 0.2 from its neighbours' mean; the raw differences count the gradient too
    k = np.arange(20) % 10
    q_row = (k + 0.5) / 40.0
    side = np.where(np.arange(20) < 10, 1.0, -1.0)
    log_a = 10.0 * q_row + 0.1 * (-1.0) ** k
    rows = np.repeat(np.arange(20), 5)
    tab = row_table(rows, np.repeat(side * q_row, 5), np.repeat(10.0**log_a, 5), np.ones(100))
    res = neighbour_scatter(tab, 0.0, 1.0, ref_log_a=10.0 * tab.q)
    assert res["median"] == pytest.approx(0.2) and res["alternation"] == pytest.approx(0.2)
    assert neighbour_scatter(tab, 0.0, 1.0)["mean"] == pytest.approx((4 * 0.45 + 5 * 0.05) / 9)
