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

With ``&zeldovich lattice = 'glass'`` the unperturbed positions q are instead a glass-like
set (`glass`: N^D points relaxed by a short-range repulsion from a seeded random start, no
lattice rows), displaced by the same map; real universes have no lattice rows.
"""
from __future__ import annotations

import itertools
from functools import lru_cache

import numpy as np

from .. import SceneError
from ..scene import Scene
from .particles import DMParticles, GasParticles, InitialParticles


def lattice(ndim: int, n_side: int) -> np.ndarray:
    """Cell-centred lattice points of the unit box, shape (n_side^ndim, ndim), in C order of (i, j, k)."""
    axis = (np.arange(n_side) + 0.5) / n_side
    grid = np.meshgrid(*([axis] * ndim), indexing="ij")
    return np.stack([g.ravel() for g in grid], axis=1)


@lru_cache(maxsize=4)
def glass(ndim: int, n_side: int, seed: int = 1, iterations: int = 80) -> np.ndarray:
    """A glass-like periodic point set in the unit box: n_side^ndim points (ndim 2 or 3),
    random (seeded: the same points every call) and then relaxed by `iterations` steps of
    overdamped motion under a short-range repulsion (1 - r/r_c)^2 r^ between pairs closer
    than r_c = 1.6 mean spacings, each point moving at most 0.1 spacing per step.  The
    result has no preferred direction and a nearly uniform density (rms of the nearest-
    neighbour distance 6 % of its mean in 2D, 5 % in 3D), like the glasses of cosmological ICs
    (White 1994), made here with a cell list in numpy.  Cached per arguments."""
    if ndim not in (2, 3):
        raise SceneError("lattice = 'glass' is for ndim = 2 or 3")
    if n_side < 6:
        raise SceneError("lattice = 'glass' needs n_side >= 6")
    npart = n_side**ndim
    spacing = 1.0 / n_side
    rng = np.random.default_rng(seed)
    x = rng.random((npart, ndim))
    rc = 1.6 * spacing
    nc = max(3, int(1.0 / rc))                 # cells of side >= r_c: neighbours lie in the 3^D block
    shape = (nc,) * ndim
    offsets = list(itertools.product((-1, 0, 1), repeat=ndim))
    for _ in range(iterations):
        cell = np.floor(x * nc).astype(np.int64) % nc
        cid = np.ravel_multi_index(tuple(cell.T), shape)
        order = np.argsort(cid, kind="stable")
        counts = np.bincount(cid, minlength=nc**ndim)
        start = np.cumsum(counts) - counts
        table = np.full((nc**ndim, int(counts.max())), -1, dtype=np.int64)
        table[cid[order], np.arange(npart) - start[cid[order]]] = order
        force = np.zeros_like(x)
        for off in offsets:
            js = table[np.ravel_multi_index(tuple(((cell + off) % nc).T), shape)]
            valid = js >= 0
            d = x[:, None, :] - x[np.where(valid, js, 0)]
            d -= np.round(d)                   # periodic minimum image
            r = np.sqrt(np.sum(d * d, axis=-1))
            near = valid & (r > 0.0) & (r < rc)
            w = np.where(near, (1.0 - r / rc) ** 2 / np.where(near, r, 1.0), 0.0)
            force += np.sum(w[..., None] * d, axis=1)
        f = np.sqrt(np.sum(force * force, axis=1))
        scale = 0.1 * spacing / max(float(np.median(f)), 1e-300)
        step = force * np.minimum(scale, 0.1 * spacing / np.maximum(f, 1e-300))[:, None]
        x = np.mod(x + step, 1.0)
    x[x >= 1.0] = 0.0
    x.setflags(write=False)                    # cached: callers share this array
    return x


def unperturbed(scene: Scene) -> np.ndarray:
    """The unperturbed positions q of the plane-wave ICs: the lattice, or with &zeldovich
    lattice = 'glass' the glass (`glass`), in id order."""
    ic = scene["scene"]["ic"]
    g = scene[ic]
    if ic == "zeldovich" and g["lattice"] == "glass":
        return glass(scene.ndim, int(g["n_side"]))
    return lattice(scene.ndim, int(g["n_side"]))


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
    q = unperturbed(scene)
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
