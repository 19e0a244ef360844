"""The exact solution of Noh's implosion (W. F. Noh 1987, J. Comput. Phys. 72, 78).

Cold gas (pressure 0) of density rho0 flows at speed v_in toward a plane (d = 1),
an axis (d = 2) or a point (d = 3).  A shock leaves the centre at the constant speed
v_s = (gamma - 1) v_in / 2; behind it the gas is at rest with

    rho_2 = rho0 ((gamma + 1) / (gamma - 1))^d,   u_2 = v_in^2 / 2,
    P_2 = (gamma - 1) rho_2 u_2,

and ahead of it the converging flow compresses geometrically,

    rho_1(r, t) = rho0 (1 + v_in t / r)^(d - 1),   v = -v_in,   u = 0.

For gamma = 5/3 the post-shock density is 4, 16, 64 in 1D, 2D, 3D and r_s = t/3.
Vectorised numpy; shares nothing with the engine.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NohSolution:
    """Noh's problem in d dimensions (1 planar, 2 cylindrical, 3 spherical)."""

    d: int
    gamma: float = 5.0 / 3.0
    v_in: float = 1.0
    rho0: float = 1.0

    @property
    def compression(self) -> float:
        """rho_2 / rho0 = ((gamma + 1)/(gamma - 1))^d."""
        return ((self.gamma + 1.0) / (self.gamma - 1.0)) ** self.d

    @property
    def rho_post(self) -> float:
        return self.rho0 * self.compression

    @property
    def u_post(self) -> float:
        return 0.5 * self.v_in**2

    @property
    def shock_speed(self) -> float:
        return 0.5 * (self.gamma - 1.0) * self.v_in

    def shock_radius(self, t: float) -> float:
        return self.shock_speed * t

    def rho_pre(self, r: np.ndarray, t: float) -> np.ndarray:
        """The converging cold flow ahead of the shock, rho0 (1 + v_in t / r)^(d-1)."""
        r = np.asarray(r, dtype=float)
        with np.errstate(divide="ignore"):
            return self.rho0 * (1.0 + self.v_in * t / r) ** (self.d - 1)

    def profile(self, r: np.ndarray, t: float) -> dict[str, np.ndarray]:
        """Density, radial velocity, specific energy and pressure at distances r >= 0."""
        r = np.asarray(r, dtype=float)
        inside = r < self.shock_radius(t)
        rho = np.where(inside, self.rho_post, self.rho_pre(np.where(inside, 1.0, r), t))
        v = np.where(inside, 0.0, -self.v_in)
        u = np.where(inside, self.u_post, 0.0)
        return {"rho": rho, "v": v, "u": u, "p": (self.gamma - 1.0) * rho * u}
