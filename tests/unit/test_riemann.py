"""Tests of the exact Riemann solver asph.reference.riemann (PHYSICS.md §8.3)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from asph.reference.riemann import RiemannSolution, flux, primitive_to_conserved, sample, solve, star_state

SOD_L = (1.0, 0.0, 1.0)
SOD_R = (0.125, 0.0, 0.1)


def assert_digits(value: float, published: str) -> None:
    """value agrees with a published number to the digits given (half a unit of the last)."""
    decimals = len(published.split(".")[1]) if "." in published else 0
    tol = 0.5 * 10.0 ** (-decimals) * (1.0 + 1e-9)
    assert abs(value - float(published)) <= tol, f"{value} != {published} (tol {tol:g})"


# --------------------------------------------------------------------------- published values
@pytest.mark.parametrize(
    ("gamma", "p_s", "u_s", "rho_sl", "rho_sr", "s_shock", "pos"),
    [
        (1.4, "0.30313", "0.92745", "0.42632", "0.26557", "1.75216",
         ("0.2634", "0.4859", "0.6855", "0.8504")),
        (5.0 / 3.0, "0.29395", "0.84119", "0.47969", "0.22981", "1.84447",
         ("0.2418", "0.4661", "0.6682", "0.8689")),
    ],
)
def test_sod_published(gamma: float, p_s: str, u_s: str, rho_sl: str, rho_sr: str,
                       s_shock: str, pos: tuple[str, str, str, str]) -> None:
    sol = solve(SOD_L, SOD_R, gamma)
    assert sol.left_wave == "rarefaction" and sol.right_wave == "shock"
    assert_digits(sol.p_star, p_s)
    assert_digits(sol.u_star, u_s)
    assert_digits(sol.rho_star_left, rho_sl)
    assert_digits(sol.rho_star_right, rho_sr)
    assert sol.shock_speed_right is not None and sol.shock_speed_left is None
    assert_digits(sol.shock_speed_right, s_shock)
    w = sol.wave_positions(0.2, 0.5)
    for key, ref in zip(("left_head", "left_tail", "contact", "right_head"), pos):
        assert_digits(w[key], ref)
    # star_state agrees with solve
    p2, u2 = star_state(*SOD_L, *SOD_R, gamma)
    assert (p2, u2) == (sol.p_star, sol.u_star)


def test_toro_test3_strong_left_blast() -> None:
    p, u = star_state(1.0, 0.0, 1000.0, 1.0, 0.0, 0.01, 1.4)
    assert_digits(p, "460.894")
    assert_digits(u, "19.5975")


def test_123_problem_two_rarefactions() -> None:
    sol = solve((1.0, -2.0, 0.4), (1.0, 2.0, 0.4), 1.4)
    assert sol.left_wave == "rarefaction" and sol.right_wave == "rarefaction"
    assert_digits(sol.p_star, "0.00189")
    assert abs(sol.u_star) < 1e-14


def test_star_pressure_is_converged_root() -> None:
    """p* satisfies f(p*) = 0: the star velocities from both sides coincide (Toro eq. 4.9)."""
    gamma = 1.4
    for left, right in [(SOD_L, SOD_R), ((1.0, 0.0, 1000.0), (1.0, 0.0, 0.01)),
                        ((1.0, -2.0, 0.4), (1.0, 2.0, 0.4)),
                        ((5.99924, 19.5975, 460.894), (5.99242, -6.19633, 46.0950))]:
        sol = solve(left, right, gamma)
        # sample just either side of the contact: same u and p, to rounding
        eps = 1e-9
        st = sol.at(np.array([sol.s_contact - eps, sol.s_contact + eps]), 1.0)
        assert np.allclose(st["p"], sol.p_star, rtol=1e-12, atol=0)
        assert np.allclose(st["u"], sol.u_star, rtol=1e-12, atol=1e-14)


# --------------------------------------------------------------------------- structure
def test_sample_regions_and_fan_continuity() -> None:
    gamma = 1.4
    sol = solve(SOD_L, SOD_R, gamma)
    t, x0 = 0.2, 0.5
    w = sol.wave_positions(t, x0)
    xs = np.array([0.0, 0.5 * (w["left_tail"] + w["contact"]), 0.5 * (w["contact"] + w["right_head"]), 1.0])
    s = sample(xs, t, x0, SOD_L, SOD_R, gamma)
    assert np.allclose(s["rho"], [1.0, sol.rho_star_left, sol.rho_star_right, 0.125], rtol=1e-14)
    assert np.allclose(s["p"], [1.0, sol.p_star, sol.p_star, 0.1], rtol=1e-14)
    assert np.allclose(s["e"], s["p"] / ((gamma - 1.0) * s["rho"]), rtol=1e-14)
    # the fan joins the left state at its head and the star state at its tail
    d = 1e-10
    f = sol.at(np.array([w["left_head"] + d, w["left_tail"] - d]), t, x0)
    assert np.allclose(f["rho"], [1.0, sol.rho_star_left], rtol=1e-8)
    assert np.allclose(f["u"], [0.0, sol.u_star], atol=1e-8)
    assert np.allclose(f["p"], [1.0, sol.p_star], rtol=1e-8)
    # the fan is isentropic: p / rho^gamma constant
    xf = np.linspace(w["left_head"], w["left_tail"], 50)
    fan = sol.at(xf, t, x0)
    assert np.allclose(fan["p"] / fan["rho"] ** gamma, 1.0, rtol=1e-12)
    # t = 0 returns the initial data
    s0 = sample(np.array([0.2, 0.8]), 0.0, x0, SOD_L, SOD_R, gamma)
    assert np.array_equal(s0["rho"], [1.0, 0.125])


def test_vectorised_shapes() -> None:
    x = np.linspace(0, 1, 12).reshape(3, 4)
    s = sample(x, 0.2, 0.5, SOD_L, SOD_R, 1.4)
    assert set(s) == {"rho", "u", "p", "e"}
    assert all(v.shape == (3, 4) for v in s.values())
    assert isinstance(solve(SOD_L, SOD_R, 1.4), RiemannSolution)


def _shock_frame_fluxes(st: dict[str, np.ndarray], s: float, gamma: float) -> np.ndarray:
    """Mass, momentum and energy flux in the frame moving with the shock speed s."""
    rho, p = st["rho"], st["p"]
    v = st["u"] - s
    e = p / ((gamma - 1.0) * rho)
    return np.stack([rho * v, rho * v * v + p, v * (rho * (e + 0.5 * v * v) + p)])


@pytest.mark.parametrize(
    ("left", "right", "gamma", "side"),
    [
        (SOD_L, SOD_R, 1.4, "right"),
        (SOD_L, SOD_R, 5.0 / 3.0, "right"),
        ((1.0, 0.0, 0.01), (1.0, 0.0, 100.0), 1.4, "left"),
        ((5.99924, 19.5975, 460.894), (5.99242, -6.19633, 46.0950), 1.4, "left"),
        ((5.99924, 19.5975, 460.894), (5.99242, -6.19633, 46.0950), 1.4, "right"),
        ((1.0, 1.0, 1e-6), (1.0, -1.0, 1e-6), 5.0 / 3.0, "right"),
    ],
)
def test_rankine_hugoniot(left, right, gamma, side) -> None:
    sol = solve(left, right, gamma)
    s = sol.shock_speed_right if side == "right" else sol.shock_speed_left
    assert s is not None
    t, x0, d = 0.1, 0.0, 1e-9
    xs = x0 + s * t + np.array([-d, d])
    st = sol.at(xs, t, x0)
    assert st["rho"][0] != pytest.approx(st["rho"][1], rel=1e-3)  # really a jump
    fl = _shock_frame_fluxes(st, s, gamma)
    scale = np.max(np.abs(fl), axis=1) + st["p"].max()
    assert np.all(np.abs(fl[:, 0] - fl[:, 1]) <= 1e-10 * scale)
    # entropy increases through the shock (compressive)
    ent = st["p"] / st["rho"] ** gamma
    upstream, downstream = (1, 0) if side == "right" else (0, 1)
    assert ent[downstream] > ent[upstream]
    assert st["p"][downstream] > st["p"][upstream]


def test_mirror_symmetry() -> None:
    gamma = 1.4
    left, right = (1.0, 0.3, 1.0), (0.125, -0.2, 0.1)
    mleft, mright = (right[0], -right[1], right[2]), (left[0], -left[1], left[2])
    sol, msol = solve(left, right, gamma), solve(mleft, mright, gamma)
    assert msol.p_star == pytest.approx(sol.p_star, rel=1e-13)
    assert msol.u_star == pytest.approx(-sol.u_star, rel=1e-13)
    assert msol.rho_star_left == pytest.approx(sol.rho_star_right, rel=1e-13)
    assert msol.s_right_head == pytest.approx(-sol.s_left_head, rel=1e-13)
    assert msol.s_left_head == pytest.approx(-sol.s_right_head, rel=1e-13)
    rng = np.random.default_rng(1)
    x = rng.uniform(0.0, 1.0, 2000)
    t, x0 = 0.2, 0.5
    a = sample(x, t, x0, left, right, gamma)
    b = sample(2 * x0 - x, t, x0, mleft, mright, gamma)
    np.testing.assert_allclose(b["rho"], a["rho"], rtol=1e-12)
    np.testing.assert_allclose(b["u"], -a["u"], rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(b["p"], a["p"], rtol=1e-12)
    np.testing.assert_allclose(b["e"], a["e"], rtol=1e-12)


# --------------------------------------------------------------------------- conservation
def _integrate_exact(sol: RiemannSolution, xa: float, xb: float, t: float, x0: float) -> np.ndarray:
    """∫_{xa}^{xb} U(x, t) dx, Gauss-Legendre on each smooth piece between waves."""
    w = sol.wave_positions(t, x0)
    edges = np.unique(np.clip([xa, *w.values(), xb], xa, xb))
    nodes, weights = np.polynomial.legendre.leggauss(40)
    total = np.zeros(3)
    for lo, hi in zip(edges[:-1], edges[1:]):
        if hi <= lo:
            continue
        xs = 0.5 * (hi - lo) * nodes + 0.5 * (hi + lo)
        st = sol.at(xs, t, x0)
        u = primitive_to_conserved(st["rho"], st["u"], st["p"], sol.gamma)
        total += 0.5 * (hi - lo) * (u @ weights)
    return total


@pytest.mark.parametrize(
    ("left", "right", "gamma"),
    [
        (SOD_L, SOD_R, 1.4),
        ((1.0, 0.75, 1.0), (0.125, 0.0, 0.1), 1.4),
        ((1.0, -2.0, 0.4), (1.0, 2.0, 0.4), 1.4),
        ((1.0, 0.0, 1000.0), (1.0, 0.0, 0.01), 1.4),
        ((5.99924, 19.5975, 460.894), (5.99242, -6.19633, 46.0950), 1.4),
        ((1.0, 1.0, 1e-6), (1.0, -1.0, 1e-6), 5.0 / 3.0),
    ],
)
def test_conservation(left, right, gamma) -> None:
    """∫U(t) = ∫U(0) - t [F(U_R) - F(U_L)] on an interval containing all waves."""
    sol = solve(left, right, gamma)
    t, x0 = 0.05, 0.3
    speeds = [sol.s_left_head, sol.s_right_head]
    xa = x0 + min(speeds) * t - 0.7
    xb = x0 + max(speeds) * t + 0.9
    u_l = primitive_to_conserved(*left, gamma)
    u_r = primitive_to_conserved(*right, gamma)
    initial = (x0 - xa) * u_l + (xb - x0) * u_r
    boundary = t * (flux(*right, gamma) - flux(*left, gamma))
    expected = initial - boundary
    got = _integrate_exact(sol, xa, xb, t, x0)
    scale = np.abs(initial) + np.abs(boundary) + 1e-300
    assert np.all(np.abs(got - expected) <= 1e-11 * scale.max())
    # a plain fine-grid midpoint sum agrees too (independent of the wave bookkeeping)
    n = 200_000
    xm = xa + (np.arange(n) + 0.5) * (xb - xa) / n
    st = sol.at(xm, t, x0)
    mid = primitive_to_conserved(st["rho"], st["u"], st["p"], gamma).sum(axis=1) * (xb - xa) / n
    assert np.all(np.abs(mid - expected) <= 1e-3 * scale.max())


# --------------------------------------------------------------------------- errors
def test_vacuum_raises() -> None:
    with pytest.raises(ValueError, match="vacuum"):
        star_state(1.0, -5.0, 0.4, 1.0, 5.0, 0.4, 1.4)
    with pytest.raises(ValueError, match="vacuum"):
        sample(np.zeros(3), 0.1, 0.0, (1.0, -5.0, 0.4), (1.0, 5.0, 0.4), 1.4)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0.0, 0.0, 1.0, 0.125, 0.0, 0.1, 1.4), "density"),
        ((1.0, 0.0, 1.0, -0.125, 0.0, 0.1, 1.4), "density"),
        ((1.0, 0.0, -1.0, 0.125, 0.0, 0.1, 1.4), "pressure"),
        ((1.0, 0.0, 1.0, 0.125, 0.0, -0.1, 1.4), "pressure"),
        ((1.0, 0.0, 1.0, 0.125, 0.0, 0.1, 1.0), "gamma"),
        ((1.0, 0.0, 1.0, 0.125, 0.0, 0.1, 0.5), "gamma"),
        ((1.0, math.nan, 1.0, 0.125, 0.0, 0.1, 1.4), "finite"),
    ],
)
def test_invalid_input_raises(args, match) -> None:
    with pytest.raises(ValueError, match=match):
        star_state(*args)


def test_negative_time_raises() -> None:
    with pytest.raises(ValueError, match="time"):
        sample(np.zeros(2), -0.1, 0.0, SOD_L, SOD_R, 1.4)
