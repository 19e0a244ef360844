"""Noh's implosion (Noh 1987): cold uniform gas flowing at speed v_in toward a plane
(planar) or a point (radial: cylindrical in 2D, spherical in 3D).

A uniform lattice of n_side particles per unit length along every axis, density rho0,
energy u0 (cold), velocity -v_in toward the centre.  In a periodic box the gas converges
on the plane x = centre_x (planar) or the point `centre` (radial), the mirror plane
playing the wall; with reflecting walls (&box periodic = .false.) it flows into the wall
x = 0 (planar) or the corner at the origin (radial, the walls through it being symmetry
planes).  The exact solution is asph.reference.noh.
"""
from __future__ import annotations

import numpy as np

from .. import SceneError
from ..scene import Scene
from .particles import GasParticles


def noh(scene: Scene) -> GasParticles:
    """The Noh initial conditions of a scene with ic = 'noh'."""
    g = scene["noh"]
    ndim = scene.ndim
    size = np.asarray(scene["box"]["size"][:ndim], dtype=float)
    counts = [int(round(g["n_side"] * s)) for s in size]
    if min(counts) < 1:
        raise SceneError(f"&noh n_side = {g['n_side']}: fewer than one particle along an axis of the box")
    axes = [(np.arange(c) + 0.5) * (s / c) for c, s in zip(counts, size)]
    x = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
    n = x.shape[0]
    centre = np.asarray(g["centre"][:ndim], dtype=float)
    if not scene["box"]["periodic"]:
        centre = np.zeros(ndim)                   # the wall x = 0, or the corner at the origin
    d = x - centre
    v = np.zeros_like(x)
    if g["geometry"] == "planar":
        v[:, 0] = -g["v_in"] * np.sign(d[:, 0])
    else:
        r = np.sqrt(np.sum(d**2, axis=1))
        inside = r > 0.0
        v[inside] = -g["v_in"] * d[inside] / r[inside, None]
    volume = float(np.prod(size))
    m = np.full(n, g["rho0"] * volume / n)
    u = np.full(n, g["u0"])
    h = scene["smoothing"]["h_factor"] * (m / g["rho0"]) ** (1.0 / ndim)
    return GasParticles(x=x, v=v, m=m, u=u, h=h, ids=np.arange(1, n + 1, dtype=np.int64))
