"""The point explosion (Sedov-Taylor) in 2D or 3D: energy E put into cold, uniform gas.

A cubic (square) lattice of ``n_side`` particles per side fills the box at density
``rho0``; every particle has the cold background energy ``u_background``.  The blast
energy is shared among the particles within ``r_inject`` lattice spacings of the box
centre with Gaussian weights exp(-r^2/h^2) (h the lattice h), as internal energy: the
total energy E is exact.  The reference solution is asph.reference.sedov.
"""
from __future__ import annotations

import numpy as np

from .. import SceneError
from ..scene import Scene
from .particles import GasParticles


def sedov(scene: Scene) -> GasParticles:
    ndim = scene.ndim
    if ndim not in (2, 3):
        raise SceneError(f"ic = 'sedov' is a 2D or 3D set-up (&scene ndim = {ndim})")
    sd = scene["sedov"]
    size = np.asarray(scene["box"]["size"][:ndim], dtype=float)
    if np.any(np.abs(size - size[0]) > 1e-12 * size[0]):
        raise SceneError(f"ic = 'sedov' needs a cubic (square) box, not {list(size)}")
    n = int(sd["n_side"])
    if n < 8:
        raise SceneError(f"&sedov n_side = {n}: at least 8 particles per side")
    if not (sd["rho0"] > 0 and sd["energy"] > 0 and sd["u_background"] > 0 and sd["r_inject"] > 0):
        raise SceneError("&sedov rho0, energy, u_background and r_inject must be positive")
    dx = size[0] / n
    axes = [(np.arange(n) + 0.5) * dx for _ in range(ndim)]
    grid = np.meshgrid(*axes, indexing="ij")
    x = np.stack([g.ravel() for g in grid], axis=1)
    m = np.full(x.shape[0], sd["rho0"] * dx**ndim)
    h0 = scene["smoothing"]["h_factor"] * dx
    r2 = np.sum((x - 0.5 * size) ** 2, axis=1)
    inside = r2 < (sd["r_inject"] * dx) ** 2
    if not inside.any():
        raise SceneError("&sedov r_inject is smaller than the lattice: no particle receives the energy")
    weight = np.where(inside, np.exp(-r2 / h0**2), 0.0)
    u = np.full(x.shape[0], float(sd["u_background"]))
    # E = sum m u: the background's share stays, the blast's is shared by the weights
    u += sd["energy"] * weight / (m * weight).sum()
    return GasParticles(x=x, v=np.zeros_like(x), m=m, u=u, h=np.full(x.shape[0], h0),
                        ids=np.arange(1, x.shape[0] + 1, dtype=np.int64))
