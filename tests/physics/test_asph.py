"""ASPH and shock tracking against exact solutions, conservation and symmetry
(PHYSICS.md §3, §4.1, §8.3-8.4)."""
from __future__ import annotations

import numpy as np
import pytest

from asph.analysis import along_normal, shocktube_l1
from asph.driver import Run
from asph.engine import Simulation
from asph.ic.particles import GasParticles
from asph.scene import Scene

from conftest import RUNS, scene_from


def run(scene: Scene):
    r = Run(scene)
    result = r.evolve(None, progress=False, figure=False)
    tensors = r.sim.tensors()
    r.close()
    return result, tensors


def test_sod1d_asph_with_shock_tracking() -> None:
    scene = Scene.read(RUNS / "sod1d_asph.nml", ["time.outputs=0.2"])
    result, tensors = run(scene)
    gas = result.final_gas
    err = shocktube_l1(scene, gas.x[:, 0], gas.rho, gas.v[:, 0], gas.pressure, 0.2)
    # measured 1.76e-3 / 4.5e-3 / 1.9e-3: as good as viscosity everywhere (1.73e-3)
    assert err.rho < 2.2e-3 and err.velocity < 5.5e-3 and err.pressure < 2.3e-3
    # the switch is on only within a few smoothing lengths of the two shocks (the
    # scene's at 1 + 1.8445 t and the periodic box's mirror at 1 - 1.8445 t + 2) and off
    # in the rarefactions and at the contacts
    x = gas.x[:, 0]
    on = tensors["viscosity_on"] > 0
    shocks = np.array([1.0 + 1.84447 * 0.2, 2.0 - 1.84447 * 0.2])
    dist = np.min(np.abs(x[:, None] - shocks[None, :]), axis=1)
    assert on.sum() >= 4
    assert np.all(dist[on] < 6 * gas.h[on])
    # no pair crossed at the shock: the particles keep their lattice order (ids)
    order = x[np.argsort(gas.ids)]
    steps = np.diff(order)
    assert np.all((steps > 0) | (steps < -1.5))   # (only the periodic seam goes backwards)


def test_noh_planar_converging_flow() -> None:
    # colliding cold streams: the exact post-shock state is rho = 4, u = 1/2, v = 0,
    # the shock moves out at 1/3; the infall ahead of it must stay cold
    scene = scene_from("&scene name='noh1d', ndim=1 / &box size=2.0 / "
                       "&physics hydro='asph', viscosity='shock_tracking' / &time t_end=0.3, outputs=0.3 / "
                       "&shocktube x0=1.0, rho_l=1.0, rho_r=1.0, p_l=6.666666666666667e-11, "
                       "p_r=6.666666666666667e-11, v_l=1.0, v_r=-1.0, n_left=100 /")
    result, tensors = run(scene)
    gas = result.final_gas
    x = np.abs(gas.x[:, 0] - 1.0)
    h_pre = 1.2 / 100                          # h of the unshocked gas (rho = 1)
    post, pre = x < 0.07, (x > 0.1 + 5 * h_pre) & (x < 0.4)
    assert np.median(gas.rho[post]) == pytest.approx(4.0, rel=0.01)
    assert np.median(gas.u[post]) == pytest.approx(0.5, rel=0.01)
    # no preheating of the cold infall beyond 5 h of the shock (the smoothed shock's own
    # thermal precursor spans ~4 h: u falls from 0.5 to 2e-10 there, with either
    # viscosity): u stays at its initial 1e-10 (planar infall does not compress) to 10 %
    assert np.max(gas.u[pre]) < 1.1e-10
    on = tensors["viscosity_on"] > 0
    # on only at the shock (x = 0.1) and in the first-contact "wall heating" zone at 0
    assert on.any()
    assert np.all((np.abs(x[on] - 0.1) < 6 * gas.h[on]) | (x[on] < 6 * gas.h[on]))
    assert not on[pre].any()


def test_switch_is_off_in_rigid_rotation() -> None:
    # a uniform-pressure lattice rotating rigidly inside r < R (zero outside): J = 1 + w^2 t^2
    scene = scene_from("&scene name='spin', ndim=2 / &box size=1.0, 1.0 / &physics hydro='asph', "
                       "viscosity='shock_tracking' / &time t_end=0.02, outputs=0.02 / "
                       "&shocktube x0=0.5, lattice='displaced', n_lattice=40, rho_r=1.0, p_r=1.0 /")
    r = Run(scene)
    gas = r.gas0
    c = np.array([0.5, 0.5])
    d = gas.x - c
    rad = np.hypot(d[:, 0], d[:, 1])
    omega = 5.0 * np.clip((0.35 - rad) / 0.1, 0.0, 1.0)      # rigid inside 0.25, tapered to 0.35
    gas.v = np.stack([-omega * d[:, 1], omega * d[:, 0]], axis=1)
    r.sim.load_gas(gas)
    if gas.H is not None:
        r.sim.load_tensors(gas.H)
    r.sim.start()
    r.evolve(None, progress=False, figure=False)
    t = r.sim.tensors()
    g = r.sim.gas()
    inner = np.hypot(*(g.x - c).T) < 0.18
    assert not (t["viscosity_on"][inner] > 0).any()
    # uniform pressure cannot hold the disc together, so particles coast: x = (I + W t) x0
    # and the velocity gradient is sigma = W (I + W t)^-1 (with a small divergence)
    w = np.array([[0.0, -5.0], [5.0, 0.0]])
    exact = w @ np.linalg.inv(np.eye(2) + w * r.sim.time)
    assert np.allclose(t["sigma"][inner], exact, atol=0.02)
    r.close()


def test_velocity_gradient_is_exact_for_a_linear_field() -> None:
    # a jittered lattice in a walled box, v = A x: the renormalised estimate returns A
    # exactly for particles whose kernels do not reach a wall
    rng = np.random.default_rng(2)
    scene = scene_from("&scene name='lin', ndim=2 / &box size=1.0, 1.0, periodic=.false. / "
                       "&physics hydro='asph', viscosity='none' / &time t_end=1e-3, outputs=1e-3 /")
    k = 40
    axis = (np.arange(k) + 0.5) / k
    x = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
    x = np.clip(x + rng.uniform(-0.3, 0.3, x.shape) / k, 1e-6, 1 - 1e-6)
    a = np.array([[0.3, -1.1], [0.7, -0.4]])
    n = x.shape[0]
    gas = GasParticles(x=x, v=x @ a.T, m=np.full(n, 1.0 / n), u=np.full(n, 1.0),
                       h=np.full(n, 1.2 / k), ids=np.arange(1, n + 1))
    sim = Simulation(scene)
    sim.load_gas(gas)
    sim.start()
    t = sim.tensors()
    inner = np.all((x > 0.25) & (x < 0.75), axis=1)
    assert np.abs(t["sigma"][inner] - a).max() < 1e-10
    sim.close()


def test_momentum_conserved_with_anisotropic_tensors() -> None:
    rng = np.random.default_rng(8)
    scene = scene_from("&scene name='aniso', ndim=2 / &box size=1.0, 1.0 / &physics hydro='asph', "
                       "viscosity='monaghan' / &asph aspect_max=20.0 / &time t_end=0.01, outputs=0.01 / "
                       "&shocktube x0=0.5, lattice='displaced', n_lattice=32, rho_r=1.0, p_r=1.0 /")
    r = Run(scene)
    gas = r.gas0
    gas.v = rng.normal(0.0, 0.5, gas.v.shape)
    h0 = 1.2 / 32
    tensors = []
    for _ in range(gas.n):              # random orientations, aspect ratios up to 10
        q, _ = np.linalg.qr(rng.normal(size=(2, 2)))
        tensors.append(q @ np.diag(h0 * np.array([10.0, 0.1]) ** (0.5 * rng.uniform(0, 1))) @ q.T)
    r.sim.load_gas(gas)
    r.sim.load_tensors(np.array(tensors))
    r.sim.start()
    p0 = r.sim.gas().totals()["momentum"]
    result = r.evolve(None, progress=False, figure=False)
    p1 = result.final_gas.totals()["momentum"]
    assert result.steps > 5
    assert np.abs(p1 - p0).max() < 1e-14 * gas.m.sum() * 0.5 * result.steps
    r.close()


def profile(scene: Scene, result, bins: np.ndarray) -> np.ndarray:
    gas = result.final_gas
    s, _ = along_normal(scene, gas.x, gas.v)
    idx = np.digitize(s, bins)
    return np.array([np.median(gas.rho[idx == k]) if np.any(idx == k) else np.nan for k in range(1, bins.size)])


def test_sod2d_does_not_care_about_orientation() -> None:
    aligned = Scene.read(RUNS / "sod2d_diagonal_asph.nml",
                         ["shocktube.normal=1, 0", "box.size=1.0, 0.5", "time.outputs=0.1", "time.t_end=0.1"])
    diagonal = Scene.read(RUNS / "sod2d_diagonal_asph.nml", ["time.outputs=0.1", "time.t_end=0.1"])
    res_a, _ = run(aligned)
    res_d, _ = run(diagonal)
    for scene, res in ((aligned, res_a), (diagonal, res_d)):
        s, vs = along_normal(scene, res.final_gas.x, res.final_gas.v)
        err = shocktube_l1(scene, s, res.final_gas.rho, vs, res.final_gas.pressure, 0.1, window=0.25)
        assert err.rho < 2.5e-2          # measured 1.7e-2 (aligned), 2.1e-2 (diagonal)
    bins = np.linspace(0.25, 0.75, 21)
    pa, pd = profile(aligned, res_a, bins), profile(diagonal, res_d, bins)
    # the two profiles along the normal agree to a few per cent of the density jump
    ok = np.isfinite(pa) & np.isfinite(pd)
    assert ok.sum() > 15
    assert np.mean(np.abs(pa - pd)[ok]) < 0.02


def test_ideal_h_relaxation_finds_a_compressed_lattice() -> None:
    # a lattice 4x denser along x, isotropic start, no flow: the ideal-H nudge (PHYSICS.md
    # §3.4) converges to h_x/h_y = 1/4 (measured 0.2501 after 200 steps at omega = 0.2;
    # omega = 0.05 gets there too, in about 600 steps)
    weight = 0.2
    scene = scene_from(f"&scene name='ideal', ndim=2 / &box size=0.25, 1.0 / &physics hydro='asph', "
                       f"viscosity='none' / &asph ideal_h_weight={weight}, h_max=0.1 / "
                       f"&time t_end=10.0, outputs=10.0 / &shocktube x0=0.1 /")
    k = 32
    axis = (np.arange(k) + 0.5) / k
    x = np.stack(np.meshgrid(axis * 0.25, axis, indexing="ij"), axis=-1).reshape(-1, 2)
    n = x.shape[0]
    gas = GasParticles(x=x, v=np.zeros_like(x), m=np.full(n, 0.25 / n), u=np.full(n, 1.0),
                       h=np.full(n, 1.2 * np.sqrt(0.25 / n)), ids=np.arange(1, n + 1))
    sim = Simulation(scene)
    sim.load_gas(gas)
    sim.start()
    for _ in sim.steps_to(10.0, chunk=200):
        break
    lam = np.linalg.eigvalsh(sim.tensors()["H"])
    ratio = lam[:, 0] / lam[:, 1]
    sim.close()
    assert np.allclose(ratio, 0.25, rtol=0.01)


@pytest.mark.parametrize("hydro", ["sph", "asph"])
def test_balsara_limiter_switches_viscosity_off_in_shear(hydro: str) -> None:
    # a periodic shear layer v_x = V sin(2 pi y): no compression anywhere, but neighbours
    # approach and recede, so Monaghan's viscosity heats it; the Balsara factor
    # |div v| / (|div v| + |curl v|) is ~0 there and must remove nearly all of that heating
    heating = {}
    for balsara in (".false.", ".true."):
        scene = scene_from(f"&scene name='shear', ndim=2 / &box size=1.0, 1.0 / &physics hydro='{hydro}', "
                           f"viscosity='monaghan' / &viscosity balsara={balsara} / "
                           "&time t_end=0.01, outputs=0.01 / &shocktube x0=0.5 /")
        k = 32
        axis = (np.arange(k) + 0.5) / k
        x = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
        n = x.shape[0]
        v = np.zeros_like(x)
        v[:, 0] = 0.5 * np.sin(2 * np.pi * x[:, 1])
        gas = GasParticles(x=x, v=v, m=np.full(n, 1.0 / n), u=np.full(n, 1.0), h=np.full(n, 1.2 / k),
                           ids=np.arange(1, n + 1))
        sim = Simulation(scene)
        sim.load_gas(gas)
        sim.start()
        sim.evolve_to(0.01)            # one gradient estimate in (the limiter uses the last one)
        heating[balsara] = float(np.sum(sim.gas().dudt * gas.m))
        sim.close()
    # (the total du/dt also holds the p dV work, which sums to ~0 here: measured ratios
    # 7 % with SPH and below 5 % with ASPH)
    assert heating[".false."] > 0
    assert heating[".true."] < 0.1 * heating[".false."]
