"""The Sedov-Taylor point explosion: the self-similar solution (Sedov 1959), independent
of the engine.

Energy E released at a point of uniform gas (density rho0, pressure 0) in D = 1, 2, 3
dimensions (planar, cylindrical, spherical symmetry) drives a shock at

    R(t) = xi0 (E t^2 / rho0)^(1/(D+2)).

Behind it the flow is self-similar in lambda = r/R.  The profiles are Sedov's closed form,
parametric in the similarity velocity V between V0 = 2/((D+2) gamma) (the centre) and
V2 = 4/((D+2)(gamma+1)) (the shock), in the notation of Kamm & Timmes (2007, LA-UR-07-2849)
for a uniform medium: lambda(V), and the density, velocity and pressure in units of their
strong-shock jump values.  xi0 is not a table value: it follows from the energy integral
E = int_0^R (rho u^2/2 + p/(gamma - 1)) A_D r^(D-1) dr of the profiles themselves
(A_1 = 2, A_2 = 2 pi, A_3 = 4 pi), evaluated on a fine V grid (vectorised numpy).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

AREA = {1: 2.0, 2: 2.0 * np.pi, 3: 4.0 * np.pi}


@dataclass(frozen=True)
class SedovProfile:
    """The self-similar profiles on a grid of lambda = r/R from ~0 to 1 (increasing)."""

    ndim: int
    gamma: float
    lam: np.ndarray      # r / R
    rho: np.ndarray      # rho / rho_shock, rho_shock = rho0 (gamma + 1)/(gamma - 1)
    vel: np.ndarray      # u / u_shock, u_shock = 2/(gamma + 1) dR/dt
    pres: np.ndarray     # p / p_shock, p_shock = 2/(gamma + 1) rho0 (dR/dt)^2
    xi0: float           # R = xi0 (E t^2 / rho0)^(1/(D+2))


def profile(ndim: int, gamma: float, n: int = 20001) -> SedovProfile:
    """Sedov's solution for a uniform medium (omega = 0) in `ndim` dimensions."""
    if ndim not in (1, 2, 3):
        raise ValueError(f"ndim = {ndim}: 1, 2 or 3")
    if not 1.0 < gamma < 2.0:
        raise ValueError(f"gamma = {gamma}: this closed form needs 1 < gamma < 2")
    j, g = float(ndim), float(gamma)
    a = (j + 2.0) * (g + 1.0) / 4.0
    b = (g + 1.0) / (g - 1.0)
    c = (j + 2.0) * g / 2.0
    d = (j + 2.0) * (g + 1.0) / ((j + 2.0) * (g + 1.0) - 2.0 * (2.0 + j * (g - 1.0)))
    e = (2.0 + j * (g - 1.0)) / 2.0
    alpha0 = 2.0 / (j + 2.0)
    alpha2 = -(g - 1.0) / (2.0 * (g - 1.0) + j)
    alpha1 = (j + 2.0) * g / (2.0 + j * (g - 1.0)) * (2.0 * j * (2.0 - g) / (g * (j + 2.0) ** 2) - alpha2)
    alpha3 = j / (2.0 * (g - 1.0) + j)
    alpha4 = (j + 2.0) / (2.0 - g) * alpha1
    alpha5 = -2.0 / (2.0 - g)
    v0 = 2.0 / ((j + 2.0) * g)
    v2 = 4.0 / ((j + 2.0) * (g + 1.0))
    # V from the shock (s = 1) to the centre (s -> 0), crowded toward V0 where lambda -> 0
    s = np.geomspace(1e-9, 1.0, n)
    v = v0 + (v2 - v0) * s
    x1 = a * v
    x2 = b * (c * v - 1.0)
    x3 = d * (1.0 - e * v)
    x4 = b * (1.0 - c * v / g)
    lam = x1 ** (-alpha0) * x2 ** (-alpha2) * x3 ** (-alpha1)
    vel = x1 * lam
    rho = x2 ** alpha3 * x3 ** alpha4 * x4 ** alpha5
    pres = x1 ** (alpha0 * j) * x3 ** (alpha4 - 2.0 * alpha1) * x4 ** (1.0 + alpha5)
    # the energy integral in units of rho0 R^(D+2) / t^2 (dR/dt = alpha0 R/t)
    u_s = 2.0 / (g + 1.0) * alpha0            # u_shock t / R
    p_s = 2.0 / (g + 1.0) * alpha0**2         # p_shock t^2 / (rho0 R^2)
    density = (g + 1.0) / (g - 1.0) * rho     # rho / rho0
    integrand = (0.5 * density * (u_s * vel) ** 2 + p_s * pres / (g - 1.0)) * AREA[ndim] * lam ** (ndim - 1)
    order = np.argsort(lam)                   # increasing lambda (round-off near the centre)
    lam, rho, vel, pres, integrand = lam[order], rho[order], vel[order], pres[order], integrand[order]
    energy = float(np.sum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(lam)))
    # inside lam[0] the pressure is flat and the kinetic term vanishes: its thermal energy
    energy += AREA[ndim] * p_s * pres[0] / (g - 1.0) * lam[0] ** ndim / ndim
    xi0 = energy ** (-1.0 / (ndim + 2.0))
    return SedovProfile(ndim=ndim, gamma=g, lam=lam, rho=rho, vel=vel, pres=pres, xi0=xi0)


def shock_radius(ndim: int, gamma: float, energy: float, rho0: float, t: float | np.ndarray) -> np.ndarray:
    """R(t) = xi0 (E t^2 / rho0)^(1/(D+2))."""
    xi0 = profile(ndim, gamma).xi0
    return xi0 * (energy * np.asarray(t, dtype=float) ** 2 / rho0) ** (1.0 / (ndim + 2.0))


def density_at(ndim: int, gamma: float, energy: float, rho0: float, t: float, r: np.ndarray) -> np.ndarray:
    """rho(r, t): the self-similar profile inside the shock, rho0 outside."""
    prof = profile(ndim, gamma)
    radius = prof.xi0 * (energy * t * t / rho0) ** (1.0 / (ndim + 2.0))
    lam = np.asarray(r, dtype=float) / radius
    inside = np.interp(lam, prof.lam, prof.rho) * rho0 * (gamma + 1.0) / (gamma - 1.0)
    return np.where(lam < 1.0, inside, rho0)
