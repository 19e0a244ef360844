"""Gaussian random field initial conditions (ic = 'gaussian_field'): the 2D Hot-Dark-Matter
universe of Paper I (PHYSICS.md §7), and the same recipe in 1D and 3D.

Field (PHYSICS.md §7.2-7.4), in box units (L = 1, H0 = 1, EdS, D = a):

* integer wave vectors n, k_n = 2 pi n; modes n_min <= |n| <= n_max (circular cut), below
  the Nyquist frequency of the lattice (n_side / 2, excluded);
* the dimensionless power per ln k, the same in every dimension ("equal rms for equal
  scale", §7.2-7.3):  Delta^2(k) = A (k/k_D)^(3 + index) T^2(k), with the HDM transfer
  function T^2 = 10^(-2 (k/k_D)^(3/2)), k_D = 2 pi / lambda_D, lambda_D = 13 (Omega h^2)^-1
  Mpc (spectrum = 'hdm'), or T = 1 (spectrum = 'power_law');
* per mode <|delta_n|^2> = Delta^2(k_n) / (S_D |n|^D), S_D = 2, 2 pi, 4 pi (1D, 2D, 3D), so
  that sigma^2 = sum_n <|delta_n|^2> = int Delta^2 dln k;  delta_n = s_n (g1 + i g2),
  <|delta_n|^2> = 2 s_n^2 (amplitudes = 'gaussian'), or |delta_n| = sqrt(<|delta_n|^2>) with a
  uniform random phase (amplitudes = 'fixed', Paper I's "plane waves with random phases");
  delta_{-n} = conj(delta_n), delta_0 = 0;
* A fixes sigma at a = 1 over the included modes: of the realised field (normalise =
  'realised', the recipe of §7.3) or its expectation (normalise = 'expected');
* the random numbers are drawn mode by mode on the fixed cube -n_max..n_max from
  numpy's PCG64 seeded with `seed`, in an order that does not depend on the lattice or on
  the MPI ranks: every rank makes the same field, and the same seed gives the same
  universe at every n_side (the modes below both Nyquist limits are identical).

Particles (§7.4 steps 2-4): the displacement at a = 1, psi_n = i k_n delta_n / |k_n|^2
(delta = -div_q psi), evaluated exactly at the cell-centred lattice sites q = (j + 1/2)/N
by an inverse FFT on the lattice itself; x = q + a psi(q), p = a^2 dx/dt = a^(3/2) psi(q)
(growing mode, D = a, f = 1); the deformation F = dx/dq = I + a d psi/dq (spectral, symmetric
because psi is a gradient) gives the gas density rho = rho_bar / det F and ASPH's initial
H = h0 F (h0 = h_factor x the gas lattice spacing, as the plane-wave pancakes, §3.3); cold
isentropic gas u~ = u_i (rho/rho_bar)^(2/3), u_i from `temperature_k` at a_start.

Layouts: 'shared' (Paper I's best-supported reading, §7.1): one n_side^D lattice, every
gas_stride-th site in each direction gas, the rest dark matter, all of equal mass 1/N^D
(omega_b must then be gas_stride^-D); 'separate': n_side^D dark matter and (n_side /
gas_stride)^D gas on their own lattices (masses omega/N per species), the same psi.
Ids: gas 1..N_gas (C order of its lattice), dark matter N_gas + 1.. (C order of the
remaining sites, or of the DM lattice).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import SceneError
from ..scene import Scene
from .cosmological import lattice
from .particles import DMParticles, GasParticles, InitialParticles

#: Surface of the unit sphere in D dimensions counted as in the mode sum: 1D has the two
#: points +-n per |n|.
SPHERE = {1: 2.0, 2: 2.0 * np.pi, 3: 4.0 * np.pi}


def damping_length(scene: Scene) -> float:
    """lambda_D in box units: &gaussian_field damping_mpc, or 13 (Omega h^2)^-1 Mpc (Omega = 1)."""
    g = scene["gaussian_field"]
    lam_mpc = float(g["damping_mpc"]) or 13.0 / float(scene["cosmology"]["hubble_h"]) ** 2
    return lam_mpc / float(scene["cosmology"]["box_mpc"])


def delta2_shape(scene: Scene, nmag: np.ndarray) -> np.ndarray:
    """Delta^2(k) up to its amplitude at |n| = nmag (k = 2 pi nmag): (k/k_D)^(3 + index) T^2."""
    g = scene["gaussian_field"]
    y = np.asarray(nmag, dtype=float) * damping_length(scene)      # k/k_D = |n| lambda_D / L
    shape = y ** (3.0 + float(g["index"]))
    if g["spectrum"] == "hdm":
        shape = shape * 10.0 ** (-2.0 * y**1.5)
    return shape


def mode_variance_shape(scene: Scene, nmag: np.ndarray) -> np.ndarray:
    """<|delta_n|^2> up to the amplitude: Delta^2 / (S_D |n|^D)."""
    ndim = scene.ndim
    return delta2_shape(scene, nmag) / (SPHERE[ndim] * np.asarray(nmag, dtype=float) ** ndim)


def mode_cut(scene: Scene) -> tuple[int, int]:
    """(n_min, n_top): the included |n| range; n_top = min(n_max, largest |n| below Nyquist)."""
    g = scene["gaussian_field"]
    nyquist = int(g["n_side"]) // 2
    return int(g["n_min"]), min(int(g["n_max"]), nyquist - 1)


@dataclass
class Field:
    """The linear field at a = 1 on the lattice: delta_n on the FFT grid (full complex,
    Hermitian), the displacement psi (ndim, N, ...) and its gradient dpsi_i/dq_j."""

    delta_k: np.ndarray
    psi: np.ndarray
    dpsi: np.ndarray
    amplitude: float          # A of Delta^2 = A (k/k_D)^(3+n) T^2
    sigma: float              # rms delta at a = 1 of the realised field (included modes)
    sigma_expected: float     # its expectation
    modes: int                # independent (half-space) modes included


def _draw(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mode vectors (m, ndim) of the half space (first nonzero component positive), their
    complex delta_n before normalisation and their variance shape."""
    g = scene["gaussian_field"]
    ndim = scene.ndim
    nmax_draw = int(g["n_max"])
    side = 2 * nmax_draw + 1
    if side**ndim > 64_000_000:
        raise SceneError(f"&gaussian_field n_max = {nmax_draw} in {ndim}D draws {side}^{ndim} modes: too many "
                         "(lower n_max; above |n| ~ 10 the HDM spectrum carries no power)")
    rng = np.random.Generator(np.random.PCG64(int(g["seed"])))
    # two numbers per mode of the cube -n_max..n_max, in C order: independent of n_side
    draws = rng.standard_normal((2,) + (side,) * ndim)
    axes = np.meshgrid(*([np.arange(-nmax_draw, nmax_draw + 1)] * ndim), indexing="ij")
    nvec = np.stack([a.ravel() for a in axes], axis=1)
    g1, g2 = draws[0].ravel(), draws[1].ravel()
    # half space: the first nonzero component positive; its conjugate partner is implied
    first = np.zeros(nvec.shape[0], dtype=np.int64)
    for d in reversed(range(ndim)):
        first = np.where(nvec[:, d] != 0, nvec[:, d], first)
    nmag = np.sqrt(np.sum(nvec.astype(float) ** 2, axis=1))
    n_min, n_top = mode_cut(scene)
    keep = (first > 0) & (nmag >= n_min) & (nmag <= n_top) & np.all(np.abs(nvec) < int(g["n_side"]) // 2, axis=1)
    nvec, g1, g2, nmag = nvec[keep], g1[keep], g2[keep], nmag[keep]
    var = mode_variance_shape(scene, nmag)
    if g["amplitudes"] == "gaussian":
        delta = np.sqrt(0.5 * var) * (g1 + 1j * g2)
    else:   # fixed amplitude, uniform phase from the same draw (the angle of g1 + i g2)
        delta = np.sqrt(var) * np.exp(1j * np.arctan2(g2, g1))
    return nvec, delta, var


def make_field(scene: Scene) -> Field:
    """The normalised linear field at a = 1 (module docstring)."""
    g = scene["gaussian_field"]
    ndim = scene.ndim
    N = int(g["n_side"])
    nvec, delta, var = _draw(scene)
    if not nvec.shape[0]:
        raise SceneError("&gaussian_field: no mode lies in n_min <= |n| <= n_max below the lattice's Nyquist "
                         "frequency")
    # both members of each pair count in sigma^2 = sum over all n of |delta_n|^2
    realised2 = 2.0 * float(np.sum(np.abs(delta) ** 2))
    expected2 = 2.0 * float(np.sum(var))
    target = float(g["sigma"])
    scale = target / np.sqrt(realised2 if g["normalise"] == "realised" else expected2)
    delta = delta * scale
    grid = np.zeros((N,) * ndim, dtype=np.complex128)
    idx = tuple(np.mod(nvec[:, d], N) for d in range(ndim))
    conj = tuple(np.mod(-nvec[:, d], N) for d in range(ndim))
    grid[idx] = delta
    grid[conj] = np.conj(delta)
    # the lattice sites are cell centred: q_j = (j + 1/2)/N, so shift each mode by half a cell
    freqs = np.meshgrid(*([np.fft.fftfreq(N, d=1.0 / N)] * ndim), indexing="ij")   # integer n per axis
    phase = np.exp(1j * np.pi * sum(f for f in freqs) / N)
    k = [2.0 * np.pi * f for f in freqs]
    k2 = sum(kk**2 for kk in k)
    k2.flat[0] = 1.0
    shifted = grid * phase
    # delta(x) = sum_n delta_n exp(i k.x) is N^D ifft's normalisation
    psi = np.stack([np.real(np.fft.ifftn(1j * k[d] / k2 * shifted)) * N**ndim for d in range(ndim)])
    dpsi = np.empty((ndim, ndim) + (N,) * ndim)
    for i in range(ndim):
        for j in range(i, ndim):
            v = np.real(np.fft.ifftn(-k[i] * k[j] / k2 * shifted)) * N**ndim
            dpsi[i, j] = v
            dpsi[j, i] = v
    return Field(delta_k=grid, psi=psi, dpsi=dpsi, amplitude=scale**2,   # var was the shape with A = 1
                 sigma=scale * np.sqrt(realised2),
                 sigma_expected=scale * np.sqrt(expected2), modes=int(nvec.shape[0]))


def layout_indices(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Flat lattice indices (C order of the n_side^D lattice) of the gas and of the dark
    matter for layout = 'shared' (gas on every gas_stride-th site per direction, the first
    site at index gas_stride // 2 so that the gas sits centred among its DM neighbours)."""
    g = scene["gaussian_field"]
    ndim, N, s = scene.ndim, int(g["n_side"]), int(g["gas_stride"])
    sub = np.zeros((N,) * ndim, dtype=bool)
    sl = tuple(slice(s // 2, None, s) for _ in range(ndim))
    sub[sl] = True
    flat = sub.ravel()
    return np.flatnonzero(flat), np.flatnonzero(~flat)


def lagrangian_positions(scene: Scene, ids: np.ndarray) -> np.ndarray:
    """Lattice sites q (n, ndim) of particles from their ids (gas 1..N_gas, DM after)."""
    g = scene["gaussian_field"]
    ndim, N, s = scene.ndim, int(g["n_side"]), int(g["gas_stride"])
    ids = np.asarray(ids, dtype=np.int64)
    if g["layout"] == "shared":
        gi, di = layout_indices(scene)
        sites = np.concatenate([gi, di])
        return lattice(ndim, N)[sites[ids - 1]]
    n_gas = (N // s) ** ndim
    out = np.empty((ids.size, ndim))
    gas = ids <= n_gas
    out[gas] = lattice(ndim, N // s)[ids[gas] - 1]
    out[~gas] = lattice(ndim, N)[ids[~gas] - n_gas - 1]
    return out


def _sample(arr: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Trilinear (CIC) interpolation of a periodic cell-centred lattice array at q (for
    the 'separate' gas lattice, whose sites fall between the field's)."""
    N = arr.shape[-1]
    ndim = q.shape[1]
    s = q * N - 0.5
    i0 = np.floor(s).astype(np.int64)
    fr = s - i0
    out = np.zeros(arr.shape[: arr.ndim - ndim] + (q.shape[0],))
    for corner in np.ndindex(*(2,) * ndim):
        w = np.ones(q.shape[0])
        idx = []
        for d, c in enumerate(corner):
            w = w * (fr[:, d] if c else 1.0 - fr[:, d])
            idx.append(np.mod(i0[:, d] + c, N))
        out = out + arr[(Ellipsis,) + tuple(idx)] * w
    return out


def gaussian_field(scene: Scene) -> InitialParticles:
    """The particles of ic = 'gaussian_field' (module docstring)."""
    from ..units import code_units
    g = scene["gaussian_field"]
    ndim, N, s = scene.ndim, int(g["n_side"]), int(g["gas_stride"])
    a = float(scene["time"]["a_start"])
    if not a > 0.0:
        raise SceneError("ic = 'gaussian_field' needs &time a_start > 0 (the scale factor of the initial conditions)")
    field = make_field(scene)
    cosmo = scene["cosmology"]
    omega_b, omega_dm = float(cosmo["omega_b"]), float(cosmo["omega_dm"])
    hydro = scene["physics"]["hydro"] != "none"
    psi_flat = field.psi.reshape(ndim, -1).T                       # (N^D, ndim), C order of the lattice
    dpsi_flat = field.dpsi.reshape(ndim, ndim, -1).transpose(2, 0, 1)
    q_all = lattice(ndim, N)
    if g["layout"] == "shared":
        gi, di = layout_indices(scene)
        q_gas, psi_gas, dpsi_gas = q_all[gi], psi_flat[gi], dpsi_flat[gi]
        q_dm, psi_dm = q_all[di], psi_flat[di]
        m_gas = np.full(gi.size, 1.0 / N**ndim)
        m_dm = np.full(di.size, 1.0 / N**ndim)
    else:
        q_gas = lattice(ndim, N // s)
        psi_gas = _sample(field.psi, q_gas).T
        dpsi_gas = _sample(field.dpsi, q_gas).transpose(2, 0, 1)
        q_dm, psi_dm = q_all, psi_flat
        m_gas = np.full(q_gas.shape[0], omega_b / q_gas.shape[0])
        m_dm = np.full(q_dm.shape[0], omega_dm / q_dm.shape[0])

    def place(q: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.mod(q + a * psi, 1.0)
        x[x >= 1.0] = 0.0                                          # np.mod can round up to 1
        return x, a**1.5 * psi                                     # p = a^2 dx/dt, D = a

    out = InitialParticles()
    n_gas = q_gas.shape[0]
    if hydro:
        x, p = place(q_gas, psi_gas)
        F = np.eye(ndim)[None, :, :] + a * dpsi_gas
        det = np.linalg.det(F)
        if not np.all(det > 0.0):
            raise SceneError("&gaussian_field: the Zel'dovich map has already crossed shells at a_start "
                             f"(min det F = {det.min():.3g}); start earlier or lower sigma")
        contrast = 1.0 / det
        gamma = float(scene["hydro"]["gamma"])
        u_i = float(g["temperature_k"]) * a**2 / ((gamma - 1.0) * code_units(scene).temperature_unit_k)
        u = u_i * contrast ** (2.0 / 3.0)
        rho = omega_b * contrast
        h_factor = float(scene["smoothing"]["h_factor"])
        h = h_factor * (m_gas / rho) ** (1.0 / ndim)
        H = None
        if scene["physics"]["hydro"] == "asph":
            # PHYSICS.md §7.4 step 4, §3.3: H = h0 F, h0 = h_factor x the gas lattice spacing
            H = (h_factor * s / N) * F
        out.gas = GasParticles(x=x, v=p, m=m_gas, u=u, h=h, ids=np.arange(1, n_gas + 1, dtype=np.int64), H=H)
    if scene["physics"]["dark_matter"]:
        x, p = place(q_dm, psi_dm)
        out.dm = DMParticles(x=x, v=p, m=m_dm,
                             ids=np.arange(n_gas + 1, n_gas + q_dm.shape[0] + 1, dtype=np.int64))
    return out


def describe(scene: Scene) -> str:
    """One line about the field (printed by `asph ic`/`run` and used in figure titles)."""
    f = make_field(scene)
    g = scene["gaussian_field"]
    n_min, n_top = mode_cut(scene)
    return (f"gaussian_field: {g['spectrum']} spectrum (index {g['index']:g}, lambda_D = "
            f"{damping_length(scene) * scene['cosmology']['box_mpc']:.3g} Mpc), {f.modes} independent modes "
            f"{n_min} <= |n| <= {n_top}, sigma(a=1) = {f.sigma:.4g} (expected {f.sigma_expected:.4g}), "
            f"seed {g['seed']}, {g['amplitudes']} amplitudes")
