"""Cosmological plane-wave initial conditions in the code variables of PHYSICS.md §1.3, §1.6.

A square (cubic) lattice q = (j + 1/2) L/N per dimension, L = 1, displaced by the
Zel'dovich growing mode of one plane wave k = 2 pi n / L (n integer, so the wave is
periodic in the box), in an Einstein-de Sitter background at a = a_start (H0 = 1):

    phase = k . (q - q_c)                  (ic = 'zeldovich', caustic on the plane through q_c)
          = k . q + phase0                 (ic = 'linear_mode')
    b     = a_start / a_c                  ('linear_mode': b = amplitude, a_c = a_start / b)
    x     = q - (b/|k|) k^ sin(phase)                  (PHYSICS.md §5.2, §5.5)
    p     = a^2 dx/dt = -(a_start^(3/2) / (a_c |k|)) k^ sin(phase)
    rho~/rho~bar = 1 / (1 - b cos(phase))

Dark matter (``dark_matter``) and gas (``hydro`` not 'none') sit on the same lattice with
equal particle masses per species, m = omega_species / N^D (so the masses add up to the
mean total density 1); the gas is cold and isentropic, u~ = u_start (rho/rho_bar)^(2/3)
(§5.3), with h from the gas density; with hydro = 'asph' the gas also gets the initial
length tensors H = h0 F of §3.3 (F = dx/dq = I - b cos(phase) k^ k^T, h0 = h_factor L/N).
Ids: gas 1..N^D, dark matter N^D + 1...
"""
from __future__ import annotations

import numpy as np

from .. import SceneError
from ..scene import Scene
from .particles import DMParticles, GasParticles, InitialParticles


def lattice(ndim: int, n_side: int) -> np.ndarray:
    """Cell-centred lattice points of the unit box, shape (n_side^ndim, ndim), in C order of (i, j, k)."""
    axis = (np.arange(n_side) + 0.5) / n_side
    grid = np.meshgrid(*([axis] * ndim), indexing="ij")
    return np.stack([g.ravel() for g in grid], axis=1)


def plane_wave(scene: Scene) -> InitialParticles:
    """The particles of ic = 'zeldovich' or 'linear_mode'."""
    ic = scene["scene"]["ic"]
    g = scene[ic]
    ndim = scene.ndim
    a = float(scene["time"]["a_start"])
    if not a > 0.0:
        raise SceneError(f"ic = '{ic}' needs &time a_start > 0 (the scale factor of the initial conditions)")
    n = np.asarray(g["wavevector"][:ndim], dtype=np.float64)
    k = 2.0 * np.pi * n
    kmag = float(np.linalg.norm(k))
    khat = k / kmag
    q = lattice(ndim, int(g["n_side"]))
    if ic == "zeldovich":
        a_c = float(g["a_c"])
        phase = (q - np.asarray(g["centre"][:ndim])) @ k
    else:
        a_c = a / float(g["amplitude"])
        phase = q @ k + float(g["phase"])
    b = a / a_c
    s = np.sin(phase)
    x = np.mod(q - (b / kmag) * s[:, None] * khat, 1.0)
    x[x >= 1.0] = 0.0                       # np.mod can round up to 1
    p = -(a**1.5 / (a_c * kmag)) * s[:, None] * khat
    contrast = 1.0 / (1.0 - b * np.cos(phase))
    npart = q.shape[0]
    cosmo = scene["cosmology"]
    out = InitialParticles()
    if scene["physics"]["hydro"] != "none":
        m = np.full(npart, float(cosmo["omega_b"]) / npart)
        rho = float(cosmo["omega_b"]) * contrast
        u = float(g["u_start"]) * contrast ** (2.0 / 3.0)
        h = scene["smoothing"]["h_factor"] * (m / rho) ** (1.0 / ndim)
        H = None
        if scene["physics"]["hydro"] == "asph":
            # PHYSICS.md §3.3: H = h0 F, F = dx/dq = I - b cos(phase) k^ k^T, h0 = h_factor x
            # lattice spacing: the lattice's own deformation (volume h_factor^D m / rho, as h)
            h0 = scene["smoothing"]["h_factor"] / int(g["n_side"])
            H = h0 * (np.eye(ndim)[None, :, :]
                      - (b * np.cos(phase))[:, None, None] * np.outer(khat, khat)[None, :, :])
        out.gas = GasParticles(x=x.copy(), v=p.copy(), m=m, u=u, h=h,
                               ids=np.arange(1, npart + 1, dtype=np.int64), H=H)
    if scene["physics"]["dark_matter"]:
        out.dm = DMParticles(x=x.copy(), v=p.copy(), m=np.full(npart, float(cosmo["omega_dm"]) / npart),
                             ids=np.arange(npart + 1, 2 * npart + 1, dtype=np.int64))
    return out
