"""Tests of the 1D pancake reference solver (asph.reference.pancake1d).

The solver is checked against independent truth -- the Zel'dovich map before shell crossing
(written out again here, not imported), the strong-shock Rankine-Hugoniot conditions, the
adiabat of the never-shocked gas, the Layzer-Irvine cosmic energy equation and convergence
with resolution -- and the stored high-resolution profiles (tests/data/, made by the same
solver at n_gas = 4000) are checked both against that truth and against a fresh low-resolution
run. Everything runs in well under a minute on one core.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from asph.reference import pancake1d as pk

DATA = Path(__file__).resolve().parents[1] / "data"
OUTPUTS = (0.5, 1.0, 1.5, 3.0)
N_LOW = 400          # CI resolution (gas zones per half wave)
N_LOWER = 200        # second resolution for the convergence check
U0 = 1e-8
A_C = 1.0 / 7.0
GAMMA = 5.0 / 3.0


# ---- independent truth ------------------------------------------------------------------
def zel(q, b):
    """Zel'dovich growing mode, lambda = H0 = 1: x = q - (b/k) sin kq,
    p = a^2 dx/dt = -(1/k) a^{3/2}/a_c sin kq with a = b a_c."""
    k = 2.0 * math.pi
    a = b * A_C
    return q - (b / k) * np.sin(k * q), -(1.0 / k) * a ** 1.5 / A_C * np.sin(k * q)


def zel_zone(q, b, dq):
    """Zone-centre values of the Zel'dovich map: the solver's zone centre is the midpoint of
    its two interfaces (q -+ dq/2), which differs from x(q) by x'' dq^2/8 (~1e-6 at n = 250)."""
    xl, pl = zel(q - 0.5 * dq, b)
    xr, pr = zel(q + 0.5 * dq, b)
    return 0.5 * (xl + xr), 0.5 * (pl + pr)


def stored_path(b):
    return DATA / f"pancake1d_reference_a{b:.1f}.npz"


# ---- fixtures -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def low():
    return pk.solve(OUTPUTS, n_gas=N_LOW, n_dm_per_gas=10, u0=U0)


@pytest.fixture(scope="module")
def lower():
    return pk.solve((1.5, 3.0), n_gas=N_LOWER, n_dm_per_gas=10, u0=U0)


@pytest.fixture(scope="module")
def stored():
    return {b: pk.Profile.load(stored_path(b)) for b in OUTPUTS}


def shock_index(pr):
    """Index of the zone nearest the shock (profiles are ordered in q)."""
    return int(np.argmin(np.abs(pr.q - pr.shock_q)))


# ---- 1. Zel'dovich map before the caustic -----------------------------------------------------
# Tolerances: the time integration (Delta ln a = 0.002 leapfrog) gives ~1e-7..1e-6 lambda;
# gas pressure (u0 = 1e-8) only matters in the central 2 % of q at a = a_c. A 0.1 % error
# in the growth factor b would already give 1.6e-4 lambda, so 1e-5 is a sharp test.
@pytest.mark.parametrize("b, qmin, tol_x, tol_p", [
    (0.5, 0.0, 1e-5, 1e-5),
    (1.0, 0.02, 1e-5, 1e-4),
])
@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
def test_gas_follows_zeldovich(low, b, qmin, tol_x, tol_p):
    pr = low[b]
    xz, pz = zel_zone(pr.q, b, 0.5 / N_LOW)
    m = pr.q > qmin
    assert np.max(np.abs(pr.x - xz)[m]) < tol_x
    assert np.max(np.abs(pr.p - pz)[m]) < tol_p
    # the same comparison with a growth factor off by 0.1 % must fail (the test can fail)
    xw, _ = zel_zone(pr.q, b * 1.001, 0.5 / N_LOW)
    assert np.max(np.abs(pr.x - xw)[m]) > 5 * tol_x


@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
@pytest.mark.parametrize("b", [0.5, 1.0])
def test_dm_follows_zeldovich(low, b):
    pr = low[b]
    xz, pz = zel(pr.q_dm, b)
    assert np.all(np.diff(pr.x_dm) > 0)           # no shell crossing yet
    assert np.max(np.abs(pr.x_dm - xz)) < 3e-6     # observed 5e-7 (time-step error)
    assert np.max(np.abs(pr.p_dm - pz)) < 5e-6     # observed 1e-6
    assert np.isnan(pr.shock_x) and np.isnan(pr.dm_edge_x)


@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
def test_density_from_jacobian(low):
    """rho~/rho~bar = 1/(1 - b cos kq) at a/a_c = 0.5 (zone average over the interfaces)."""
    pr = low[0.5]
    dq = 0.5 / N_LOW
    xl, _ = zel(pr.q - dq / 2, 0.5)
    xr, _ = zel(pr.q + dq / 2, 0.5)
    assert np.allclose(pr.rho, dq / (xr - xl), rtol=1e-4)
    assert np.allclose(pr.rho, 1.0 / (1.0 - 0.5 * np.cos(2 * np.pi * pr.q)), rtol=2e-4)


# ---- 2. shocks: Rankine-Hugoniot ------------------------------------------------------------
def across_shock(pr, f, n_gas):
    """Value of field f extrapolated to the shock from each side: straight-line fit in q to
    the zones 2.5..9.5 zone widths behind (post) and ahead of (pre) the shock, so that
    neither the ~3-zone-wide viscous transition nor the post-shock gradients bias it."""
    dq = 0.5 / n_gas
    d = (pr.q - pr.shock_q) / dq
    vals = []
    for m in ((d < -2.5) & (d > -9.5), (d > 2.5) & (d < 9.5)):
        assert m.sum() >= 5
        vals.append(np.polyval(np.polyfit(pr.q[m], getattr(pr, f)[m], 1), pr.shock_q))
    return vals                                   # [post, pre]


def check_jump(pr, n_gas, tol_u, tol_rho):
    u_post, u_pre = across_shock(pr, "u", n_gas)
    p_post, p_pre = across_shock(pr, "p", n_gas)
    r_post, r_pre = across_shock(pr, "rho", n_gas)
    # strong shock (pre-shock pressure negligible): u~_post - u~_pre = (1/2)(Delta p)^2
    assert u_pre < 1e-5 * u_post
    assert u_post == pytest.approx(0.5 * (p_post - p_pre) ** 2, rel=tol_u)
    # compression ratio (gamma+1)/(gamma-1) = 4
    assert r_post / r_pre == pytest.approx((GAMMA + 1) / (GAMMA - 1), rel=tol_rho)


@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
@pytest.mark.parametrize("b", [1.5, 3.0])
def test_strong_shock_jump_conditions(low, b):
    """Rankine-Hugoniot at n = 400: observed within 0.4 % (energy) and 0.8 % (density);
    tolerances 1 % and 2 %. Without the extrapolation (reading the zone 4 widths behind
    the shock) the post-shock gradient alone would give ~4 % at this resolution."""
    check_jump(low[b], N_LOW, 0.01, 0.02)


@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
@pytest.mark.parametrize("b", [1.5, 3.0])
def test_unshocked_gas_stays_on_its_adiabat(low, b):
    """Outside the shock the gas is never shocked: u~ = u0 (rho~/rho~bar)^{2/3} exactly in
    the tilde variables (the limited viscosity must not pre-heat it; 1 % tolerance)."""
    pr = low[b]
    m = pr.q > pr.shock_q + 5 * (0.5 / N_LOW)
    assert m.sum() > 0.9 * (0.5 - pr.shock_q) * 2 * N_LOW - 10     # all but a few zones
    assert np.allclose(pr.u[m], U0 * pr.rho[m] ** (2.0 / 3.0), rtol=1e-2)


@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
@pytest.mark.parametrize("b, qmin, tol", [(0.5, 0.0, 1e-3), (1.0, 0.02, 5e-3), (1.0, 0.0, 0.03)])
def test_no_preheating_before_the_caustic(low, b, qmin, tol):
    """Before a_c the whole flow is smooth and adiabatic: u~ = u0 (rho~/rho~bar)^{2/3}.
    Observed at n = 400: 3e-5 (a/a_c = 0.5), 1.7e-3 (a_c, q > 0.02), 1.7 % (a_c, all q: the
    centre is about to shock). The plain VNR viscosity (limiter=False) fails this by a
    factor > 10 (next test), i.e. the check is sharp."""
    pr = low[b]
    m = pr.q > qmin
    assert np.max(np.abs(pr.u[m] / (U0 * pr.rho[m] ** (2.0 / 3.0)) - 1.0)) < tol


def test_plain_vnr_viscosity_preheats():
    """Negative control for the adiabat checks: without the limiter Q acts in the smooth
    converging infall and heats the cold gas well above its adiabat by a/a_c = 1."""
    pr = pk.solve([1.0], n_gas=200, limiter=False)[1.0]
    m = pr.q > 0.02
    assert np.max(pr.u[m] / (U0 * pr.rho[m] ** (2.0 / 3.0)) - 1.0) > 1.0


# ---- 3. Layzer-Irvine -----------------------------------------------------------------------
@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
@pytest.mark.parametrize("b", OUTPUTS)
def test_layzer_irvine(low, b):
    """|C(a)|/(a|W|) (PHYSICS.md 8.1) stays below 1e-4 (observed ~1e-5 at n = 400)."""
    pr = low[b]
    assert pr.meta["layzer_irvine_rel"] < 1e-4
    # the terms themselves are not small: W ~ -1.5 K in linear theory
    if b <= 1.0:
        assert pr.meta["W"] / pr.meta["K"] == pytest.approx(-1.5, rel=0.05 if b < 1 else 0.3)


def test_layzer_irvine_detects_wrong_dynamics(monkeypatch):
    """Negative control: a 0.2 % error in the gravity kick factor (dynamics only; the energy
    diagnostics are untouched) must show up in the Layzer-Irvine residual far above 1e-4."""
    good = pk._kick_grav
    monkeypatch.setattr(pk, "_kick_grav", lambda t1, t2: 1.002 * good(t1, t2))
    pr = pk.solve([1.0], n_gas=100)[1.0]
    assert pr.meta["layzer_irvine_rel"] > 1e-3


# ---- 4. convergence with resolution ---------------------------------------------------------
@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
@pytest.mark.parametrize("b", [1.5, 3.0])
def test_shock_position_converges(low, lower, stored, b):
    """The shock position converges at first order (PHYSICS-doc table: error halves per
    doubling of n_gas); at n = 400 it is observed ~1.5 post-shock zone widths from the
    n = 4000 value. Tolerance: 3 zone widths in x (a zone is dq/rho wide, dq = 0.5/n) and
    2 zones in q (the shocked mass converges much faster than the shock position, and not
    monotonically at this level: its error is ~1e-4 at n = 200 and 400)."""
    ref = stored[b]
    e_lo = abs(lower[b].shock_x - ref.shock_x)
    e_hi = abs(low[b].shock_x - ref.shock_x)
    assert e_hi < e_lo
    rho_post = across_shock(low[b], "rho", N_LOW)[0]
    assert e_hi < 3 * (0.5 / N_LOW) / rho_post
    assert abs(low[b].shock_q - ref.shock_q) < 2 * 0.5 / N_LOW


# ---- 5. against the stored high-resolution profiles ------------------------------------------
@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
@pytest.mark.parametrize("b", OUTPUTS)
def test_low_resolution_matches_stored(low, stored, b):
    """n = 400 against the stored n = 4000 profile, in Lagrangian coordinate.

    The gas that was shocked first (q < ~0.05 at any later time) keeps the entropy the
    shock gave it while it was still weak and only a few zones wide; this converges at first
    order, so at n = 400 rho and T there are off by up to ~25 % (in opposite directions:
    the pressure agrees to ~3 %). Observed: rho and T within 3.8 % for q >= 0.05 and 1.9 %
    for q >= 0.1, pressure within 3.5 % for q >= 0.01. Tolerances 5 %, 2.5 %, 5 %.
    Shock neighbourhood (5 low-res zones) excluded: its position differs by ~1 zone."""
    pr, ref = low[b], stored[b]
    assert ref.meta["n_gas"] == 4000
    q = np.linspace(0.01, 0.49, 300)
    if np.isfinite(ref.shock_q):
        q = q[np.abs(q - ref.shock_q) > 5 * 0.5 / N_LOW]

    def rel(f, qq):
        return pk.interpolate_at_q(pr, qq, f) / pk.interpolate_at_q(ref, qq, f) - 1.0

    for qmin, tol in ((0.05, 0.05), (0.1, 0.025)):
        for f in ("rho", "T"):
            assert np.max(np.abs(rel(f, q[q >= qmin]))) < tol, (f, qmin)
    pres = (1 + rel("rho", q)) * (1 + rel("T", q)) - 1.0
    assert np.max(np.abs(pres)) < 0.05
    # positions: before the shock 1 % or 1e-6 lambda (the central x ~ 1e-5 at a = a_c is
    # pressure-set); after it, x(q) = int dq/rho integrates the first-order volume error of
    # the inner shocked gas, whose maximum is the shock-position error: allow 3 zone widths
    dx = np.abs(pk.interpolate_at_q(pr, q, "x") - pk.interpolate_at_q(ref, q, "x"))
    if np.isfinite(ref.shock_q):
        assert np.max(dx) < 3 * (0.5 / N_LOW) / across_shock(pr, "rho", N_LOW)[0]
    else:
        assert np.all(dx < 0.01 * pk.interpolate_at_q(ref, q, "x") + 1e-6)
    dp = pk.interpolate_at_q(pr, q, "p") - pk.interpolate_at_q(ref, q, "p")
    assert np.max(np.abs(dp)) < 2e-3      # post-shock p ~ -6e-3, pre-shock ~ -0.1
    if np.isfinite(ref.shock_q):
        assert pr.T.max() == pytest.approx(ref.T.max(), rel=0.02)
        # the DM edge is set by the DM alone (4000 vs 40000 sheets): within 1 %
        assert pr.dm_edge_x == pytest.approx(ref.dm_edge_x, rel=0.01)
        assert pr.dm_edge_q == pytest.approx(ref.dm_edge_q, abs=2e-3)


@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
@pytest.mark.parametrize("b", [1.5, 3.0])
def test_dm_phase_space_matches_stored(low, stored, b):
    """DM x(q) and p(q) (single valued in q even where multi-streamed) vs the stored run.

    In the half-wave representation a sheet crossing x = 0 is mirrored (p -> -p), so p(q)
    jumps by 2|p| where x(q) touches 0: sheets within 2e-3 of the plane are left out of the
    p comparison. Observed max differences 8e-5 (x) and 1e-3 (p); tolerances 5e-4, 3e-3."""
    pr, ref = low[b], stored[b]
    m = (ref.q_dm > 0.005) & (ref.q_dm < 0.495)
    q = ref.q_dm[m]
    dx = pk.interpolate_at_q(pr, q, "x_dm") - ref.x_dm[m]
    assert np.max(np.abs(dx)) < 5e-4
    far = ref.x_dm[m] > 2e-3
    dp = pk.interpolate_at_q(pr, q[far], "p_dm") - ref.p_dm[m][far]
    assert np.max(np.abs(dp)) < 3e-3


# ---- 6. the stored files ----------------------------------------------------------------------
@pytest.mark.parametrize("b", OUTPUTS)
def test_stored_file_header(stored, b):
    ref = stored[b]
    assert ref.meta["command"] == "python -m asph.reference.pancake1d --n-gas 4000 --out tests/data/"
    assert ref.a_over_ac == pytest.approx(b, rel=1e-12)
    assert ref.meta["u0"] == U0 and ref.meta["n_dm"] == 40000
    assert np.all(np.diff(ref.q) > 0) and np.all(np.diff(ref.x) > 0)
    with np.load(stored_path(b)) as f:
        assert str(f["command"]) == ref.meta["command"]


def test_stored_files_small():
    total = sum(os.path.getsize(stored_path(b)) for b in OUTPUTS)
    assert total < 300_000


@pytest.mark.parametrize("b, qmin", [(0.5, 0.0), (1.0, 0.02)])
def test_stored_profiles_follow_zeldovich(stored, b, qmin):
    ref = stored[b]
    xz, pz = zel_zone(ref.q, b, 0.5 / ref.meta["n_gas"])
    m = ref.q > qmin
    assert np.max(np.abs(ref.x - xz)[m]) < 3e-6
    xd, pd = zel(ref.q_dm, b)
    assert np.max(np.abs(ref.x_dm - xd)) < 3e-6 and np.max(np.abs(ref.p_dm - pd)) < 3e-6


def test_stored_agrees_with_physics_md_numbers(stored):
    """PHYSICS.md 6.4 (independent prototype, n = 4000, a/a_c = 1.5)."""
    ref = stored[1.5]
    assert ref.shock_x == pytest.approx(0.0197, abs=2e-4)
    assert ref.shocked_fraction == pytest.approx(0.516, abs=0.003)
    assert ref.T.max() == pytest.approx(3.56e-3, rel=0.01)
    assert ref.dm_edge_x == pytest.approx(0.0285, abs=3e-4)
    assert ref.dm_edge_q == pytest.approx(0.266, abs=2e-3)
    for x, rho, T in ((1e-3, 33.3, 5.79e-4), (1e-2, 6.42, 2.45e-3), (5e-2, 0.761, 5.6e-9),
                      (0.2, 0.490, 4.1e-9)):
        assert np.interp(x, ref.x, ref.rho) == pytest.approx(rho, rel=0.01)
        assert np.interp(x, ref.x, ref.T) == pytest.approx(T, rel=0.03)


@pytest.mark.parametrize("b", [1.5, 3.0])
def test_stored_jump_condition_and_energy(stored, b):
    """n = 4000: observed 0.1 % (energy) and 0.6 % (density); tolerances 0.5 % and 1.5 %."""
    ref = stored[b]
    check_jump(ref, ref.meta["n_gas"], 0.005, 0.015)
    assert ref.meta["layzer_irvine_rel"] < 1e-5


# ---- 7. API -----------------------------------------------------------------------------------
@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
def test_save_load_roundtrip(low, tmp_path):
    pr = low[1.5]
    path = tmp_path / "p.npz"
    pr.save(path)
    back = pk.Profile.load(path)
    for f in ("q", "x", "rho", "T", "p", "u", "x_dm", "p_dm", "q_dm"):
        np.testing.assert_array_equal(getattr(back, f), getattr(pr, f))
    assert back.shock_x == pr.shock_x and back.a == pr.a
    assert back.meta["n_gas"] == N_LOW


@pytest.mark.slow   # uses the low-resolution reference solutions (~25 s and ~10 s to solve)
def test_interpolate_at_q_symmetry(low):
    pr = low[1.5]
    q = np.array([0.05, 0.2, 0.3])
    for f, sgn in (("rho", 1), ("T", 1), ("x", -1), ("p", -1), ("x_dm", -1)):
        v = pk.interpolate_at_q(pr, q, f)
        np.testing.assert_allclose(pk.interpolate_at_q(pr, -q, f), sgn * v)
        np.testing.assert_allclose(pk.interpolate_at_q(pr, q + 1.0, f), v)
    np.testing.assert_allclose(pk.interpolate_at_q(pr, pr.q[10:20], "T"), pr.T[10:20])
    with pytest.raises(KeyError):
        pk.interpolate_at_q(pr, q, "nonsense")


def test_command_line_writes_files(tmp_path):
    argv = ["--n-gas", "40", "--a-out", "0.5", "1.5", "--out", str(tmp_path), "--quiet"]
    assert pk.main(argv) == 0
    for b in (0.5, 1.5):
        pr = pk.Profile.load(tmp_path / f"pancake1d_reference_a{b:.1f}.npz")
        assert pr.meta["command"] == "python -m asph.reference.pancake1d " + " ".join(argv)
        assert pr.meta["n_gas"] == 40 and pr.a_over_ac == pytest.approx(b)
    assert pk.REGEN_COMMAND == "python -m asph.reference.pancake1d --n-gas 4000 --out tests/data/"


def test_solve_rejects_outputs_before_start():
    with pytest.raises(ValueError):
        pk.solve([0.1], n_gas=50)
