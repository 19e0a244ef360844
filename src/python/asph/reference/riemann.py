"""Exact Riemann solver for the one-dimensional ideal-gas Euler equations.

This is an independent implementation of the classical exact solver described by
E. F. Toro, *Riemann Solvers and Numerical Methods for Fluid Dynamics* (3rd ed., 2009),
chapter 4. It is the reference ("truth") for the shock-tube tests of PHYSICS.md §8.3
(no gravity, no expansion: a = 1, tau = t; with gamma = 5/3 the code's tilde variables obey
exactly these equations, PHYSICS.md §1.3).

Equations (Toro's numbering in brackets):

* Euler equations  U_t + F(U)_x = 0 with U = (rho, rho u, E), F = (rho u, rho u^2 + p, u (E + p)),
  E = rho (e + u^2/2), p = (gamma - 1) rho e.
* Star pressure: the root of the pressure function [4.5]
      f(p) = f_L(p; W_L) + f_R(p; W_R) + (u_R - u_L) = 0,
  with, for K = L, R, sound speed c_K = sqrt(gamma p_K / rho_K) and
      shock       (p > p_K):  f_K = (p - p_K) sqrt(A_K / (p + B_K)),
                              A_K = 2 / ((gamma + 1) rho_K),  B_K = (gamma - 1)/(gamma + 1) p_K   [4.6, 4.7]
      rarefaction (p <= p_K): f_K = 2 c_K/(gamma - 1) [(p/p_K)^((gamma - 1)/(2 gamma)) - 1].
* Star velocity  u* = (u_L + u_R)/2 + (f_R(p*) - f_L(p*))/2                                     [4.9]
* Pressure positivity (no vacuum) condition  (Delta u)_crit = 2 (c_L + c_R)/(gamma - 1) > u_R - u_L  [4.40]
* Star densities: behind a shock (Rankine-Hugoniot)                                              [4.50]
      rho*_K = rho_K [(p*/p_K) + g6] / [g6 (p*/p_K) + 1],   g6 = (gamma - 1)/(gamma + 1);
  behind a rarefaction (isentropic)  rho*_K = rho_K (p*/p_K)^(1/gamma)                          [4.53]
* Shock speeds  S_L = u_L - c_L Q_L,  S_R = u_R + c_R Q_R,
      Q_K = sqrt((gamma + 1)/(2 gamma) p*/p_K + (gamma - 1)/(2 gamma))                          [4.52, 4.59]
* Rarefaction head/tail  S_HL = u_L - c_L, S_TL = u* - c*_L, c*_L = c_L (p*/p_L)^((gamma-1)/(2gamma))
  (mirror for the right side)                                                                   [4.55]
* Inside a left fan (xi = (x - x0)/t)                                                           [4.56]
      u = 2/(gamma+1) [c_L + (gamma-1)/2 u_L + xi],  c = 2/(gamma+1) [c_L + (gamma-1)/2 (u_L - xi)],
      rho = rho_L (c/c_L)^(2/(gamma-1)),  p = p_L (c/c_L)^(2 gamma/(gamma-1)),
  and inside a right fan                                                                        [4.63]
      u = 2/(gamma+1) [-c_R + (gamma-1)/2 u_R + xi], c = 2/(gamma+1) [c_R - (gamma-1)/2 (u_R - xi)].

The star pressure is found by a safeguarded Newton iteration (Newton steps, falling back to
bisection whenever a step would leave the current bracket) started from Toro's adaptive
guess (PVRS / two-rarefaction / two-shock approximations, §9.5). Because f is monotonically
increasing and concave the root is unique.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["RiemannSolution", "solve", "star_state", "sample", "primitive_to_conserved", "flux"]

State = tuple[float, float, float]
"""A primitive state (rho, u, p)."""

_RTOL = 1.0e-12
_MAXITER = 200


def _check_inputs(rho_l: float, u_l: float, p_l: float, rho_r: float, u_r: float, p_r: float,
                  gamma: float) -> None:
    """Raise ValueError for non-physical data (rho <= 0, p < 0, gamma <= 1, non-finite)."""
    values = {"rho_l": rho_l, "u_l": u_l, "p_l": p_l, "rho_r": rho_r, "u_r": u_r, "p_r": p_r,
              "gamma": gamma}
    for name, v in values.items():
        if not math.isfinite(v):
            raise ValueError(f"Riemann problem: {name} = {v!r} is not finite")
    if gamma <= 1.0:
        raise ValueError(f"Riemann problem: gamma = {gamma} must be > 1")
    if rho_l <= 0.0 or rho_r <= 0.0:
        raise ValueError(f"Riemann problem: non-positive density (rho_l = {rho_l}, rho_r = {rho_r})")
    if p_l < 0.0 or p_r < 0.0:
        raise ValueError(f"Riemann problem: negative pressure (p_l = {p_l}, p_r = {p_r})")
    c_l = math.sqrt(gamma * p_l / rho_l)
    c_r = math.sqrt(gamma * p_r / rho_r)
    du_crit = 2.0 * (c_l + c_r) / (gamma - 1.0)
    if du_crit <= u_r - u_l:
        raise ValueError(
            "Riemann problem: the initial data generate vacuum (pressure positivity condition "
            f"2 (c_l + c_r)/(gamma - 1) = {du_crit:.6g} <= u_r - u_l = {u_r - u_l:.6g}, Toro eq. 4.40)")


def _f_side(p: float, rho_k: float, p_k: float, c_k: float, gamma: float) -> tuple[float, float]:
    """Toro's f_K(p) and its derivative f_K'(p) (eqs. 4.6, 4.7 and 4.37)."""
    if p > p_k:  # shock
        a_k = 2.0 / ((gamma + 1.0) * rho_k)
        b_k = (gamma - 1.0) / (gamma + 1.0) * p_k
        root = math.sqrt(a_k / (p + b_k))
        f = (p - p_k) * root
        df = root * (1.0 - 0.5 * (p - p_k) / (p + b_k))
    else:  # rarefaction (p_k > 0 here because p > 0)
        ratio = p / p_k
        expo = (gamma - 1.0) / (2.0 * gamma)
        f = 2.0 * c_k / (gamma - 1.0) * (ratio ** expo - 1.0)
        df = ratio ** (-(gamma + 1.0) / (2.0 * gamma)) / (rho_k * c_k)
    return f, df


def _initial_guess(rho_l: float, u_l: float, p_l: float, c_l: float,
                   rho_r: float, u_r: float, p_r: float, c_r: float, gamma: float) -> float:
    """Toro's adaptive starting value for p* (PVRS, TRRS or TSRS, Toro §9.5.1)."""
    q_user = 2.0
    p_min, p_max = min(p_l, p_r), max(p_l, p_r)
    # primitive-variable (linearised) estimate, eq. 9.20
    p_pv = 0.5 * (p_l + p_r) - 0.125 * (u_r - u_l) * (rho_l + rho_r) * (c_l + c_r)
    p_pv = max(0.0, p_pv)
    q_max = p_max / p_min if p_min > 0.0 else math.inf
    if q_max <= q_user and p_min <= p_pv <= p_max:
        return max(p_pv, 1e-300)
    if p_pv < p_min:
        # two-rarefaction estimate, eq. 9.32 (exact if both waves are rarefactions)
        z = (gamma - 1.0) / (2.0 * gamma)
        if p_min <= 0.0:
            return max(p_pv, 1e-300) if p_pv > 0.0 else 1e-8 * max(p_max, 1e-300)
        num = c_l + c_r - 0.5 * (gamma - 1.0) * (u_r - u_l)
        den = c_l / p_l ** z + c_r / p_r ** z
        return max((num / den) ** (1.0 / z), 1e-300)
    # two-shock estimate, eq. 9.42 (evaluated at p_hat = p_pv, or at a collision-pressure
    # scale if p_pv = 0, which happens for colliding cold gas)
    p_hat = p_pv if p_pv > 0.0 else max(0.25 * (rho_l + rho_r) * (u_r - u_l) ** 2, p_max, 1e-300)
    g_l = math.sqrt((2.0 / ((gamma + 1.0) * rho_l)) / (p_hat + (gamma - 1.0) / (gamma + 1.0) * p_l))
    g_r = math.sqrt((2.0 / ((gamma + 1.0) * rho_r)) / (p_hat + (gamma - 1.0) / (gamma + 1.0) * p_r))
    p_ts = (g_l * p_l + g_r * p_r - (u_r - u_l)) / (g_l + g_r)
    return max(p_ts, 1e-300)


def star_state(rho_l: float, u_l: float, p_l: float, rho_r: float, u_r: float, p_r: float,
               gamma: float) -> tuple[float, float]:
    """Star-region pressure and velocity (p*, u*) of the exact Riemann problem.

    Solves f(p) = f_L(p) + f_R(p) + u_R - u_L = 0 (Toro eq. 4.5) by Newton iteration with a
    bisection safeguard, to a relative change below 1e-12, then u* from Toro eq. 4.9.

    Raises:
        ValueError: non-physical data (rho <= 0, p < 0, gamma <= 1, non-finite) or data that
            generate a vacuum (Toro eq. 4.40).
    """
    rho_l, u_l, p_l = float(rho_l), float(u_l), float(p_l)
    rho_r, u_r, p_r = float(rho_r), float(u_r), float(p_r)
    gamma = float(gamma)
    _check_inputs(rho_l, u_l, p_l, rho_r, u_r, p_r, gamma)
    c_l = math.sqrt(gamma * p_l / rho_l)
    c_r = math.sqrt(gamma * p_r / rho_r)
    du = u_r - u_l

    def fun(p: float) -> tuple[float, float]:
        fl, dfl = _f_side(p, rho_l, p_l, c_l, gamma)
        fr, dfr = _f_side(p, rho_r, p_r, c_r, gamma)
        return fl + fr + du, dfl + dfr

    # Bracket: f(0+) < 0 by the no-vacuum condition; find an upper bound by doubling.
    p = _initial_guess(rho_l, u_l, p_l, c_l, rho_r, u_r, p_r, c_r, gamma)
    lo, hi = 0.0, math.inf
    hi_try = max(p, p_l, p_r, 1e-300)
    for _ in range(2000):
        f_hi, _d = fun(hi_try)
        if f_hi >= 0.0:
            hi = hi_try
            break
        lo = hi_try
        hi_try *= 2.0
    else:  # pragma: no cover - cannot happen for finite data
        raise ValueError("Riemann problem: could not bracket the star pressure")
    if not (lo < p <= hi):
        p = 0.5 * (lo + hi)

    for _ in range(_MAXITER):
        f, df = fun(p)
        if f == 0.0:
            break
        if f < 0.0:
            lo = p
        else:
            hi = p
        p_new = p - f / df if df > 0.0 else math.nan
        if not (lo < p_new < hi):  # Newton step left the bracket: bisect instead
            p_new = 0.5 * (lo + hi)
        change = 2.0 * abs(p_new - p) / (p_new + p)
        p = p_new
        if change < _RTOL:
            break
    else:  # pragma: no cover
        raise ValueError("Riemann problem: Newton iteration for p* did not converge")

    fl, _ = _f_side(p, rho_l, p_l, c_l, gamma)
    fr, _ = _f_side(p, rho_r, p_r, c_r, gamma)
    u = 0.5 * (u_l + u_r) + 0.5 * (fr - fl)
    return p, u


@dataclass(frozen=True)
class RiemannSolution:
    """The self-similar exact solution of one Riemann problem.

    Wave speeds (all in units of x/t, measured from the initial discontinuity):

    * ``s_left_head`` <= ``s_left_tail``: the left wave. For a left shock both equal the shock
      speed S_L (Toro eq. 4.52); for a rarefaction they are S_HL = u_L - c_L and
      S_TL = u* - c*_L (eq. 4.55).
    * ``s_contact`` = u*.
    * ``s_right_tail`` <= ``s_right_head``: the right wave (S_R for a shock, else
      S_TR = u* + c*_R and S_HR = u_R + c_R, eqs. 4.59, 4.62).
    """

    left: State
    right: State
    gamma: float
    p_star: float
    u_star: float
    rho_star_left: float
    rho_star_right: float
    left_wave: Literal["shock", "rarefaction"]
    right_wave: Literal["shock", "rarefaction"]
    s_left_head: float
    s_left_tail: float
    s_contact: float
    s_right_tail: float
    s_right_head: float

    @property
    def shock_speed_left(self) -> float | None:
        """S_L if the left wave is a shock, else None."""
        return self.s_left_head if self.left_wave == "shock" else None

    @property
    def shock_speed_right(self) -> float | None:
        """S_R if the right wave is a shock, else None."""
        return self.s_right_head if self.right_wave == "shock" else None

    def wave_positions(self, t: float, x0: float = 0.0) -> dict[str, float]:
        """Positions at time t of left head/tail, contact and right tail/head."""
        return {
            "left_head": x0 + self.s_left_head * t,
            "left_tail": x0 + self.s_left_tail * t,
            "contact": x0 + self.s_contact * t,
            "right_tail": x0 + self.s_right_tail * t,
            "right_head": x0 + self.s_right_head * t,
        }

    def at(self, x: ArrayLike, t: float, x0: float = 0.0) -> dict[str, NDArray[np.float64]]:
        """Sample rho, u, p and e = p/((gamma - 1) rho) at positions x and time t >= 0.

        Vectorised over x. At t = 0 the initial data are returned (left for x < x0). Points
        exactly on a discontinuity get the state on its right (the left fan edges are
        continuous).
        """
        xa = np.asarray(x, dtype=np.float64)
        if not math.isfinite(t) or t < 0.0:
            raise ValueError(f"Riemann sample: time t = {t!r} must be finite and >= 0")
        g = self.gamma
        rho_l, u_l, p_l = self.left
        rho_r, u_r, p_r = self.right
        rho = np.empty_like(xa)
        u = np.empty_like(xa)
        p = np.empty_like(xa)
        if t == 0.0:
            left_mask = xa < x0
            rho[...] = np.where(left_mask, rho_l, rho_r)
            u[...] = np.where(left_mask, u_l, u_r)
            p[...] = np.where(left_mask, p_l, p_r)
        else:
            xi = (xa - x0) / t
            c_l = math.sqrt(g * p_l / rho_l)
            c_r = math.sqrt(g * p_r / rho_r)
            gm1, gp1 = g - 1.0, g + 1.0

            # Region masks, from left to right.
            m_l = xi < self.s_left_head
            m_fan_l = (xi >= self.s_left_head) & (xi < self.s_left_tail)
            m_sl = (xi >= self.s_left_tail) & (xi < self.s_contact)
            m_sr = (xi >= self.s_contact) & (xi < self.s_right_tail)
            m_fan_r = (xi >= self.s_right_tail) & (xi < self.s_right_head)
            m_r = xi >= self.s_right_head

            rho[m_l], u[m_l], p[m_l] = rho_l, u_l, p_l
            rho[m_r], u[m_r], p[m_r] = rho_r, u_r, p_r
            rho[m_sl], u[m_sl], p[m_sl] = self.rho_star_left, self.u_star, self.p_star
            rho[m_sr], u[m_sr], p[m_sr] = self.rho_star_right, self.u_star, self.p_star

            if np.any(m_fan_l):  # left rarefaction fan, Toro eq. 4.56
                s = xi[m_fan_l]
                c = 2.0 / gp1 * (c_l + 0.5 * gm1 * (u_l - s))
                u[m_fan_l] = 2.0 / gp1 * (c_l + 0.5 * gm1 * u_l + s)
                rho[m_fan_l] = rho_l * (c / c_l) ** (2.0 / gm1)
                p[m_fan_l] = p_l * (c / c_l) ** (2.0 * g / gm1)
            if np.any(m_fan_r):  # right rarefaction fan, Toro eq. 4.63
                s = xi[m_fan_r]
                c = 2.0 / gp1 * (c_r - 0.5 * gm1 * (u_r - s))
                u[m_fan_r] = 2.0 / gp1 * (-c_r + 0.5 * gm1 * u_r + s)
                rho[m_fan_r] = rho_r * (c / c_r) ** (2.0 / gm1)
                p[m_fan_r] = p_r * (c / c_r) ** (2.0 * g / gm1)

        e = p / ((g - 1.0) * rho)
        return {"rho": rho, "u": u, "p": p, "e": e}


def solve(left: State, right: State, gamma: float) -> RiemannSolution:
    """Solve the Riemann problem with primitive states left = (rho, u, p), right = (rho, u, p).

    Returns the star state, star densities (Toro eqs. 4.50/4.53) and wave speeds
    (eqs. 4.52, 4.55, 4.59, 4.62) as a :class:`RiemannSolution`.
    """
    rho_l, u_l, p_l = (float(v) for v in left)
    rho_r, u_r, p_r = (float(v) for v in right)
    g = float(gamma)
    p_s, u_s = star_state(rho_l, u_l, p_l, rho_r, u_r, p_r, g)
    c_l = math.sqrt(g * p_l / rho_l)
    c_r = math.sqrt(g * p_r / rho_r)
    g6 = (g - 1.0) / (g + 1.0)
    z = (g - 1.0) / (2.0 * g)

    left_wave: Literal["shock", "rarefaction"]
    right_wave: Literal["shock", "rarefaction"]
    if p_s > p_l:
        left_wave = "shock"
        ratio = p_s / p_l if p_l > 0.0 else math.inf
        if math.isinf(ratio):  # strong shock into p = 0 gas
            rho_sl = rho_l / g6
            # mass conservation across the shock: rho_l (u_l - S) = rho* (u* - S)
            s_l = (rho_sl * u_s - rho_l * u_l) / (rho_sl - rho_l)
        else:
            rho_sl = rho_l * (ratio + g6) / (g6 * ratio + 1.0)
            s_l = u_l - c_l * math.sqrt((g + 1.0) / (2.0 * g) * ratio + z)
        s_hl = s_tl = s_l
    else:
        left_wave = "rarefaction"
        rho_sl = rho_l * (p_s / p_l) ** (1.0 / g)
        c_sl = c_l * (p_s / p_l) ** z
        s_hl, s_tl = u_l - c_l, u_s - c_sl
    if p_s > p_r:
        right_wave = "shock"
        ratio = p_s / p_r if p_r > 0.0 else math.inf
        if math.isinf(ratio):
            rho_sr = rho_r / g6
            s_r = (rho_sr * u_s - rho_r * u_r) / (rho_sr - rho_r)
        else:
            rho_sr = rho_r * (ratio + g6) / (g6 * ratio + 1.0)
            s_r = u_r + c_r * math.sqrt((g + 1.0) / (2.0 * g) * ratio + z)
        s_tr = s_hr = s_r
    else:
        right_wave = "rarefaction"
        rho_sr = rho_r * (p_s / p_r) ** (1.0 / g)
        c_sr = c_r * (p_s / p_r) ** z
        s_tr, s_hr = u_s + c_sr, u_r + c_r

    return RiemannSolution(
        left=(rho_l, u_l, p_l), right=(rho_r, u_r, p_r), gamma=g,
        p_star=p_s, u_star=u_s, rho_star_left=rho_sl, rho_star_right=rho_sr,
        left_wave=left_wave, right_wave=right_wave,
        s_left_head=s_hl, s_left_tail=s_tl, s_contact=u_s, s_right_tail=s_tr, s_right_head=s_hr,
    )


def sample(x: ArrayLike, t: float, x0: float, left: State, right: State,
           gamma: float) -> dict[str, NDArray[np.float64]]:
    """Exact solution at positions x (array) and time t for a discontinuity initially at x0.

    left/right are (rho, u, p). Returns dict(rho, u, p, e) with e = p/((gamma - 1) rho) the
    specific internal energy. See :meth:`RiemannSolution.at`.
    """
    return solve(left, right, gamma).at(x, t, x0)


def primitive_to_conserved(rho: ArrayLike, u: ArrayLike, p: ArrayLike,
                           gamma: float) -> NDArray[np.float64]:
    """Conserved variables U = (rho, rho u, E), E = p/(gamma - 1) + rho u^2/2; shape (3, ...)."""
    r, v, pr = (np.asarray(a, dtype=np.float64) for a in (rho, u, p))
    return np.stack([r, r * v, pr / (gamma - 1.0) + 0.5 * r * v * v])


def flux(rho: ArrayLike, u: ArrayLike, p: ArrayLike, gamma: float) -> NDArray[np.float64]:
    """Euler flux F(U) = (rho u, rho u^2 + p, u (E + p)); shape (3, ...)."""
    r, v, pr = (np.asarray(a, dtype=np.float64) for a in (rho, u, p))
    energy = pr / (gamma - 1.0) + 0.5 * r * v * v
    return np.stack([r * v, r * v * v + pr, v * (energy + pr)])
