"""The Einstein-de Sitter background of the engine (asph_cosmology.f90) against the
independent reference asph.reference.eds and numerical quadrature; the code units of
PHYSICS.md §1.6 against textbook numbers; and "simulate only what the scene calls for"
for gravity and dark matter."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from asph.driver import Run
from asph.engine import Simulation
from asph.ic.particles import DMParticles
from asph.reference import eds
from asph.scene import Scene

from conftest import RUNS, engine, scene_from

API = engine().asph_gravity_api


def engine_factors(a1: float, a2: float) -> dict[str, float]:
    tau1, a_back, drift, kick, hubble_tau = API.api_eds_factors(a1, a2)
    return {"tau": tau1, "a_back": a_back, "drift": drift, "kick": kick, "hubble_tau": hubble_tau}


@pytest.mark.parametrize("a1,a2", [(1 / 28, 1 / 14), (0.02, 0.2), (0.1, 0.1002), (0.5, 1.0), (1e-3, 0.9)])
def test_drift_and_kick_factors_match_the_reference(a1: float, a2: float) -> None:
    f = engine_factors(a1, a2)
    assert f["tau"] == pytest.approx(eds.tau_of_a(a1), rel=1e-15)
    assert f["a_back"] == pytest.approx(a1, rel=4e-16)
    assert f["drift"] == pytest.approx(eds.drift_factor(a1, a2), rel=1e-13)
    assert f["kick"] == pytest.approx(eds.gravity_kick_factor(a1, a2), rel=1e-13)
    # d ln a / d tau = a^2 H(a): H in cosmic time from the reference
    assert f["hubble_tau"] == pytest.approx(a1**2 * eds.hubble(a1), rel=1e-15)
    # and the integrals themselves, int dt/a^2 and int dt/a with dt = da / (a H(a))
    drift = quad(lambda a: 1.0 / (a**3 * eds.hubble(a)), a1, a2, epsabs=0, epsrel=1e-13)[0]
    kick = quad(lambda a: 1.0 / (a**2 * eds.hubble(a)), a1, a2, epsabs=0, epsrel=1e-13)[0]
    assert f["drift"] == pytest.approx(drift, rel=1e-10)
    assert f["kick"] == pytest.approx(kick, rel=1e-10)


def test_code_units_are_the_physical_ones() -> None:
    """L = 10 Mpc, h = 0.5: V = L H0 = 500 km/s; M = rho_crit,0 L^3 with
    rho_crit,0 = 2.775e11 h^2 M_sun/Mpc^3; T unit = (m_p/k_B) V^2 = 3.03e7 K (PHYSICS.md §1.6:
    1.2115e10 K for L H0 = 1e4 km/s)."""
    sim = Simulation(scene_from("&scene ndim=1, ic='zeldovich' / &physics hydro='none', gravity='pm', "
                                "expansion='eds', dark_matter=.true. / &time a_start=0.1, t_end=0.2 / "
                                "&cosmology box_mpc=10.0, hubble_h=0.5 /"))
    length, mass, velocity, time, temp = API.api_code_units()
    sim.close()
    assert length == pytest.approx(10 * 3.0857e24, rel=1e-4)
    assert velocity == pytest.approx(500e5, rel=1e-15)
    assert time == pytest.approx(1.0 / (50e5 / 3.0857e24), rel=1e-4)            # 1/H0
    assert mass / 1.98847e33 == pytest.approx(2.77536627e11 * 0.25 * 1000.0, rel=1e-4)
    assert temp * (1e4 / 500.0) ** 2 == pytest.approx(1.2115e10, rel=1e-4)
    assert temp == pytest.approx(3.03e7, rel=1e-3)


def free_streaming_scene() -> Scene:
    return scene_from("&scene ndim=2, ic='linear_mode' / &box size=1.0, 1.0 / &physics hydro='none', "
                      "gravity='none', expansion='eds', dark_matter=.true. / &time a_start=0.05, t_end=0.2 / "
                      "&cosmology dlna_max=0.05 / &linear_mode n_side=4 /")


def test_the_integrator_drifts_with_the_exact_factor() -> None:
    """Without gravity p is constant and x(a) = x0 + p (tau(a) - tau(a0)) exactly, whatever
    the steps (the drift factor of each step is its Delta tau)."""
    scene = free_streaming_scene()
    sim = Simulation(scene)
    rng = np.random.default_rng(3)
    n = 16
    x0, p = rng.random((n, 2)), rng.normal(0.0, 0.01, (n, 2))
    sim.load_dm(DMParticles(x=x0, v=p, m=np.full(n, 1.0 / n), ids=np.arange(1, n + 1)))
    sim.evolve_to(0.2)
    assert sim.time == 0.2 and sim.steps > 20                  # dlna_max = 0.05 over ln 4
    dm = sim.dm()
    expect = np.mod(x0 + p * eds.drift_factor(0.05, 0.2), 1.0)
    np.testing.assert_allclose(dm.x, expect, rtol=0, atol=2e-15)
    np.testing.assert_array_equal(dm.v, p)
    clock = sim.cosmic_clock()
    assert clock["tau"] == pytest.approx(eds.tau_of_a(0.2), rel=1e-15)
    assert clock["hubble_tau"] == pytest.approx(0.2**0.5, rel=1e-15)
    sim.close()


def test_expansion_timestep_limits_dlna() -> None:
    sim = Simulation(free_streaming_scene())
    sim.load_dm(DMParticles(x=np.full((4, 2), 0.5), v=np.zeros((4, 2)), m=np.full(4, 0.25), ids=np.arange(1, 5)))
    sim.evolve_to(0.2)
    assert sim.steps == pytest.approx(np.log(4.0) / 0.05, abs=2)
    sim.close()


def test_only_what_the_scene_calls_for() -> None:
    # no gravity: no mesh and no FFTW plan; no dark matter arrays
    run = Run(Scene.read(RUNS / "sod1d.nml", ["time.outputs=0.001", "time.t_end=0.001"]))
    run.evolve(None, progress=False, figure=False)
    have = run.sim.allocations()
    assert have["pm"] == 0 and have["dm"] == 0 and have["gas"] == 1 and have["pair_builds"] >= 1
    run.close()
    # dark matter only: the mesh, no gas arrays, no neighbour search
    run = Run(Scene.read(RUNS / "linear_growth2d.nml", ["time.outputs=0.021", "time.t_end=0.021"]))
    run.evolve(None, progress=False, figure=False)
    have = run.sim.allocations()
    assert have == {"gas": 0, "dm": 1, "pm": 1, "pair_builds": 0}
    assert run.sim.pairs()["builds"] == 0 and run.sim.steps >= 2
    assert run.sim.timers()["gravity"] > 0 and run.sim.timers()["neighbours"] == 0
    run.close()
    assert Simulation(scene_from("&scene name='x' /")).allocations()["pm"] == 0


def test_particles_must_match_the_scene() -> None:
    from asph import FortranError
    sim = Simulation(free_streaming_scene())
    with pytest.raises(FortranError, match="no gas particles allowed"):
        from asph.ic.particles import GasParticles
        one = np.ones(1)
        sim.load_gas(GasParticles(x=np.full((1, 2), 0.5), v=np.zeros((1, 2)), m=one, u=one, h=one,
                                  ids=np.ones(1, dtype=np.int64)))
    with pytest.raises(FortranError, match="no dark-matter particles were loaded|disagree"):
        sim.start()
    sim.close()
    sim = Simulation(free_streaming_scene())
    sim.load_dm(DMParticles(x=np.full((2, 2), 0.5), v=np.zeros((2, 2)), m=np.full(2, 0.3), ids=np.arange(1, 3)))
    with pytest.raises(FortranError, match="mean total comoving density"):
        sim.start()
    sim.close()
