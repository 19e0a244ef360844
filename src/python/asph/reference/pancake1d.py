"""High-resolution 1D reference solution of the cosmological (Zel'dovich) pancake.

An independent solver (pure, vectorised numpy; it shares no code with the SPH engine and
never imports it) for the test problem of Shapiro, Martel, Villumsen & Owen (1996),
PHYSICS.md sections 5.1-5.3 and 6:

* Einstein-de Sitter, Omega_DM = Omega_b = 0.5, a_i = 1/28, a_c = 1/7, gamma = 5/3, code units
  lambda = 1, H0 = 1, 4 pi G = 3/2, mean total comoving density 1;
* comoving "tilde" variables x, p = a^2 dx/dt, rho~, u~, P~ = (gamma-1) rho~ u~, and the
  superconformal time tau = -2 a^{-1/2}, in which the gas equations are exactly Newtonian and
  gravity enters only as ``a(tau) * g~``;
* half wave [0, lambda/2], reflecting symmetry planes at x = 0 and x = lambda/2.

Numerical method (PHYSICS.md 6.3; a staggered scheme, *not* a Godunov scheme):

Gas
    Staggered Lagrangian mesh in mass coordinate: ``n_gas`` equal-mass zones between
    interfaces ``X_j`` (j = 0..n_gas) carrying the momenta ``P_j``; zone specific internal
    energies ``u_i``. Interface acceleration ``-(Pi_{i} - Pi_{i-1})/dm + a g~(X_j)`` with
    ``Pi = P~ + Q``. Q is the von Neumann-Richtmyer viscosity
    ``Q = rho~ (c2 dp^2 + c1 c~ |dp|)`` (c2 = 2, c1 = 0.5) for compressing zones
    (``dp = P_{i+1} - P_i < 0``), multiplied by ``(1 - psi)`` where psi is Christensen's
    (1990) monotonic limiter of the ratios of neighbouring velocity jumps, so that Q vanishes
    in the smooth Zel'dovich infall (no spurious pre-heating of the cold gas) and is at full
    strength in the shock (``limiter=False`` gives the plain VNR viscosity of PHYSICS.md
    6.3). Time integration: kick-drift-kick; the energy equation
    ``du~ = -(1/2)(Pi^n + Pi^{n+1}) dV`` uses the time-centred pressure, whose implicit
    dependence on ``u~^{n+1}`` is solved in closed form (the converged limit of the usual
    predictor-corrector), so kinetic + internal energy are conserved to round-off by the
    hydro part. Q^{n+1} uses the half-step momenta (standard VNR lag).

Gravity
    Exact plane-parallel sheet gravity: for a configuration symmetric about x = 0,
    ``g~(x) = -4 pi G [M(0 -> x) - x]`` with M the gas + DM comoving mass in (0, x).
    The gas mass below an interface is exactly ``j dm`` (zones never cross); DM mass below x
    from the sorted DM positions (a sheet counts half of itself at its own position); gas
    mass below a DM sheet by linear interpolation inside the gas zone that contains it.

Dark matter
    ``n_dm_per_gas * n_gas`` equal-mass sheets, leapfrog (KDK) with the same a(tau) kick
    factors; a sheet that crosses a symmetry plane is mirrored (x -> -x or 1 - x, p -> -p).

Time stepping (multi-rate KDK, "impulse" splitting)
    The outer step (Delta ln a <= ``dlna_max``, Delta tau <= ``c_dyn``/sqrt(1.5 a rho_max),
    output times hit exactly) applies the gravity on the DM as two half kicks; in between,
    the DM drifts and the gas is sub-cycled with its own KDK steps (Courant:
    Delta tau = ``cfl`` min dx/(c~ + 2|dp|)) under pressure, viscosity and a "fast" gravity
    ``-4 pi G a [j dm + M0_j + rho_d,j (X_j - X0_j) - X_j]`` in which the DM mass below the
    interface is linearised about its value M0_j at the start of the outer step (rho_d,j =
    local DM density from the 20 nearest sheets). The exact remainder (true DM mass at the
    end of the step minus its linearisation) is applied to the gas as a "slow" half kick
    at the end of the outer step (it is zero at the start by construction). The total force
    is exact at every kick; only the gas pays for the tiny Courant steps of the dense core.

Known limitation (PHYSICS.md 6.3): the central ~1.8 % of the gas mass (|x| < ~1.2e-6 lambda)
is a never-shocked, pressure-supported core whose density (7.7e3 x mean for u0 = 1e-8,
converged in n_gas) scales as u0^-0.6; and the gas shocked first (q < ~0.05) converges only
at first order in 1/n_gas. Exclude |x| < 1e-3 lambda from quantitative comparisons with
particle codes or compare in Lagrangian coordinate q. See docs/reference-pancake1d.md.

Command line (regenerates the stored reference profiles)::

    python -m asph.reference.pancake1d --n-gas 4000 --out tests/data/
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shlex
import sys
import time
from dataclasses import dataclass, field
from typing import Dict, Iterable, Optional, Sequence

import numpy as np

__all__ = [
    "GAMMA", "FOUR_PI_G", "A_INIT", "A_CROSS", "OMEGA_B", "REGEN_COMMAND",
    "Profile", "solve", "interpolate_at_q", "zeldovich", "subsample", "find_shock",
    "dm_multistream_edge", "shock_jump", "summary", "main",
]

# --- physical set-up (PHYSICS.md 1.6, 5.1) ------------------------------------------------
GAMMA = 5.0 / 3.0
FOUR_PI_G = 1.5          # 4 pi G rho~bar_tot = 3/2 H0^2 with rho~bar_tot = 1
A_INIT = 1.0 / 28.0      # a_i
A_CROSS = 1.0 / 7.0      # a_c (caustic)
OMEGA_B = 0.5            # gas fraction; the DM has the rest
LAMBDA = 1.0             # pancake wavelength (code length unit)
K_WAVE = 2.0 * math.pi / LAMBDA
HALF = 0.5 * LAMBDA      # computational domain [0, lambda/2]
RHO_GAS_MEAN = OMEGA_B   # comoving mean gas density (rho~bar_tot = 1)

REGEN_COMMAND = "python -m asph.reference.pancake1d --n-gas 4000 --out tests/data/"
FILE_PATTERN = "pancake1d_reference_a{:.1f}.npz"
FORMAT_VERSION = 1


# --- background (EdS, H0 = 1) ---------------------------------------------------------------
def tau_of_a(a):
    """Superconformal time, H0 tau = -2 a^{-1/2}."""
    return -2.0 / np.sqrt(a)


def a_of_tau(tau):
    return 4.0 / (tau * tau)


def _kick_grav(t1, t2):
    """int_{t1}^{t2} a(tau) dtau = 4 (1/t1 - 1/t2)  (= 2 (a2^1/2 - a1^1/2))."""
    return 4.0 * (1.0 / t1 - 1.0 / t2)


def zeldovich(q, a_over_ac):
    """Zel'dovich growing mode (PHYSICS.md 5.2): returns (x, p) at b = a/a_c.

    x = q - (b/k) sin(kq),   p = a^2 dx/dt = -(1/k) a^{3/2}/a_c sin(kq)   (H0 = lambda = 1).
    """
    q = np.asarray(q, dtype=float)
    b = float(a_over_ac)
    a = b * A_CROSS
    s = np.sin(K_WAVE * q)
    return q - (b / K_WAVE) * s, -(a ** 1.5 / A_CROSS) / K_WAVE * s


# --- the profile container -------------------------------------------------------------------
_GAS_FIELDS = ("q", "x", "rho", "T", "p", "u")
_DM_FIELDS = ("x_dm", "p_dm", "q_dm")
_ODD_FIELDS = {"x", "p", "x_dm", "p_dm"}   # change sign under q -> -q


@dataclass
class Profile:
    """Reference state at one output time (half wave, 0 <= q <= lambda/2).

    Gas arrays are over zones (ordered in q): ``q`` Lagrangian coordinate of the zone centre
    (lambda units), ``x`` comoving position of the zone centre, ``rho`` comoving gas density
    over the mean gas density, ``T`` = T_code = P~/rho~ = (gamma-1) u~ ((H0 lambda)^2),
    ``p`` = a^2 dx/dt at the zone centre (mean of its two interfaces), ``u`` = u~.
    DM sheets (ordered in q): ``x_dm``, ``p_dm``, ``q_dm``. Scalars: ``a`` (scale factor),
    ``a_over_ac``, ``shock_x`` / ``shock_q`` (midpoint of the velocity jump; NaN before the
    shock forms), ``dm_edge_x`` / ``dm_edge_q`` (outer edge of the DM multi-stream region;
    NaN before shell crossing). ``meta`` holds run parameters and diagnostics (Layzer-Irvine
    residual, energies, run time, regeneration command, ...).
    """

    a: float
    q: np.ndarray
    x: np.ndarray
    rho: np.ndarray
    T: np.ndarray
    p: np.ndarray
    u: np.ndarray
    x_dm: np.ndarray
    p_dm: np.ndarray
    q_dm: np.ndarray
    shock_x: float = float("nan")
    shock_q: float = float("nan")
    dm_edge_x: float = float("nan")
    dm_edge_q: float = float("nan")
    meta: dict = field(default_factory=dict)

    @property
    def a_over_ac(self) -> float:
        return self.a / A_CROSS

    @property
    def shocked_fraction(self) -> float:
        """Fraction of all gas inside the two shocks (= 2 shock_q / lambda)."""
        return 2.0 * self.shock_q / LAMBDA

    def save(self, path) -> None:
        """Write an ``.npz`` file (full float64 precision; meta as a JSON string)."""
        arrays = {f: np.asarray(getattr(self, f), dtype=np.float64)
                  for f in _GAS_FIELDS + _DM_FIELDS}
        scalars = {s: np.float64(getattr(self, s))
                   for s in ("a", "shock_x", "shock_q", "dm_edge_x", "dm_edge_q")}
        meta = dict(self.meta)
        meta.setdefault("format_version", FORMAT_VERSION)
        meta.setdefault("command", "")          # set by the command line (REGEN_COMMAND)
        np.savez_compressed(path, **arrays, **scalars,
                            command=np.str_(meta["command"]),
                            meta=np.str_(json.dumps(meta, sort_keys=True, default=float)))

    @classmethod
    def load(cls, path) -> "Profile":
        with np.load(path, allow_pickle=False) as f:
            kw = {k: np.array(f[k], dtype=np.float64) for k in _GAS_FIELDS + _DM_FIELDS}
            for s in ("a", "shock_x", "shock_q", "dm_edge_x", "dm_edge_q"):
                kw[s] = float(f[s])
            meta = json.loads(str(f["meta"])) if "meta" in f.files else {}
        return cls(meta=meta, **kw)


def interpolate_at_q(profile: Profile, q, field: str) -> np.ndarray:
    """Value of ``field`` of ``profile`` at Lagrangian coordinates ``q`` (lambda units).

    ``q`` may be anywhere on the real line: the solution is periodic (period lambda) and
    mirror symmetric about q = 0, so q is folded into [0, lambda/2]; odd fields
    (x, p, x_dm, p_dm) change sign for negative folded q (x is returned as the position
    about the same symmetry plane, i.e. x(-q) = -x(q)). Gas fields interpolate linearly in q
    between zone centres (constant extrapolation between the last centre and the boundary
    for even fields, zero at the symmetry planes for odd ones); DM fields (``x_dm``,
    ``p_dm``) interpolate in ``q_dm``.
    """
    q = np.asarray(q, dtype=float)
    qf = np.mod(q + HALF, LAMBDA) - HALF            # [-1/2, 1/2)
    sign = np.where(qf < 0.0, -1.0, 1.0)
    qa = np.abs(qf)
    if field in _DM_FIELDS:
        if field == "q_dm":
            return qf
        qs, vals = profile.q_dm, getattr(profile, field)
    elif field in _GAS_FIELDS:
        if field == "q":
            return qf
        qs, vals = profile.q, getattr(profile, field)
    else:
        raise KeyError(f"unknown field {field!r}")
    odd = field in _ODD_FIELDS
    if odd:
        # odd about q = 0 and about q = 1/2 (x -> 1 - x, i.e. x - 1/2 odd; p odd)
        if field.startswith("x"):
            qs = np.concatenate(([0.0], qs, [HALF]))
            vals = np.concatenate(([0.0], vals, [HALF]))
        else:
            qs = np.concatenate(([0.0], qs, [HALF]))
            vals = np.concatenate(([0.0], vals, [0.0]))
    out = np.interp(qa, qs, vals)
    return sign * out if odd else out


# --- diagnostics on states --------------------------------------------------------------------
def find_shock(X, P, u, dm, m=4, rho_gas_mean=RHO_GAS_MEAN):
    """Shock at the midpoint of the velocity jump, from interface positions/momenta.

    The shock zone is the most strongly compressed zone (most negative P_{i+1} - P_i) among
    those at which the entropy u~/rho~^{2/3} jumps by more than a factor 10 across +-m zones;
    the velocity jump is taken between the interfaces m zones behind and ahead of it, and the
    position where P crosses the mean of these two values is found by linear interpolation
    (in x and in q). Returns (x_s, q_s, p_pre, p_post, i_zone) with NaNs if there is no shock.
    """
    n = u.size
    dX = np.diff(X)
    rho = dm / dX
    s = u / rho ** (2.0 / 3.0)
    dP = np.diff(P)
    cand = np.argsort(dP)[:8]               # most compressive zones first
    for i in cand:
        lo, hi = i - m, i + m
        if lo < 0 or hi >= n or dP[i] >= 0.0:
            continue
        if s[lo] < 10.0 * s[hi]:
            continue
        p_post, p_pre = P[lo], P[hi + 1]
        mid = 0.5 * (p_pre + p_post)
        j = np.arange(lo, hi + 1)
        # P decreases outward across the shock: first interface with P <= mid
        k = j[np.nonzero(P[j + 1] <= mid)[0][0]]
        f = (P[k] - mid) / (P[k] - P[k + 1])
        xs = X[k] + f * (X[k + 1] - X[k])
        qs = (k + f) * dm / rho_gas_mean
        return float(xs), float(qs), float(p_pre), float(p_post), int(i)
    nan = float("nan")
    return nan, nan, nan, nan, -1


def shock_jump(profile: "Profile", n_gas: Optional[int] = None, near: float = 2.5,
               far: float = 9.5) -> dict:
    """Post- and pre-shock values extrapolated to the shock.

    The zones with ``near < |q - shock_q|/dq < far`` on each side (dq = zone mass width in
    q) are fitted by straight lines in q, evaluated at ``shock_q``. Returns u_post, p_post,
    p_pre, rho_post, rho_pre and the strong-shock predictions u_jump = (1/2)(p_post - p_pre)^2
    and the compression ratio (gamma+1)/(gamma-1) = 4.
    """
    n = int(n_gas or profile.meta.get("n_gas") or profile.q.size)
    dq = HALF / n
    qs = profile.shock_q
    out = {}
    if not np.isfinite(qs):
        return out
    d = (profile.q - qs) / dq
    for side, m in (("post", (d < -near) & (d > -far)), ("pre", (d > near) & (d < far))):
        for f in ("u", "p", "rho"):
            c = np.polyfit(profile.q[m], getattr(profile, f)[m], 1)
            out[f"{f}_{side}"] = float(np.polyval(c, qs))
    out["u_jump"] = 0.5 * (out["p_post"] - out["p_pre"]) ** 2
    out["compression"] = out["rho_post"] / out["rho_pre"]
    return out


def dm_multistream_edge(x_dm_by_q, q_dm):
    """Outer edge of the DM multi-stream region from x(q) of the sheets ordered in q.

    Returns (x_edge, q_edge): x_edge is the outermost fold (the largest running maximum of x
    reached before a later sheet is overtaken), q_edge the Lagrangian coordinate of the last
    overtaken sheet. NaN if no two sheets have crossed.
    """
    x = np.asarray(x_dm_by_q)
    cm = np.maximum.accumulate(x)
    crossed = np.nonzero(x[1:] < cm[:-1])[0]
    if crossed.size == 0:
        return float("nan"), float("nan")
    k = crossed[-1] + 1
    return float(cm[k - 1]), float(q_dm[k])


# --- the solver ---------------------------------------------------------------------------------
class _Pancake:
    """State and integrator (internal). Units: lambda = H0 = 1, 4 pi G = 3/2."""

    def __init__(self, n_gas, n_dm, u0, a_start, cfl, dlna_max, c_dyn, c1, c2, limiter, omega_b=OMEGA_B):
        self.n = n = int(n_gas)
        self.nd = nd = int(n_dm)
        if n < 8 or nd < 8:
            raise ValueError("need at least 8 gas zones and 8 DM sheets")
        self.u0 = float(u0)
        self.cfl, self.dlna_max, self.c_dyn = float(cfl), float(dlna_max), float(c_dyn)
        self.c1, self.c2, self.limiter = float(c1), float(c2), bool(limiter)
        self.rho_gas = float(omega_b)                         # mean gas density (gas fraction)
        self.dm = self.rho_gas * HALF / n                     # gas zone mass
        self.md = (1.0 - self.rho_gas) * HALF / nd            # DM sheet mass
        self.jdm = np.arange(1, n) * self.dm                  # gas mass below interior interfaces
        b = a_start / A_CROSS
        self.tau = float(tau_of_a(a_start))
        qi = np.arange(n + 1) * (HALF / n)
        self.X, self.P = zeldovich(qi, b)
        self.X[0], self.X[-1], self.P[0], self.P[-1] = 0.0, HALF, 0.0, 0.0
        rho_rel = self.dm / np.diff(self.X) / self.rho_gas
        self.u = self.u0 * rho_rel ** (2.0 / 3.0)             # isentropic (PHYSICS.md 5.3)
        qd = (np.arange(nd) + 0.5) * (HALF / nd)
        self.xd, self.pd = zeldovich(qd, b)
        self.qd = qd
        self.n_sub = 0
        self.n_outer = 0
        self._sort_dm()
        self._dm_forces()
        self._set_reference()
        self._gas_forces_init()
        self.hist = []                                        # (a, K, U, W) per outer step
        self._record()

    # ---------------- gravity pieces ----------------
    def _sort_dm(self):
        order = np.argsort(self.xd, kind="stable")           # nearly sorted: cheap
        self.xd, self.pd, self.qd = self.xd[order], self.pd[order], self.qd[order]

    def _dm_forces(self):
        """Exact gravity on the DM sheets and DM counts below the gas interfaces
        (sorted DM arrays, current X)."""
        X, xd = self.X, self.xd
        # gas mass below each DM sheet: zone index from the DM count below each interface
        nb = np.searchsorted(xd, X, side="left")              # DM sheets below X_j
        nb[0], nb[-1] = 0, self.nd
        zone = np.repeat(np.arange(self.n), np.diff(nb))
        frac = (xd - X[zone]) / (X[zone + 1] - X[zone])
        self.mgas_dm = self.dm * (zone + frac)
        mdm_dm = (np.arange(self.nd) + 0.5) * self.md
        self.g_dm = -FOUR_PI_G * (self.mgas_dm + mdm_dm - xd)
        self.nb = nb

    def _set_reference(self):
        """Linearise the DM mass below each gas interface about the current state,
        M_dm(X) ~ M0 + rho_d (X - X0), and give that part of the DM gravity to the gas
        sub-cycle ("fast" force). Then the fast force equals the full gravity at the start
        of each outer step and the impulses of the slow remainder are tiny; otherwise the
        large, nearly cancelling gas-only and DM terms near x = 1/2 (each ~0.375) make the
        interfaces swing within an outer step against the fixed wall at x = 1/2."""
        xs, md = self.xd, self.md
        K = min(10, self.nd // 2)                    # 2K sheets around each interface
        ext = np.concatenate((-xs[K - 1::-1], xs, LAMBDA - xs[:-K - 1:-1]))   # mirrored ends
        r = self.nb[1:-1]
        rho_d = 2 * K * md / np.maximum(ext[r + 2 * K] - ext[r], 1e-300)
        rho_d = np.minimum(rho_d, 1e12)              # any value is exact; keep it finite
        self.X0 = self.X[1:-1].copy()
        self.M0 = md * r
        self.rho_d = rho_d
        self.C0 = self.jdm + self.M0 - rho_d * self.X0
        self.rdm1 = rho_d - 1.0                      # (rho_d - rho~bar_tot), rho~bar_tot = 1

    def _fast_gravity(self):
        return -FOUR_PI_G * (self.C0 + self.rdm1 * self.X[1:-1])

    def _slow_gravity(self):
        """Remainder of the gas gravity: exact DM mass minus its linearisation."""
        return -FOUR_PI_G * (self.md * self.nb[1:-1] - self.M0
                             - self.rho_d * (self.X[1:-1] - self.X0))

    def _potential_energy_integral(self):
        """int_0^{1/2} g~^2 dx for the exact piecewise-linear field (gas zones uniform)."""
        X, xd, nb = self.X, self.xd, self.nb
        y = np.concatenate((X, xd))
        mg = np.concatenate((np.arange(self.n + 1) * self.dm, self.mgas_dm))
        ndm_right = np.concatenate((np.searchsorted(xd, X, side="right"),
                                    np.arange(1, self.nd + 1)))
        o = np.argsort(y, kind="stable")
        y, mg, nr = y[o], mg[o], ndm_right[o]
        # enforce monotone DM count (ties)
        nr = np.maximum.accumulate(nr)
        md_seg = nr[:-1] * self.md
        gl = -FOUR_PI_G * (mg[:-1] + md_seg - y[:-1])
        gr = -FOUR_PI_G * (mg[1:] + md_seg - y[1:])
        return float(np.sum(np.diff(y) * (gl * gl + gl * gr + gr * gr)) / 3.0)

    def energies(self):
        """K, U, W (proper, per unit area, half wave) as in PHYSICS.md 8.1."""
        a = a_of_tau(self.tau)
        K = 0.5 * (self.dm * np.dot(self.P, self.P) + self.md * np.dot(self.pd, self.pd)) / a**2
        U = self.dm * np.sum(self.u) / a**2
        # W = (1/2) int (rho - rhobar) phi~/a = -(1/(2 4 pi G a)) int g~^2 (zero-mean potential)
        W = -self._potential_energy_integral() / (2.0 * FOUR_PI_G * a)
        return K, U, W

    def _record(self):
        K, U, W = self.energies()
        self.hist.append((a_of_tau(self.tau), K, U, W))

    # ---------------- gas hydro ----------------
    def _viscosity(self, rho, dP, c):
        comp = dP < 0.0
        Q = np.zeros_like(dP)
        if not comp.any():
            return Q
        dPc = dP[comp]
        qfull = rho[comp] * (self.c2 * dPc * dPc - self.c1 * c[comp] * dPc)
        if self.limiter:
            # Christensen monotonic limiter; mirror symmetry at both ends -> equal neighbours
            left = np.concatenate((dP[:1], dP[:-1]))[comp]
            right = np.concatenate((dP[1:], dP[-1:]))[comp]
            rl, rr = left / dPc, right / dPc
            psi = np.minimum(np.minimum(0.5 * (rl + rr), 2.0 * rl),
                             np.minimum(2.0 * rr, 1.0))
            np.clip(psi, 0.0, 1.0, out=psi)
            qfull *= 1.0 - psi
        Q[comp] = qfull
        return Q

    def _gas_forces_init(self):
        V = np.diff(self.X) / self.dm
        self.Pr = (GAMMA - 1.0) * self.u / V
        self.Q = np.zeros(self.n)
        self.Pi = self.Pr + self.Q
        self.H = -np.diff(self.Pi) / self.dm
        self.G = self._fast_gravity()

    def _gas_dt(self):
        dX = np.diff(self.X)
        dP = np.abs(np.diff(self.P))
        c = np.sqrt(GAMMA * (GAMMA - 1.0) * self.u)
        return self.cfl * float(np.min(dX / (c + 2.0 * dP + 1e-300)))

    def _gas_advance(self, t1, t2):
        """Sub-cycle the gas (hydro + gas-only gravity) from tau = t1 to t2."""
        X, P = self.X, self.P
        dm, gm1 = self.dm, GAMMA - 1.0
        Xi, Pin = X[1:-1], P[1:-1]            # views
        t = t1
        while t < t2:
            h = self._gas_dt()
            if t + 1.01 * h >= t2:          # last sub-step lands exactly on t2
                h, te = t2 - t, t2
            else:
                if t + 2.0 * h > t2:        # avoid a sliver of a last step
                    h = 0.5 * (t2 - t)
                te = t + h
            th = t + 0.5 * h
            Pin += (0.5 * h) * self.H + _kick_grav(t, th) * self.G
            Xi += h * Pin
            dX = X[1:] - X[:-1]
            dP = P[1:] - P[:-1]
            V = dX / dm
            dV = (h / dm) * dP
            c = np.sqrt(GAMMA * gm1 * self.u)
            Qn = self._viscosity(1.0 / V, dP, c)
            u = (self.u - 0.5 * (self.Pi + Qn) * dV) / (1.0 + 0.5 * gm1 * dV / V)
            np.maximum(u, 0.0, out=u)
            self.u = u
            self.Pr = gm1 * u / V
            self.Q = Qn
            self.Pi = self.Pr + Qn
            self.H = -(self.Pi[1:] - self.Pi[:-1]) / dm
            self.G = -FOUR_PI_G * (self.C0 + self.rdm1 * Xi)
            Pin += (0.5 * h) * self.H + _kick_grav(th, te) * self.G
            t = te
            self.n_sub += 1
        if np.any(np.diff(X) <= 0.0):
            raise FloatingPointError("gas zone inverted: time step too large")

    # ---------------- outer step ----------------
    def _rho_max(self):
        rg = self.dm / float(np.min(np.diff(self.X)))
        k = 8
        if self.nd > 2 * k:
            rd = 2 * k * self.md / float(np.min(self.xd[2 * k:] - self.xd[:-2 * k]) + 1e-300)
        else:
            rd = 0.0
        return max(rg, rd, 1.0)

    def step_to(self, tau_end):
        while self.tau < tau_end:
            a = a_of_tau(self.tau)
            dt = min(self.dlna_max / math.sqrt(a),
                     self.c_dyn / math.sqrt(FOUR_PI_G * a * self._rho_max()))
            t1 = self.tau
            if t1 + 1.01 * dt >= tau_end:
                t2 = tau_end
            else:
                t2 = t1 + dt
            tm = 0.5 * (t1 + t2)
            k1, k2 = _kick_grav(t1, tm), _kick_grav(tm, t2)
            self.pd += k1 * self.g_dm          # gas: slow remainder is 0 at the reference
            # drift DM (mirror at the symmetry planes)
            self.xd += (t2 - t1) * self.pd
            lo = self.xd < 0.0
            if lo.any():
                self.xd[lo] = -self.xd[lo]
                self.pd[lo] = -self.pd[lo]
            hi = self.xd > HALF
            if hi.any():
                self.xd[hi] = LAMBDA - self.xd[hi]
                self.pd[hi] = -self.pd[hi]
            self._gas_advance(t1, t2)
            self.tau = t2
            self._sort_dm()
            self._dm_forces()
            self.pd += k2 * self.g_dm
            self.P[1:-1] += k2 * self._slow_gravity()
            self._set_reference()
            self.G = self._fast_gravity()            # = full gravity at the new reference
            self.n_outer += 1
            self._record()

    # ---------------- output ----------------
    def layzer_irvine(self):
        """C(a) of PHYSICS.md 8.1 and |C|/(a|W|) at the current time."""
        h = np.array(self.hist)
        a, K, U, W = h.T
        integ = float(np.sum(0.5 * np.diff(a) * ((K + U)[1:] + (K + U)[:-1])))
        C = a[-1] * (K[-1] + U[-1] + W[-1]) - a[0] * (K[0] + U[0] + W[0]) + integ
        return C, abs(C) / (a[-1] * abs(W[-1]))

    def profile(self, meta):
        X, P, u, n = self.X, self.P, self.u, self.n
        a = a_of_tau(self.tau)
        q = (np.arange(n) + 0.5) * (HALF / n)
        o = np.argsort(self.qd, kind="stable")
        x_dm, p_dm, q_dm = self.xd[o], self.pd[o], self.qd[o]
        xs, qs, _, _, i_s = find_shock(X, P, u, self.dm, rho_gas_mean=self.rho_gas)
        xe, qe = dm_multistream_edge(x_dm, q_dm)
        K, U, W = self.energies()
        C, rel = self.layzer_irvine()
        m = dict(meta)
        m.update(K=K, U=U, W=W, layzer_irvine_C=C, layzer_irvine_rel=rel,
                 n_substeps=self.n_sub, n_outer_steps=self.n_outer, shock_zone=i_s,
                 rho_max=float(self.dm / np.min(np.diff(X)) / self.rho_gas))
        pr = Profile(a=a, q=q, x=0.5 * (X[1:] + X[:-1]), rho=self.dm / np.diff(X) / self.rho_gas,
                       T=(GAMMA - 1.0) * u.copy(), p=0.5 * (P[1:] + P[:-1]), u=u.copy(),
                       x_dm=x_dm, p_dm=p_dm, q_dm=q_dm, shock_x=xs, shock_q=qs,
                       dm_edge_x=xe, dm_edge_q=qe, meta=m)
        pr.meta.update({f"shock_{k}": v for k, v in shock_jump(pr, n).items()})
        return pr


def solve(a_out: Sequence[float], n_gas: int = 2000, n_dm_per_gas: int = 10,
          u0: float = 1e-8, *, cfl: float = 0.25, dlna_max: float = 0.002,
          c_dyn: float = 0.05, c1: float = 0.5, c2: float = 2.0, limiter: bool = True,
          a_start_over_ac: float = A_INIT / A_CROSS, verbose: bool = False,
          omega_b: float = OMEGA_B) -> Dict[float, Profile]:
    """Run the reference pancake and return ``{a/a_c: Profile}`` for every requested output.

    ``a_out`` are values of a/a_c (>= a_i/a_c = 0.25). ``n_gas`` equal-mass gas zones and
    ``n_dm_per_gas * n_gas`` DM sheets on the half wave [0, lambda/2]; ``u0`` sets the initial
    isentropic u~ = u0 (rho~/rho~bar)^{2/3} in (H0 lambda)^2. Numerical parameters: ``cfl``
    (gas Courant number), ``dlna_max`` and ``c_dyn`` (outer step), ``c1``, ``c2`` and
    ``limiter`` (viscosity) -- see the module docstring.  ``omega_b``: the gas fraction of the
    mean density (Paper I's pancake 0.5; its HDM universe 1/16).
    """
    outs = sorted({float(v) for v in a_out})
    if not outs:
        raise ValueError("a_out is empty")
    if outs[0] < a_start_over_ac * (1 - 1e-12):
        raise ValueError(f"outputs must be at a/a_c >= {a_start_over_ac}")
    t0 = time.perf_counter()
    st = _Pancake(n_gas, n_dm_per_gas * n_gas, u0, a_start_over_ac * A_CROSS, cfl,
                  dlna_max, c_dyn, c1, c2, limiter, omega_b)
    meta0 = dict(n_gas=int(n_gas), n_dm=int(n_dm_per_gas * n_gas), u0=float(u0), cfl=cfl,
                 dlna_max=dlna_max, c_dyn=c_dyn, c1=c1, c2=c2, limiter=bool(limiter),
                 gamma=GAMMA, four_pi_G=FOUR_PI_G, a_i=A_INIT, a_c=A_CROSS, omega_b=float(omega_b),
                 scheme="staggered Lagrangian VNR + exact sheet gravity",
                 format_version=FORMAT_VERSION)
    result = {}
    for b in outs:
        st.step_to(float(tau_of_a(b * A_CROSS)))
        m = dict(meta0, runtime_s=time.perf_counter() - t0, a_over_ac=b)
        result[b] = st.profile(m)
        if verbose:
            pr = result[b]
            print(f"a/a_c={b:g}: x_s={pr.shock_x:.5f} q_s={pr.shock_q:.4f} "
                  f"Tmax={pr.T.max():.4e} LI={pr.meta['layzer_irvine_rel']:.2e} "
                  f"substeps={st.n_sub} outer={st.n_outer} t={m['runtime_s']:.1f}s",
                  file=sys.stderr, flush=True)
    return result


# --- storage helpers ---------------------------------------------------------------------------
def subsample(profile: Profile, n_log: int = 400, n_lin: int = 250, n_shock: int = 12,
              n_dm: int = 800, x_min: float = 0.0) -> Profile:
    """Keep a few hundred gas zones (log-spaced in x near the centre, uniform in q, all zones
    within +-``n_shock`` of the shock) and ``n_dm`` DM sheets uniform in q; full precision."""
    n = profile.q.size
    x = profile.x
    targets = np.logspace(math.log10(max(x_min, x[0])), math.log10(x[-1]), n_log)
    idx = [np.searchsorted(x, targets).clip(0, n - 1),
           np.linspace(0, n - 1, n_lin).round().astype(int), np.array([0, n - 1])]
    if np.isfinite(profile.shock_q):
        i_s = int(profile.shock_q / HALF * n)
        idx.append(np.arange(max(i_s - n_shock, 0), min(i_s + n_shock + 1, n)))
    gi = np.unique(np.concatenate(idx))
    nd = profile.q_dm.size
    di = np.unique(np.linspace(0, nd - 1, min(n_dm, nd)).round().astype(int))
    kw = {f: getattr(profile, f)[gi].copy() for f in _GAS_FIELDS}
    kw.update({f: getattr(profile, f)[di].copy() for f in _DM_FIELDS})
    meta = dict(profile.meta, subsampled=True, n_gas_stored=int(gi.size), n_dm_stored=int(di.size))
    return dataclasses.replace(profile, meta=meta, **kw)


def main(argv: Optional[Iterable[str]] = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m asph.reference.pancake1d",
        description="1D pancake reference solution (Lagrangian VNR hydro + exact sheet gravity).")
    ap.add_argument("--n-gas", type=int, default=4000, help="gas zones per half wave")
    ap.add_argument("--n-dm-per-gas", type=int, default=10)
    ap.add_argument("--u0", type=float, default=1e-8)
    ap.add_argument("--a-out", type=float, nargs="+", default=[0.5, 1.0, 1.5, 3.0],
                    help="outputs, in units of a_c")
    ap.add_argument("--out", default=None, help="directory for pancake1d_reference_a*.npz")
    ap.add_argument("--full", action="store_true", help="store every zone (no subsampling)")
    ap.add_argument("--no-limiter", action="store_true", help="plain VNR viscosity")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    res = solve(args.a_out, n_gas=args.n_gas, n_dm_per_gas=args.n_dm_per_gas, u0=args.u0,
                limiter=not args.no_limiter, verbose=not args.quiet)
    # the command that regenerates these files (== REGEN_COMMAND for the stored ones)
    cmd = "python -m asph.reference.pancake1d " + shlex.join(
        sys.argv[1:] if argv is None else list(argv))
    for b, pr in res.items():
        print(json.dumps(summary(pr)))
        if args.out:
            os.makedirs(args.out, exist_ok=True)
            pr.meta["command"] = cmd
            out = pr if args.full else subsample(pr)
            out.save(os.path.join(args.out, FILE_PATTERN.format(b)))
    return 0


def summary(pr: Profile) -> dict:
    """Headline numbers of one profile (used by the CLI and the docs)."""
    d = dict(a_over_ac=round(pr.a_over_ac, 6), shock_x=pr.shock_x, shock_q=pr.shock_q,
             shocked_fraction=pr.shocked_fraction, T_max=float(pr.T.max()),
             dm_edge_x=pr.dm_edge_x, dm_edge_q=pr.dm_edge_q,
             layzer_irvine_rel=pr.meta.get("layzer_irvine_rel"),
             runtime_s=pr.meta.get("runtime_s"))
    for xv in (1e-3, 3e-3, 1e-2):
        if pr.x[-1] > xv > pr.x[0]:
            d[f"rho@{xv:g}"] = float(np.interp(xv, pr.x, pr.rho))
            d[f"T@{xv:g}"] = float(np.interp(xv, pr.x, pr.T))
    return d


if __name__ == "__main__":
    sys.exit(main())
