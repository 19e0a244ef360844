"""PM gravity, dark matter and the comoving EdS integrator against independent truth:
the exact Zel'dovich map before shell crossing (asph.reference.zeldovich, PHYSICS.md §5.2,
§5.5), linear growth D(a) = a (§8.2), and momentum conservation of the PM forces (§9.2).

Error measures (all maxima over the particles): positions |x - x_exact| in units of the
displacement amplitude b/|k|; momenta |p - p_exact| / max |p_exact|; densities
|rho/rho_exact - 1|, rho~/rho~bar = 1/det(dx/dq) with the Jacobian taken spectrally on the
Lagrangian lattice (exact for the one-mode displacement of the map itself).
"""
from __future__ import annotations

import numpy as np
import pytest

from asph.driver import Run
from asph.engine import Simulation
from asph.ic.particles import DMParticles
from asph.reference.zeldovich import PlaneWavePancake
from asph.scene import Scene

from conftest import RUNS, scene_from


def lattice(ndim: int, n: int) -> np.ndarray:
    axis = (np.arange(n) + 0.5) / n
    return np.stack([g.ravel() for g in np.meshgrid(*([axis] * ndim), indexing="ij")], axis=1)


def run_to(name: str, a: float, *overrides: str):
    scene = Scene.read(RUNS / f"{name}.nml", [f"time.outputs={a!r}", f"time.t_end={a!r}", *overrides])
    run = Run(scene)
    run.evolve(None, progress=False, figure=False)
    assert run.sim.time == a
    dm, gas = run.sim.dm(), run.sim.gas()
    run.close()
    return scene, dm, gas


def zeldovich_errors(scene: Scene, x: np.ndarray, p: np.ndarray, ids: np.ndarray, a: float) -> dict[str, float]:
    z = scene["zeldovich"]
    ndim, n = scene.ndim, z["n_side"]
    ref = PlaneWavePancake(a_c=z["a_c"], wavevector=[int(c) for c in z["wavevector"][:ndim]],
                           centre=z["centre"][:ndim])
    order = np.argsort((ids - 1) % n**ndim)       # back to the lattice order of the IC
    q = lattice(ndim, n)
    x, p = x[order], p[order]
    dx = np.mod(x - ref.positions(q, a) + 0.5, 1.0) - 0.5
    pe = ref.momenta(q, a)
    disp = np.mod(x - q + 0.5, 1.0) - 0.5
    kk = 2 * np.pi * np.fft.fftfreq(n, 1.0 / n)
    jac = np.zeros((q.shape[0], ndim, ndim))
    for i in range(ndim):
        f = np.fft.fftn(disp[:, i].reshape((n,) * ndim))
        for j in range(ndim):
            jac[:, i, j] = np.real(np.fft.ifftn(1j * kk.reshape([-1 if m == j else 1 for m in range(ndim)]) * f)).ravel()
        jac[:, i, i] += 1.0
    rho = 1.0 / np.linalg.det(jac)
    return {"x": float(np.abs(dx).max() / (ref.b(a) / ref.kmag)),
            "p": float(np.abs(p - pe).max() / np.abs(pe).max()),
            "rho": float(np.abs(rho / ref.density(q, a) - 1).max()),
            "rho_max": float(ref.density(q, a).max())}


A_HALF = 0.5 / 7.0   # a/a_c = 0.5


@pytest.mark.parametrize("name", ["zeldovich_dm1d", "zeldovich_dm2d_tilted"])
def test_zeldovich_pancake_before_shell_crossing(name: str) -> None:
    # measured: 1D 1.4e-5 / 4.9e-6 / 1.4e-5, 2D (128^2 particles, 1024^2 mesh)
    # 5.7e-5 / 2.3e-4 / 2.6e-4 for x / p / rho
    scene, dm, gas = run_to(name, A_HALF)
    assert gas.m.size == 0
    err = zeldovich_errors(scene, dm.x, dm.v, dm.ids, A_HALF)
    assert err["rho_max"] == pytest.approx(2.0, rel=1e-3)    # the wave has really collapsed halfway
    assert err["x"] < 1e-3 and err["p"] < 1e-3 and err["rho"] < 1e-3, err


def test_gas_and_dark_matter_fall_together() -> None:
    """Cold gas (u~ = 1e-8) with dark matter, half the mass each: before the caustic both
    follow the Zel'dovich map; the gas feels the PM gravity through F_kick,g and its
    hydro kick is the drift factor (gamma = 5/3).  No viscosity here (its Hubble term is the
    hydro's), so the gas is only gravity and negligible pressure (measured 1.4e-5)."""
    scene, dm, gas = run_to("zeldovich_dm1d", A_HALF, "physics.hydro='sph'", "physics.viscosity='none'",
                            "cosmology.omega_b=0.5", "cosmology.omega_dm=0.5", "zeldovich.n_side=128",
                            "pm.n_mesh=2048")
    for part in (gas, dm):
        err = zeldovich_errors(scene, part.x, part.v, part.ids, A_HALF)
        assert err["x"] < 1e-3 and err["p"] < 1e-3 and err["rho"] < 1e-3, err
    assert gas.m.sum() == pytest.approx(0.5) and dm.m.sum() == pytest.approx(0.5)


def mode_amplitude(x: np.ndarray, ids: np.ndarray, ndim: int, n: int, k: np.ndarray, phase: float,
                   vel: np.ndarray | None = None) -> float:
    q = lattice(ndim, n)[(ids - 1) % n**ndim]
    s = np.sin(q @ k + phase)
    khat = k / np.linalg.norm(k)
    field = vel if vel is not None else np.mod(x - q + 0.5, 1.0) - 0.5
    return -2.0 * float(np.mean((field @ khat) * s))


@pytest.mark.parametrize("ndim,overrides", [
    (2, ()),
    (3, ("scene.ndim=3", "box.size=1.0, 1.0, 1.0", "linear_mode.n_side=32", "pm.n_mesh=64",
         "linear_mode.wavevector=1, 1, 1")),
])
def test_linear_growth_is_d_of_a_equals_a(ndim: int, overrides: tuple[str, ...]) -> None:
    """A small single mode in a dark-matter-only box grows as D(a) = a and p as a^(3/2)
    from a = 0.02 to 0.2 (measured: 2D +0.36 %, 3D +0.12 % at a = 0.2)."""
    scene = Scene.read(RUNS / "linear_growth2d.nml", list(overrides))
    g = scene["linear_mode"]
    k = 2 * np.pi * np.asarray(g["wavevector"][:ndim])
    run = Run(scene)
    dm0 = run.sim.dm()
    amp0 = mode_amplitude(dm0.x, dm0.ids, ndim, g["n_side"], k, g["phase"])
    a0 = run.sim.time
    assert amp0 == pytest.approx(g["amplitude"] / np.linalg.norm(k), rel=1e-6)
    worst = 0.0
    for a in scene.output_times()[1:]:
        run.sim.evolve_to(a)
        dm = run.sim.dm()
        growth = mode_amplitude(dm.x, dm.ids, ndim, g["n_side"], k, g["phase"]) / amp0
        worst = max(worst, abs(growth / (a / a0) - 1.0))
    p_growth = (mode_amplitude(dm.x, dm.ids, ndim, g["n_side"], k, g["phase"], vel=dm.v)
                / mode_amplitude(dm0.x, dm0.ids, ndim, g["n_side"], k, g["phase"], vel=dm0.v))
    run.close()
    assert a == pytest.approx(0.2) and worst < 0.01
    assert abs(p_growth / (a / a0) ** 1.5 - 1.0) < 0.01


@pytest.mark.parametrize("ndim,n_mesh", [(1, 64), (2, 32), (3, 16)])
def test_pm_forces_conserve_momentum(ndim: int, n_mesh: int) -> None:
    """Random dark matter with random velocities: the PM forces sum to zero to round-off,
    and the total momentum stays what it was over many steps (PHYSICS.md §9.2)."""
    scene = scene_from(f"&scene ndim={ndim}, ic='linear_mode' / &box size={', '.join(['1.0'] * ndim)} / "
                       f"&physics hydro='none', gravity='pm', expansion='eds', dark_matter=.true. / "
                       f"&pm n_mesh={n_mesh} / &time a_start=0.1, t_end=0.3 / &linear_mode n_side=2 /")
    rng = np.random.default_rng(11)
    n = 400
    m = rng.uniform(0.5, 1.5, n)
    m /= m.sum()
    sim = Simulation(scene)
    sim.load_dm(DMParticles(x=rng.random((n, ndim)), v=rng.normal(0.0, 0.02, (n, ndim)), m=m,
                            ids=np.arange(1, n + 1)))
    sim.start()
    dm = sim.dm()
    force = (m[:, None] * dm.acc).sum(axis=0)
    assert np.abs(force).max() <= 1e-13 * (m[:, None] * np.abs(dm.acc)).sum()
    p0 = (m[:, None] * dm.v).sum(axis=0)
    sim.evolve_to(0.3)
    dm = sim.dm()
    assert sim.steps > 20
    p1 = (m[:, None] * dm.v).sum(axis=0)
    scale = (m[:, None] * np.abs(dm.v)).sum()
    assert np.abs(p1 - p0).max() <= 1e-13 * scale
    sim.close()
