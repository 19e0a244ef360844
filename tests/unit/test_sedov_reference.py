"""The Sedov-Taylor reference (asph.reference.sedov) against the published constants and
its own consistency: xi0 comes from the energy integral of its profiles."""
from __future__ import annotations

import numpy as np
import pytest

from asph.reference.sedov import density_at, profile, shock_radius


@pytest.mark.parametrize("ndim,gamma,alpha", [(3, 1.4, 0.851), (2, 1.4, 0.984), (3, 5.0 / 3.0, 0.494)])
def test_energy_constant_matches_sedov(ndim: int, gamma: float, alpha: float) -> None:
    # the published energy constants alpha = xi0^-(D+2) of E = alpha rho0 R^(D+2)/t^2
    # (Sedov 1959; Kamm & Timmes 2007): 0.851 spherical and 0.984 cylindrical at gamma = 1.4,
    # 0.494 spherical at 5/3.  Measured: 0.85107, 0.98407, 0.49359
    xi0 = profile(ndim, gamma).xi0
    assert xi0 ** -(ndim + 2) == pytest.approx(alpha, rel=2e-3)


def test_profiles_meet_the_strong_shock_jump_and_the_similarity_law() -> None:
    p = profile(2, 5.0 / 3.0)
    assert p.lam[-1] == pytest.approx(1.0) and p.rho[-1] == pytest.approx(1.0)
    assert p.vel[-1] == pytest.approx(1.0) and p.pres[-1] == pytest.approx(1.0)
    assert np.all(np.diff(p.lam) >= 0)                # lambda increases toward the shock
    r1, r2 = shock_radius(2, 5.0 / 3.0, 1.0, 1.0, np.array([0.01, 0.04]))
    assert r2 / r1 == pytest.approx(4.0 ** 0.5)       # R ~ t^(2/(D+2))
    rho = density_at(2, 5.0 / 3.0, 1.0, 1.0, 0.04, np.array([0.5 * r2, 0.999 * r2, 1.01 * r2]))
    assert rho[2] == 1.0 and rho[1] == pytest.approx(4.0, rel=0.02) and rho[0] < 1.0
