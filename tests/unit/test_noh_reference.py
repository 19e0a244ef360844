"""asph.reference.noh against conservation laws it must satisfy (independent of how it is
written): the mass inside any radius R at or beyond the shock at time t is the mass that
started inside R + v_in t (the gas moves at v_in until it meets the shock),
and the shock jump satisfies the Rankine-Hugoniot conditions in the shock's frame."""
from __future__ import annotations

import numpy as np
import pytest

from asph.reference.noh import NohSolution


@pytest.mark.parametrize("d", [1, 2, 3])
def test_mass_inside_a_radius_is_conserved(d: int) -> None:
    sol = NohSolution(d=d)
    t = 0.6
    for big_r in (0.2, 0.3, 0.5, 1.0):          # the shock and beyond (r_s = 0.2)
        r = np.linspace(0.0, big_r, 400_001)[1:]
        rho = sol.profile(r, t)["rho"]
        mass = np.trapezoid(rho * r ** (d - 1), r)
        assert mass == pytest.approx((big_r + t) ** d / d, rel=2e-4)


@pytest.mark.parametrize("d,rho2", [(1, 4.0), (2, 16.0), (3, 64.0)])
def test_the_shock_jump_is_a_rankine_hugoniot_jump(d: int, rho2: float) -> None:
    sol = NohSolution(d=d)
    t = 0.6
    rs = sol.shock_radius(t)
    assert rs == pytest.approx(0.2) and sol.rho_post == pytest.approx(rho2)
    rho1 = float(sol.rho_pre(np.array([rs]), t)[0])
    vs = sol.shock_speed
    # in the shock's frame the upstream gas arrives at v_in + v_s, the downstream leaves at v_s
    w1, w2 = sol.v_in + vs, vs
    assert rho1 * w1 == pytest.approx(sol.rho_post * w2)                        # mass
    p2 = (sol.gamma - 1.0) * sol.rho_post * sol.u_post
    assert rho1 * w1**2 == pytest.approx(sol.rho_post * w2**2 + p2)              # momentum (p1 = 0)
    assert 0.5 * w1**2 == pytest.approx(0.5 * w2**2 + sol.u_post + p2 / sol.rho_post)  # energy
