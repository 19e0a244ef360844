"""Error norms against reference solutions."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .reference import riemann
from .scene import Scene


@dataclass
class ShockTubeError:
    """Mean absolute errors over the particles with |x - x0| <= window."""

    rho: float
    velocity: float
    pressure: float
    particles: int

    def as_dict(self) -> dict[str, float]:
        return {"L1_rho": self.rho, "L1_v": self.velocity, "L1_P": self.pressure, "n_window": self.particles}


def shocktube_exact(scene: Scene, x: np.ndarray, t: float) -> dict[str, np.ndarray]:
    """The exact Riemann solution of the scene's shock tube at positions x (along x).

    In a periodic box the state also jumps at x = 0 (right state | left state); until the
    two problems' waves meet, the solution is the one of the nearer interface.
    """
    st = scene["shocktube"]
    gamma = scene["hydro"]["gamma"]
    left, right = (st["rho_l"], st["v_l"], st["p_l"]), (st["rho_r"], st["v_r"], st["p_r"])
    x = np.asarray(x, dtype=float)
    main = riemann.sample(x, t, st["x0"], left, right, gamma)
    if not scene["box"]["periodic"]:
        return main
    length = scene["box"]["size"][0]
    x0 = st["x0"]
    # distance to the interface at x0 vs to the one at 0 == length
    xi = np.where(x < 0.5 * x0, x, x - length)
    second = riemann.sample(xi, t, 0.0, right, left, gamma)
    use_second = (x < 0.5 * x0) | (x > 0.5 * (x0 + length))
    return {k: np.where(use_second, second[k], main[k]) for k in main}


def shocktube_l1(scene: Scene, x: np.ndarray, rho: np.ndarray, vx: np.ndarray, pressure: np.ndarray,
                 t: float, window: float = 0.5) -> ShockTubeError:
    """L1 errors of density, velocity and pressure within `window` of the interface.

    The window keeps the comparison away from the waves of the periodic box's second
    interface at x = 0 (at t = 0.2 in Sod they reach x = 0.26 and 1.63).
    """
    x0 = scene["shocktube"]["x0"]
    sel = np.abs(x - x0) <= window
    ex = shocktube_exact(scene, x[sel], t)
    return ShockTubeError(rho=float(np.mean(np.abs(rho[sel] - ex["rho"]))),
                          velocity=float(np.mean(np.abs(vx[sel] - ex["u"]))),
                          pressure=float(np.mean(np.abs(pressure[sel] - ex["p"]))),
                          particles=int(sel.sum()))
