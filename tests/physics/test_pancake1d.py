"""Paper I's 1D pancake (runs/pancake1d.nml) against the independent reference solution
(asph.reference.pancake1d, 4000 zones, stored in tests/data/), PHYSICS.md §5-6.

Metric: asph.analysis.pancake_errors (L1 of log10 T and log10 rho at each particle's
Lagrangian coordinate, the shock position as the midpoint of the velocity jump).
"""
from __future__ import annotations

import numpy as np
import pytest

from asph.analysis import pancake_errors
from asph.driver import Run
from asph.reference.pancake1d import Profile
from asph.scene import Scene
from asph.study import method_overrides

from conftest import ROOT, RUNS

A_C = 1.0 / 7.0


def run(method: str, n: int, a_over_ac: float = 1.5, extra: tuple[str, ...] = ()):
    a = a_over_ac * A_C
    scene = Scene.read(RUNS / "pancake1d.nml", method_overrides(method, 1) + list(extra) + [
        f"zeldovich.n_side={n}", f"time.outputs={a!r}", f"time.t_end={a!r}"])
    r = Run(scene)
    result = r.evolve(None, progress=False, figure=False)
    gas = result.final_gas
    r.close()
    return scene, gas


@pytest.fixture(scope="module")
def reference() -> Profile:
    return Profile.load(ROOT / "tests" / "data" / "pancake1d_reference_a1.5.npz")


def errors(scene, gas, ref, beyond_h: float = 2.0):
    return pancake_errors(scene, gas.x[:, 0], gas.v[:, 0], gas.ids, gas.rho, gas.u, gas.h, ref, beyond_h)


def test_asph_matches_the_reference_at_128(reference: Profile) -> None:
    scene, gas = run("asph", 128)
    e = errors(scene, gas, reference, beyond_h=3.0)
    # measured: L1(log T) 0.043, L1(log rho) 0.039 in the shocked region (a factor 1.1 and
    # 1.1 on average); SPH at the same N gives 0.103 and 0.136
    assert e.l1_logT_shocked < 0.06
    assert e.l1_logrho_shocked < 0.055
    # the shock: measured 0.0229 against 0.0196, 1.0 smoothing lengths of the particle just
    # inside (the smoothed shock sits about one h out at every N; it converges: 0.0261,
    # 0.0229, 0.0213, 0.0205 for N = 64 ... 512)
    assert abs(e.shock_error_h) < 1.25
    # no preheating beyond 2 h of the shock (no unshocked particle above 1.1x its adiabat;
    # the next test shows the precursor that the shared heating of viscous pairs leaves)
    assert errors(scene, gas, reference, beyond_h=2.0).preheated == 0
    # and the cold infall far from the shock is on the reference's adiabat
    far = np.abs(gas.x[:, 0] - 0.5) > 0.1
    t_ad = (2.0 / 3.0) * 1e-8 * (gas.rho[far] / 0.5) ** (2.0 / 3.0)
    assert np.allclose((2.0 / 3.0) * gas.u[far], t_ad, rtol=0.02)


@pytest.mark.parametrize("n", [64, 128])
def test_asph_beats_sph_at_the_same_particle_number(reference: Profile, n: int) -> None:
    asph = errors(*run("asph", n), reference)
    sph = errors(*run("sph", n), reference)
    # measured (N = 64, 128): ASPH 0.085, 0.043 against SPH 0.182, 0.103 in L1(log T), and
    # 0.075, 0.039 against 0.268, 0.136 in L1(log rho), shocked region
    assert asph.l1_logT_shocked < 0.5 * sph.l1_logT_shocked
    assert asph.l1_logrho_shocked < 0.5 * sph.l1_logrho_shocked
    # Paper I's Fig. 1 view (log-uniform in distance, 1e-4 lambda to the shock), where SPH's
    # flat core counts: measured ASPH 0.125, 0.080 against SPH
    # 0.252, 0.198 in log T and 0.075, 0.065 against 0.326, 0.225 in log rho
    assert asph.l1_logT_log < 0.6 * sph.l1_logT_log
    assert asph.l1_logrho_log < 0.4 * sph.l1_logrho_log


def test_switched_heating_removes_the_thermal_precursor(reference: Profile) -> None:
    # with shock tracking a viscous pair's heat goes to the particle(s) whose switch is on
    # (&viscosity heating = 'switched', the default): nothing ahead of the shock is heated
    # above 1.1x its adiabat beyond 2 h, where the symmetric split ('shared') leaves one
    # particle per side between 2 h and 3 h.  Measured at N = 128: L1(log T) 0.043 / 0.045,
    # L1(log rho) 0.039 / 0.041, shock 0.99 h out with both.
    switched = errors(*run("asph", 128), reference)
    shared = errors(*run("asph", 128, extra=("viscosity.heating='shared'",)), reference)
    assert shared.preheated > 0
    assert switched.preheated == 0
    assert switched.l1_logT_shocked <= 1.05 * shared.l1_logT_shocked
    assert switched.l1_logrho_shocked <= 1.05 * shared.l1_logrho_shocked


def cold_but_preheated(gas) -> int:
    # unshocked gas (T_code < 1e-5) whose entropy u / (rho/rho_bar)^(2/3) rose above twice
    # its initial u~_0 = 1e-8: the preheating Paper I shows in SPH (PHYSICS.md §8.4)
    entropy = gas.u / (gas.rho / 0.5) ** (2.0 / 3.0)
    return int(np.sum((entropy > 2e-8) & ((2.0 / 3.0) * gas.u < 1e-5)))


def test_shock_tracking_removes_the_preheating_of_viscosity_everywhere() -> None:
    # just after the caustic (a/a_c = 1.1), N = 512: measured 2 cold-but-preheated
    # particles with shock tracking (4 with heating = 'shared'), 12 with ASPH's viscosity
    # always on, 16 with SPH
    switched = cold_but_preheated(run("asph", 512, 1.1)[1])
    always = cold_but_preheated(run("asph", 512, 1.1, ("physics.viscosity='monaghan'",))[1])
    sph = cold_but_preheated(run("sph", 512, 1.1)[1])
    assert switched <= 6
    assert always >= 2 * switched
    assert sph >= 3 * switched
