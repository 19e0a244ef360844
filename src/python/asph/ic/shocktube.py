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
    if scene["shocktube"]["lattice"] == "displaced":
        return displaced_shock_tube(scene)
    ndim = scene.ndim
    st = scene["shocktube"]
    if any(st["normal"][1:ndim]) or st["normal"][0] != 1.0:
        raise SceneError("&shocktube normal other than the x axis needs lattice = 'displaced'")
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


def tube_geometry(scene: Scene) -> tuple[np.ndarray, float]:
    """The unit normal and the tube's length (the period along the normal)."""
    ndim = scene.ndim
    st = scene["shocktube"]
    size = np.asarray(scene["box"]["size"][:ndim], dtype=float)
    if st["lattice"] == "blocks":
        normal = np.zeros(ndim)
        normal[0] = 1.0
        return normal, float(size[0])
    k = np.asarray(st["normal"][:ndim], dtype=float) / size
    return k / np.linalg.norm(k), float(1.0 / np.linalg.norm(k))


def normal_coordinate(scene: Scene, x: np.ndarray) -> np.ndarray:
    """Position along the tube's normal, in [0, length)."""
    normal, length = tube_geometry(scene)
    return np.mod(x @ normal, length)


def displaced_shock_tube(scene: Scene) -> GasParticles:
    """One uniform lattice, displaced along the normal by the map that gives equal-mass
    particles the densities rho_l on [0, x0) and rho_r on [x0, length) of the normal
    coordinate (a Lagrangian map like the Zel'dovich one).  ASPH tensors start as the
    lattice deformation: H = h0 F, F = I + (ds_x/ds_q - 1) n n^T."""
    ndim = scene.ndim
    st = scene["shocktube"]
    gamma = scene["hydro"]["gamma"]
    if not scene["box"]["periodic"]:
        raise SceneError("&shocktube lattice = 'displaced' needs a periodic box")
    normal_int = np.asarray(st["normal"][:ndim])
    if np.any(normal_int != np.round(normal_int)) or not np.any(normal_int):
        raise SceneError("&shocktube normal must be integers (multiples of 2 pi / L), not all zero")
    size = np.asarray(scene["box"]["size"][:ndim], dtype=float)
    normal, length = tube_geometry(scene)
    x0 = st["x0"]
    if not 0.0 < x0 < length:
        raise SceneError(f"&shocktube x0 = {x0} must lie inside the tube (0, {length:.6g}) along the normal")
    counts = [max(1, int(round(st["n_lattice"] * L))) for L in size]
    axes = [(np.arange(c) + 0.5) * L / c for c, L in zip(counts, size)]
    q = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, ndim)
    rho_l, rho_r = st["rho_l"], st["rho_r"]
    rho_bar = (rho_l * x0 + rho_r * (length - x0)) / length
    s_q = np.mod(q @ normal, length)
    s_c = x0 * rho_l / rho_bar                       # Lagrangian position of the interface
    left = s_q < s_c
    s_x = np.where(left, s_q * rho_bar / rho_l, x0 + (rho_bar * s_q - rho_l * x0) / rho_r)
    x = np.mod(q + (s_x - s_q)[:, None] * normal, size)
    n = x.shape[0]
    rho = np.where(left, rho_l, rho_r)
    m = np.full(n, rho_bar * float(np.prod(size)) / n)
    v = np.where(left, st["v_l"], st["v_r"])[:, None] * normal
    u = np.where(left, st["p_l"], st["p_r"]) / ((gamma - 1.0) * rho)
    h_factor = scene["smoothing"]["h_factor"]
    h = h_factor * (m / rho) ** (1.0 / ndim)
    h0 = h_factor * float(np.prod(size / counts)) ** (1.0 / ndim)
    stretch = np.where(left, rho_bar / rho_l, rho_bar / rho_r)
    nn = np.outer(normal, normal)
    H = h0 * (np.eye(ndim)[None, :, :] + (stretch - 1.0)[:, None, None] * nn[None, :, :])
    return GasParticles(x=x, v=v, m=m, u=u, h=h, ids=np.arange(1, n + 1, dtype=np.int64), H=H)
