"""Code units of the expanding runs (PHYSICS.md §1.6) and their physical values.

With ``expansion = 'eds'`` the engine works in comoving code units: length L = the box
side = 1, time 1/H0 (H0 = 1), velocity L H0, mean total comoving density 1 (so
4 pi G = 3/2), mass rho_crit,0 L^3 = 3 H0^2 L^3/(8 pi G).  The scene's ``&cosmology``
(``box_mpc``, ``hubble_h``) fixes their physical size; this module gives the numbers the
snapshots' ``/Units`` and ``/Cosmology`` groups carry and the conversions to Mpc, km/s,
K and solar masses.  The Fortran writer (asph_cosmology.f90, ``code_units``) computes the
same doubles with the same operations in the same order: keep the two in step.

Stored variables (snapshot ``a-scale exponent`` attributes): comoving position x (proper
a x), canonical momentum p = a^2 dx/dt (proper peculiar velocity p/a), u~ = a^2 e,
rho~ = a^3 rho.  In 1D and 2D a particle is a sheet or a rod: its mass per unit area or
length is m UnitMass / UnitLength^(3 - D).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .scene import Scene

MPC_CM = 3.0856775814913673e24   #: 1 Mpc in cm
KM_CM = 1.0e5
G_CGS = 6.67430e-8               #: CODATA 2018
PROTON_MASS_G = 1.67262192369e-24
BOLTZMANN_CGS = 1.380649e-16
SOLAR_MASS_G = 1.98847e33


@dataclass(frozen=True)
class CodeUnits:
    """The cgs values of the code units for a box of ``box_mpc`` Mpc and Hubble parameter h."""

    box_mpc: float
    hubble_h: float

    @property
    def length_cm(self) -> float:
        return self.box_mpc * MPC_CM

    @property
    def velocity_cm_s(self) -> float:
        return self.box_mpc * 100.0 * self.hubble_h * KM_CM

    @property
    def time_s(self) -> float:
        return self.length_cm / self.velocity_cm_s

    @property
    def mass_g(self) -> float:
        v = self.velocity_cm_s
        return 3.0 * v * v * self.length_cm / (8.0 * math.pi * G_CGS)

    @property
    def temperature_unit_k(self) -> float:
        """(m_p/k_B) (L H0)^2: T[K] = mu T_code this / a^2, T_code = (gamma - 1) u~ (§1.6)."""
        v = self.velocity_cm_s
        return PROTON_MASS_G / BOLTZMANN_CGS * v * v

    # -- conversions of code values at scale factor a ------------------------------
    def comoving_mpc(self, x: Any) -> np.ndarray:
        """Comoving positions in Mpc."""
        return np.asarray(x) * self.box_mpc

    def peculiar_kms(self, p: Any, a: float) -> np.ndarray:
        """Proper peculiar velocity u_pec = p/a in km/s."""
        return np.asarray(p) / a * (self.velocity_cm_s / KM_CM)

    def temperature_k(self, u: Any, a: float, gamma: float = 5.0 / 3.0, mu: float = 1.0) -> np.ndarray:
        """Gas temperature in K from u~: T = mu (m_p/k_B) (gamma - 1) u~ (L H0)^2 / a^2."""
        return mu * (gamma - 1.0) * np.asarray(u) * self.temperature_unit_k / a**2

    def mass_msun(self, m: Any, ndim: int = 3) -> np.ndarray:
        """Masses in solar masses (1D/2D: per Mpc^2 or per Mpc of the sheet or rod)."""
        per = (self.box_mpc) ** (3 - ndim)
        return np.asarray(m) * self.mass_g / SOLAR_MASS_G / per

    def proper_density_cgs(self, rho: Any, a: float) -> np.ndarray:
        """Proper density rho = rho~/a^3 in g/cm^3 (3D)."""
        return np.asarray(rho) * self.mass_g / self.length_cm**3 / a**3


def code_units(scene: Scene) -> CodeUnits:
    c = scene["cosmology"]
    return CodeUnits(box_mpc=float(c["box_mpc"]), hubble_h=float(c["hubble_h"]))


def snapshot_units(scene: Scene) -> tuple[dict[str, float] | None, dict[str, float] | None]:
    """The ``units`` and ``cosmology`` arguments of :func:`asph.snapshot.write_snapshot`
    for a scene: ``(None, None)`` in a static box (dimensionless units)."""
    if not scene.comoving:
        return None, None
    u = code_units(scene)
    c = scene["cosmology"]
    units = {"UnitLength_in_cm": u.length_cm, "UnitMass_in_g": u.mass_g,
             "UnitVelocity_in_cm_per_s": u.velocity_cm_s}
    cosmology = {"Omega0": 1.0, "OmegaLambda": 0.0, "HubbleParam": float(c["hubble_h"]),
                 "OmegaBaryon": float(c["omega_b"]), "Hubble": 1.0,
                 "Omega_dm": float(c["omega_dm"]), "Box size [Mpc]": float(c["box_mpc"]),
                 "Temperature unit [K]": u.temperature_unit_k}
    return units, cosmology
