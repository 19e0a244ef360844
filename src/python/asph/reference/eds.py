"""Einstein-de Sitter background: superconformal time and leapfrog factors (PHYSICS.md §1.1, §1.4).

Closed forms, written directly from the formulas (H(a) = H0 a^{-3/2}, dt = a^{1/2} da / H0):

* superconformal time   tau(a) = ∫ dt/a^2 = -(2/H0) a^{-1/2}     (tau -> 0 as a -> infinity)
* inverse               a(tau) = 4 / (H0 tau)^2,  tau < 0
* drift factor          F_drift(a1, a2)  = ∫_{a1}^{a2} dt/a^2 = (2/H0)(a1^{-1/2} - a2^{-1/2})
                        (also the hydro-kick and energy factor for gamma = 5/3)
* gravity kick factor   F_kick,g(a1, a2) = ∫_{a1}^{a2} dt/a = ∫ a dtau = (2/H0)(a2^{1/2} - a1^{1/2})
* cosmic time           t(a) = (2/(3 H0)) a^{3/2}

These are the independent truth against which the Fortran integrator is tested. Default
code units (PHYSICS.md §1.6): H0 = 1.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["hubble", "t_of_a", "tau_of_a", "a_of_tau", "drift_factor", "gravity_kick_factor",
           "hydro_kick_factor"]


def _positive(a: ArrayLike, name: str = "a") -> NDArray[np.float64]:
    arr = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ValueError(f"EdS: the scale factor {name} must be finite and > 0")
    return arr


def _out(x: NDArray[np.float64]) -> NDArray[np.float64] | float:
    return float(x) if x.ndim == 0 else x


def hubble(a: ArrayLike, h0: float = 1.0) -> NDArray[np.float64] | float:
    """Hubble rate H(a) = H0 a^{-3/2} (PHYSICS.md §1.1)."""
    return _out(h0 * _positive(a) ** -1.5)


def t_of_a(a: ArrayLike, h0: float = 1.0) -> NDArray[np.float64] | float:
    """Cosmic time t(a) = (2/(3 H0)) a^{3/2} (EdS, a = (t/t0)^{2/3}, t0 = 2/(3 H0))."""
    return _out(2.0 / (3.0 * h0) * _positive(a) ** 1.5)


def tau_of_a(a: ArrayLike, h0: float = 1.0) -> NDArray[np.float64] | float:
    """Superconformal time tau(a) = -2 a^{-1/2} / H0 (PHYSICS.md §1.1)."""
    return _out(-2.0 / h0 * _positive(a) ** -0.5)


def a_of_tau(tau: ArrayLike, h0: float = 1.0) -> NDArray[np.float64] | float:
    """Scale factor a(tau) = 4/(H0 tau)^2 for tau < 0 (inverse of :func:`tau_of_a`)."""
    t = np.asarray(tau, dtype=np.float64)
    if not np.all(np.isfinite(t)) or np.any(t >= 0.0):
        raise ValueError("EdS: superconformal time tau must be finite and < 0")
    return _out(4.0 / (h0 * t) ** 2)


def drift_factor(a1: ArrayLike, a2: ArrayLike, h0: float = 1.0) -> NDArray[np.float64] | float:
    """Drift factor ∫_{a1}^{a2} dt/a^2 = (2/H0)(a1^{-1/2} - a2^{-1/2}) (PHYSICS.md §1.4)."""
    return _out(2.0 / h0 * (_positive(a1, "a1") ** -0.5 - _positive(a2, "a2") ** -0.5))


def gravity_kick_factor(a1: ArrayLike, a2: ArrayLike,
                        h0: float = 1.0) -> NDArray[np.float64] | float:
    """Gravity kick factor ∫_{a1}^{a2} dt/a = (2/H0)(a2^{1/2} - a1^{1/2}) (PHYSICS.md §1.4)."""
    return _out(2.0 / h0 * (_positive(a2, "a2") ** 0.5 - _positive(a1, "a1") ** 0.5))


def hydro_kick_factor(a1: ArrayLike, a2: ArrayLike, h0: float = 1.0) -> NDArray[np.float64] | float:
    """Hydro kick factor ∫ dt/a^{3(gamma-1)}; equals the drift factor for gamma = 5/3 (§1.4)."""
    return drift_factor(a1, a2, h0)
