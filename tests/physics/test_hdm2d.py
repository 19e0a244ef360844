"""The 2D Hot-Dark-Matter universe (issue 12; Paper I §5, PHYSICS.md §7): the Gaussian
random field ICs against their own definition measured independently (the particles'
CIC power spectrum, asph.analysis.hdm2d, against the input spectrum within cosmic variance; the
growing mode p = a^(1/2) (x - q); the paper's layout and masses).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from asph import SceneError
from asph.analysis import hdm2d
from asph.ic.cosmological import lattice
from asph.ic.gaussian_field import gaussian_field, lagrangian_positions, make_field
from asph.scene import Scene

BASE = """&scene name='t', ndim={ndim}, ic='gaussian_field' /
&box size = 1.0, 1.0, 1.0 /
&physics hydro='asph', viscosity='shock_tracking', gravity='pm', expansion='eds', dark_matter=.true. /
&cosmology box_mpc=200, hubble_h=0.5, omega_b={omega_b}, omega_dm={omega_dm} /
&time a_start={a}, t_end=1.0 /
&gaussian_field {extra} /
"""


def scene(extra: str = "n_side=512", ndim: int = 2, a: float = 0.04, omega_b: float = 0.0625) -> Scene:
    return Scene.from_text(BASE.format(ndim=ndim, a=a, omega_b=omega_b, omega_dm=1.0 - omega_b, extra=extra))


def all_particles(p) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate([p.gas.x, p.dm.x]), np.concatenate([p.gas.m, p.dm.m])


def test_paper_layout_and_masses() -> None:
    """One 512^2 lattice, every 4th site per direction gas (128^2 = 16,384), the rest DM
    (245,760), all masses 1/262,144 (so omega_b = 1/16 exactly); the ids map back to the
    sites, and the two species tile the lattice."""
    sc = scene()
    p = gaussian_field(sc)
    assert p.gas.n == 16_384 and p.dm.n == 245_760
    assert np.all(p.gas.m == 1.0 / 262_144) and np.all(p.dm.m == 1.0 / 262_144)
    assert p.gas.m.sum() == pytest.approx(0.0625, rel=1e-14)
    ids = np.concatenate([p.gas.ids, p.dm.ids])
    assert np.array_equal(np.sort(ids), np.arange(1, 262_145))
    q = lagrangian_positions(sc, ids)
    sites = np.rint(q * 512 - 0.5).astype(int)
    assert np.unique(sites[:, 0] * 512 + sites[:, 1]).size == 262_144          # every site once
    g = np.rint(lagrangian_positions(sc, p.gas.ids) * 512 - 0.5).astype(int)
    assert np.all(g % 4 == 2)                                                  # every 4th site
    # the other reading: separate lattices, masses omega / N per species
    p2 = gaussian_field(scene("n_side=512, layout='separate'"))
    assert p2.gas.n == 16_384 and p2.dm.n == 262_144
    assert p2.gas.m[0] / p2.dm.m[0] == pytest.approx(1.0667, rel=1e-4)
    with pytest.raises(SceneError, match="omega_b must be gas_stride"):
        scene(omega_b=0.1)


@pytest.mark.parametrize("layout", ["shared", "separate"])
def test_growing_mode(layout: str) -> None:
    """Zel'dovich growing mode (D = a): p = a^2 dx/dt = a^(1/2) (x - q) for gas and DM, to
    round-off (x folded periodically)."""
    sc = scene(f"n_side=128, layout='{layout}'")
    a = 0.04
    p = gaussian_field(sc)
    for part in (p.gas, p.dm):
        q = lagrangian_positions(sc, part.ids)
        dx = np.mod(part.x - q + 0.5, 1.0) - 0.5
        # x carries the round-off of a number ~1 (eps = 1.1e-16): measured 1.5e-16
        assert np.max(np.abs(part.v / np.sqrt(a) - dx)) < 4.5e-16


def test_initial_tensor_and_density() -> None:
    """H = h0 F, F = dx/dq: symmetric, det F = rho_bar/rho (checked against the lattice's
    actual deformation by finite differences of x(q) on the gas lattice: 2nd order)."""
    sc = scene("n_side=256")
    p = gaussian_field(sc)
    H = p.gas.H
    h0 = 1.2 * 4 / 256
    assert np.max(np.abs(H - np.swapaxes(H, 1, 2))) < 1e-15
    assert np.all(np.linalg.eigvalsh(H) > 0)
    F = H / h0
    # finite-difference deformation of the DM+gas lattice map at the gas sites
    x = np.empty((256, 256, 2))
    q_all = np.concatenate([p.gas.x, p.dm.x])
    ids = np.concatenate([p.gas.ids, p.dm.ids])
    site = np.rint(lagrangian_positions(sc, ids) * 256 - 0.5).astype(int)
    x[site[:, 0], site[:, 1]] = q_all
    gi = np.rint(lagrangian_positions(sc, p.gas.ids) * 256 - 0.5).astype(int)
    dq = 1.0 / 256
    for j in range(2):
        fwd = np.roll(x, -1, axis=j)[gi[:, 0], gi[:, 1]]
        bwd = np.roll(x, 1, axis=j)[gi[:, 0], gi[:, 1]]
        fd = (np.mod(fwd - bwd + 0.5, 1.0) - 0.5) / (2 * dq)
        assert np.max(np.abs(fd - F[:, :, j])) < 2e-3       # measured 3e-4 (the field's k dq ~ 0.1)
    rho = 0.0625 / np.linalg.det(F)
    assert np.allclose(p.gas.u / p.gas.u.mean(), (rho / rho.mean()) ** (2 / 3) / np.mean((rho / rho.mean()) ** (2 / 3)))


def _band(counts: np.ndarray) -> np.ndarray:
    """4 sigma of a shell's mean |delta_n|^2 about its expectation: each independent
    (half-space) mode's |delta|^2 is exponential, so the mean of counts/2 of them has a
    relative standard deviation sqrt(2/counts)."""
    return 4.0 * np.sqrt(2.0 / counts)


@pytest.mark.parametrize("ndim,extra", [(2, "n_side=256, spectrum='power_law', index=-2.0, seed=7"),
                                         (1, "n_side=4096, spectrum='power_law', index=-2.0, seed=3"),
                                         (3, "n_side=32, n_max=15, spectrum='power_law', index=-2.0, seed=5")])
def test_power_spectrum_power_law(ndim: int, extra: str) -> None:
    """Power law Delta^2 ∝ k (index -2) at a = 5e-4 (linear): the particles' CIC
    spectrum equals the realised input to 2 % per shell (measured <= 1.0 %, the CIC
    window's aliasing at |n| = 40 in 2D and 3D; 0.05 % in 1D), and
    the realised spectrum lies within the 4-sigma cosmic-variance band of the expectation
    in every shell."""
    a = 5e-4
    sc = scene(extra, ndim=ndim, a=a, omega_b=4.0**-ndim)
    p = gaussian_field(sc)
    n_side = sc["gaussian_field"]["n_side"]
    x, m = all_particles(p)
    top = min(40, n_side // 4)
    ns, P, counts = hdm2d.power_spectrum(x, m, 2 * n_side, top)
    exp, real = hdm2d.linear_power(sc, ns, a)
    assert np.max(np.abs(P / real - 1.0)) < 0.02
    dev = np.abs(real / exp - 1.0)
    assert np.all(dev < _band(counts)), (ns[dev >= _band(counts)], dev)


def test_power_spectrum_hdm_paper_field() -> None:
    """The paper's field (HDM, lambda_D = 52 Mpc, 1 <= |n| <= 256, sigma(a=1) = 1.3) at
    z_i = 24: the particles' spectrum follows the input where the power is (|n| <= 6:
    within 15 %, measured <= 13 % at |n| = 5, second-order terms at sigma(a_i) = 0.052),
    the rms of the particle density at a_i is a_i x 1.3 (measured 0.0513 against 0.052), the
    rms displacement ~ 1.8 lattice spacings (PHYSICS.md §7.3: ~1.7), and 'fixed'
    amplitudes put every shell on its expectation."""
    sc = scene()
    p = gaussian_field(sc)
    x, m = all_particles(p)
    ns, P, counts = hdm2d.power_spectrum(x, m, 1024, 10)
    exp, real = hdm2d.linear_power(sc, ns, 0.04)
    assert np.max(np.abs(P[:6] / real[:6] - 1.0)) < 0.15
    delta = hdm2d.cic_density(x, m, 512)
    assert np.std(delta) == pytest.approx(0.04 * 1.3, rel=0.05)
    f = make_field(sc)
    assert f.sigma == pytest.approx(1.3, rel=1e-12)
    disp = 0.04 * np.sqrt(np.mean(np.sum(f.psi**2, axis=0))) * 512
    assert 1.3 < disp < 2.3
    scf = scene("n_side=512, amplitudes='fixed'")
    _, real_f = hdm2d.linear_power(scf, ns, 0.04)
    exp_f, _ = hdm2d.linear_power(scf, ns, 0.04)
    assert np.allclose(real_f, exp_f, rtol=1e-10)


def test_seed_gives_the_same_universe_at_every_resolution() -> None:
    """The same seed draws the same modes at n_side = 128 and 512 (the displacement field
    of the modes both include agrees where the power is: the difference is the |n| >= 63
    modes, ~1e-30 of the power); another seed another universe."""
    f1 = make_field(scene("n_side=128"))
    f2 = make_field(scene("n_side=512"))
    n = np.fft.fftfreq(128, 1 / 128).astype(int)
    low = np.abs(n) < 20
    k1 = f1.delta_k[np.ix_(low, low)]
    k2 = f2.delta_k[np.ix_(np.mod(n[low], 512), np.mod(n[low], 512))]
    # the realised sigma includes the modes 64..255 only at 512 (relative power ~1e-9)
    assert np.allclose(k1, k2, rtol=1e-6, atol=1e-9 * np.abs(k1).max())
    f3 = make_field(scene("n_side=128, seed=2"))
    assert not np.allclose(f3.delta_k, f1.delta_k)


# ----------------------------------------------------------------------------- finder and fit
T_PAPER = 1.2115e10 / 2.57e9      # (m_p/k_B)(L H0)^2 / 2.57e9 K for L = 200 Mpc, h = 0.5


@pytest.fixture(scope="module")
def family() -> hdm2d.Family:
    from conftest import ROOT
    return hdm2d.reference_family(0.0625, ROOT / "tests" / "data")


def synthetic_sheet(family: hdm2d.Family, k: int, lam: float, a: float, drift: float, angle: float,
                    centre: np.ndarray, per_lambda: int = 128, length: float = 0.2, rng=None):
    """Gas of a 1D reference pancake (family member k, the age b_k) scaled to wavelength
    lam at scale factor a, moving with drift along its normal, laid out as rows of equal-
    mass particles (per_lambda per wavelength along the normal, uniform in Lagrangian q)
    along a segment of `length` of its central plane."""
    pr = family.profiles[k]
    b = family.b[k]
    ratio = a / family.a_ref(b)
    q = (np.arange(per_lambda) + 0.5) / per_lambda - 0.5                   # [-1/2, 1/2) lambda
    aq = np.abs(q)
    sgn = np.sign(q)
    x = sgn * np.interp(aq, pr["q"], pr["x"]) * lam
    p = sgn * np.interp(aq, pr["q"], pr["p"]) * lam * np.sqrt(ratio) + drift
    T = np.interp(aq, pr["q"], pr["T"]) * lam**2 * ratio * T_PAPER / a**2
    rho = np.interp(aq, pr["q"], pr["rho"])
    n = np.array([np.cos(angle), np.sin(angle)])
    t_hat = np.array([-n[1], n[0]])
    rows = np.arange(-length / 2, length / 2, lam / per_lambda)
    s_all = np.tile(x, rows.size)
    t_all = np.repeat(rows, x.size)
    pos = np.mod(centre + s_all[:, None] * n + t_all[:, None] * t_hat, 1.0)
    p_n = np.tile(p, rows.size)
    if rng is not None:
        p_n = p_n * (1.0 + 0.02 * rng.standard_normal(p_n.size))           # 2 % noise
    vel = p_n[:, None] * n
    return pos, vel, np.tile(T, rows.size), np.tile(rho, rows.size), n


@pytest.mark.parametrize("k,lam,drift,angle", [(10, 0.25, 0.02, 0.5), (20, 0.15, -0.01, 2.0), (30, 0.2, 0.01, 0.1)])
def test_finder_and_fit_recover_a_synthetic_pancake(family: hdm2d.Family, k: int, lam: float, drift: float,
                                                    angle: float) -> None:
    """A 1D reference pancake (member b_k of the stored family, 2 % velocity noise) laid
    into a periodic box next to a hot round cluster (more shocked gas than the sheet) and
    cold background gas: the finder picks the sheet (normal within 2 degrees, centre on its
    plane within x_s/4), and the fit of the gas in a band along its normal recovers the
    shock half-separation and the wavelength (3 %), the age b (10 %) and the drift (1 % of
    the infall speed) at 512 particles per wavelength.  Measured: x_s <= 1.7 %, lambda
    <= 1.3 %, b <= 7.7 % (b = 4.9, where x_s/lambda hardly changes with b), drift 5e-4; at
    128 per wavelength (a shock 2 particle spacings from the centre) x_s is 4-13 % high."""
    rng = np.random.default_rng(4)
    a = 1.0
    centre = np.array([0.3, 0.62])
    pos, vel, T, rho, n = synthetic_sheet(family, k, lam, a, drift, angle, centre, per_lambda=128, rng=rng)
    blob = np.mod(np.array([0.75, 0.2]) + 0.01 * rng.standard_normal((pos.shape[0] * 2, 2)), 1.0)
    cold = rng.random((4000, 2))
    x = np.concatenate([pos, blob, cold])
    Tall = np.concatenate([T, np.full(blob.shape[0], 1e-2), np.full(cold.shape[0], 1e-10)])
    pan = hdm2d.find_pancake(x, Tall)
    assert pan is not None
    assert abs(abs(pan.normal @ n) - 1.0) < 1 - np.cos(np.radians(2.0))
    xs_true = family.shock_x[k] * lam
    assert abs(hdm2d._min_image(pan.centre - centre) @ n) < xs_true / 4
    # the fit, on a finer piece of the same sheet about the finder's centre, in its band
    along = pan.centre - (hdm2d._min_image(pan.centre - centre) @ n) * n
    pos, vel, T, rho, n = synthetic_sheet(family, k, lam, a, drift, angle, along, per_lambda=512, length=0.04,
                                          rng=rng)
    sel, s, _ = hdm2d.band(pos, pan, half_width=0.015, depth=0.6 * lam)
    fit = hdm2d.fit_pancake(s, vel[sel] @ pan.normal, T[sel], a, family)
    assert fit is not None
    sign = np.sign(pan.normal @ n)
    v_in = -family.profile(family.b[k], "p", np.array([1.05 * family.shock_x[k]]))[0] * lam
    assert fit.shock_half == pytest.approx(xs_true, rel=0.03)
    assert fit.wavelength == pytest.approx(lam, rel=0.03)
    assert fit.b == pytest.approx(family.b[k], rel=0.10)
    assert abs(fit.drift - sign * drift) < 0.01 * v_in


# ----------------------------------------------------------------------------- the small universe
@pytest.mark.slow
def test_small_universe_is_healthy_to_z0(tmp_path) -> None:
    """runs/hdm2d_small.nml (1,024 gas + 15,360 DM, PM 256^2) from z = 24 to 0 (~15-30 s):
    no NaN, u > 0, every H positive definite within [h_min, h_max]; the Layzer-Irvine
    residual (PHYSICS.md §8.1; W from the independent numpy PM) below 1 % at 40 samples
    (measured max 0.45 %); the DM's large scales grow as D = a over z = 24 -> 9 to 5 %
    (|n| <= 4; measured <= 2.4 %); structure forms (shocked gas, by mass, above 5 %:
    measured 15.7 %); the figures and numbers of figures_hdm2d are written."""
    import json

    from asph.analysis import pancake2d as pk
    from asph.probes import state_energies
    from asph.driver import Run
    from asph.figures import hdm2d as figures_hdm2d
    from conftest import RUNS
    scene = Scene.read(RUNS / "hdm2d_small.nml")
    run = Run(scene)
    grid = np.geomspace(scene["time"]["a_start"], 1.0, 41)[1:]
    samples = [state_energies(scene, run.sim)]
    outs = set(np.round(scene.output_times(), 12))
    written = []
    out = tmp_path / "hdm"
    out.mkdir()
    run.write_inputs(out)
    k = 0
    for a in sorted(set(np.round(grid, 12)) | outs):
        run.sim.evolve_to(float(a))
        samples.append(state_energies(scene, run.sim))
        if a in outs:
            path = out / f"snap_{k:03d}.h5"
            run._write(path, t=run.sim.time, code=run._code(), **run._datasets(run.sim.gas(), run.sim.dm()))
            written.append(path)
            k += 1
    run.close()
    li = pk.layzer_irvine(samples)
    assert li.max() < 0.01, li.max()
    res = figures_hdm2d.analyse(out, written)
    numbers = json.loads(res["numbers"].read_text())
    for h in numbers["health"]:
        assert h["finite"] and h["u_positive"] and h["H_positive_definite"] and h["H_within_limits"], h
    rows = figures_hdm2d.power_table(scene, [figures_hdm2d._read(p) for p in written[:2]])
    g = figures_hdm2d.growth(rows, 1 / 25, 1 / 10)
    assert g["max_abs_deviation"] < 0.05, g
    assert numbers["temperature_histogram"]["shocked_mass_fraction"] > 0.05
    for key in ("fig3", "fig4", "power"):
        assert Path(res[key]).is_file()


# ----------------------------------------------------------------------------- the aspect limit
@pytest.mark.parametrize("timestep", ["global", "bins"])
def test_aspect_limit_holds_to_z_0_67(timestep: str) -> None:
    """PHYSICS.md §3.5: every H's aspect ratio stays <= aspect_max (the tensor update clamps
    it; asph_checks stops the run if it does not hold).  The small universe with aspect_max
    = 10 (its own largest aspect is 27-32 at z = 0) to a = 0.67: on the global step the
    clamp holds (measured: the run goes on to z = 0, 595 steps); on time bins the run stopped
    at a ~ 0.50, aspect 10.07-10.11 > 10 (the paper run stopped so at z = 0.42, 1002 > 1000),
    until the tensor carried over the ticks of an inactive particle was held within the
    limits too (flavour_predict_smoothing); now it reaches a = 0.67 (2.5 s)."""
    from asph import FortranError
    from asph.driver import Run
    from conftest import RUNS
    scene = Scene.read(RUNS / "hdm2d_small.nml", [f"time.timestep='{timestep}'", "asph.aspect_max=10",
                                                  "time.t_end=0.6666666666666666",
                                                  "time.outputs=0.6666666666666666"])
    run = Run(scene)
    try:
        run.evolve(None, progress=False, figure=False)
        t = run.sim.time
    except FortranError as exc:
        pytest.fail(f"the run stopped: {exc}")
    finally:
        run.close()
    assert t == pytest.approx(2.0 / 3.0, rel=1e-12)


# ----------------------------------------------------------------------------- large-scale growth
def _evolve_power(extra: list[str], shift_cells: float, a_to: float = 0.2, top: int = 4
                  ) -> tuple[np.ndarray, np.ndarray, float, float, Scene, tuple]:
    """The small universe's shells n <= top (all matter, CIC) at a_start and after the
    engine evolved it to a_to, its lattice translated by shift_cells PM cells."""
    from asph.engine import Simulation
    from conftest import RUNS
    sc = Scene.read(RUNS / "hdm2d_small.nml", extra)
    n = int(sc["pm"]["n_mesh"])
    p = gaussian_field(sc)
    for part in (p.gas, p.dm):
        part.x[:] = np.mod(part.x + shift_cells / n, 1.0)
    sim = Simulation(sc)
    sim.load_gas(p.gas)
    sim.load_tensors(p.gas.H)
    sim.load_dm(p.dm)
    sim.start()

    def power() -> np.ndarray:
        g, d = sim.gas(), sim.dm()
        return hdm2d.power_spectrum(np.concatenate([g.x, d.x]), np.concatenate([g.m, d.m]), n, top)[1]

    a0 = sim.time
    P0 = power()
    dm0 = sim.dm()
    sim.evolve_to(a_to)
    P1 = power()
    dm = sim.dm()
    sim.close()
    return P0, P1, a0, a_to, sc, (dm0, dm)


def test_large_scales_grow_as_D_in_the_linear_regime() -> None:
    """The paper's field at 1/1000 of its amplitude (sigma = 1.3e-3: linear), z = 24 -> 4
    (81 steps, ~2 s): every shell |n| <= 4 grows as D^2 = a^2 to 0.5 % (measured <= 0.14 %)
    with the lattice half a PM cell off the mesh points.  (On the mesh points, as the ICs
    put it when n_mesh = 2 n_side, a lattice is at the kink of the CIC cloud: the deposit
    answers |u| rather than u, couples the modes and the shells are off by up to 2.2 %
    at |n| <= 4, 20 % at |n| = 6, at any amplitude: docs/hdm2d.md.)"""
    P0, P1, a0, a1, _, _ = _evolve_power(["gaussian_field.sigma=0.0013"], 0.5)
    dev = P1 / P0 / (a1 / a0) ** 2 - 1.0
    assert np.all(np.abs(dev) < 0.005), dev


def test_large_scales_follow_2lpt_of_the_same_realisation() -> None:
    """The small universe (seed 1), z = 24 -> 4 (~2 s): the DM shells |n| <= 4 grow as 2LPT
    of the same particles (hdm2d.lpt2_positions, numpy) to 2 % (measured 0.10, 0.50, 0.67,
    0.88 %), while 2LPT itself is 12.4 % below D = a at |n| = 3: the |n| = 3 shortfall
    (engine 11.8 %) is this realisation's mode coupling at the spectrum's peak, not the
    engine (8 seeds: the |n| = 3 shell scatters by 9 % about D^2, the engine within 1.2 %
    of 2LPT in every one; docs/hdm2d.md)."""
    _, _, a0, a1, sc, (dm0, dm1) = _evolve_power([], 0.0)

    def shells(x: np.ndarray) -> np.ndarray:
        return hdm2d.power_spectrum(x, dm1.m, 256, 4)[1]

    lpt = shells(hdm2d.lpt2_positions(sc, dm1.ids, a1)) / shells(hdm2d.lpt2_positions(sc, dm0.ids, a0))
    assert lpt[2] / (a1 / a0) ** 2 - 1.0 < -0.08, lpt
    dev = shells(dm1.x) / shells(dm0.x) / lpt - 1.0
    assert np.all(np.abs(dev) < 0.02), dev
