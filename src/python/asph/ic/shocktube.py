"""The shock tube (Sod by default) on equal-mass lattices, in 1, 2 or 3 dimensions.

The density jump is made by the spacing, not by the masses: the left state is a
near-cubic lattice with ``n_left`` columns in [0, x0); the right state a lattice whose
particle count makes the same particle mass give rho_r exactly, with its transverse rows
chosen as close to cubic cells as the integer counts allow.  Pressure sets the specific
internal energy u = P / ((gamma - 1) rho).
"""
from __future__ import annotations

import itertools

import numpy as np

from .. import SceneError
from ..scene import Scene
from .particles import GasParticles


def _lattice(lo: float, hi: float, counts: list[int], transverse: list[float]) -> np.ndarray:
    """Cell-centred lattice points of [lo, hi) x [0, L_t)... with the given counts."""
    axes = [lo + (np.arange(counts[0]) + 0.5) * (hi - lo) / counts[0]]
    for c, length in zip(counts[1:], transverse):
        axes.append((np.arange(c) + 0.5) * length / c)
    grid = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grid], axis=1)


def _right_counts(n_right: int, ideal: list[float]) -> list[int]:
    """Integer transverse counts near `ideal` whose product divides n_right."""
    best: tuple[float, list[int]] | None = None
    ranges = [range(max(1, int(np.floor(t)) - 2), int(np.ceil(t)) + 3) for t in ideal]
    for combo in itertools.product(*ranges):
        prod = int(np.prod(combo))
        if n_right % prod:
            continue
        cost = sum(abs(np.log(c / t)) for c, t in zip(combo, ideal))
        if best is None or cost < best[0]:
            best = (cost, list(combo))
    if best is None:
        raise SceneError(f"&shocktube: no transverse lattice near {ideal} divides the {n_right} right-state "
                         "particles; change n_left or the transverse box size")
    return best[1]


def shock_tube(scene: Scene) -> GasParticles:
    ndim = scene.ndim
    st = scene["shocktube"]
    gamma = scene["hydro"]["gamma"]
    size = scene["box"]["size"][:ndim]
    x0, length = st["x0"], size[0]
    transverse = list(size[1:])
    n_left = st["n_left"]

    dx_left = x0 / n_left
    t_left = [max(1, int(round(t / dx_left))) for t in transverse]
    cell_left = dx_left * float(np.prod([t / c for t, c in zip(transverse, t_left)]))
    mass = st["rho_l"] * cell_left
    n_right_f = st["rho_r"] * (length - x0) * float(np.prod(transverse)) / mass
    n_right = int(round(n_right_f))
    if n_right < 1 or abs(n_right_f - n_right) > 1e-6 * max(1.0, n_right_f):
        raise SceneError(
            f"&shocktube: equal-mass particles need an integer number of right-state particles, but "
            f"rho_r (L - x0) / m = {n_right_f:.6g} with n_left = {n_left}; choose n_left so that "
            f"n_left * rho_r (L - x0) / (rho_l x0) times the transverse rows is an integer")
    if ndim == 1:
        counts_right = [n_right]
    else:
        spacing_right = (mass / st["rho_r"]) ** (1.0 / ndim)
        t_right = _right_counts(n_right, [t / spacing_right for t in transverse])
        counts_right = [n_right // int(np.prod(t_right))] + t_right

    x = np.concatenate([_lattice(0.0, x0, [n_left] + t_left, transverse),
                        _lattice(x0, length, counts_right, transverse)])
    n = x.shape[0]
    left = x[:, 0] < x0
    rho = np.where(left, st["rho_l"], st["rho_r"])
    pres = np.where(left, st["p_l"], st["p_r"])
    v = np.zeros_like(x)
    v[:, 0] = np.where(left, st["v_l"], st["v_r"])
    m = np.full(n, mass)
    u = pres / ((gamma - 1.0) * rho)
    h = scene["smoothing"]["h_factor"] * (m / rho) ** (1.0 / ndim)
    ids = np.arange(1, n + 1, dtype=np.int64)
    return GasParticles(x=x, v=v, m=m, u=u, h=h, ids=ids)
