"""Post-processing of the 2D Hot-Dark-Matter universe (Paper I §5, PHYSICS.md §7): arrays
in, numbers out (it never runs the engine).

* :func:`power_spectrum`: P(|n|) of particles (CIC on a periodic mesh, numpy FFT, the CIC
  window divided out), in the convention of asph.ic.gaussian_field: delta(x) = sum_n
  delta_n exp(i k_n.x), P = mean |delta_n|^2 over the shell round(|n|) = n;
* :func:`linear_power`: the expected P(|n|) of the scene's field at a (D = a);
* temperatures in the paper's unit T / 2.57e9 K and its bins (:data:`T_BINS`);
* :func:`find_pancake` and :func:`fit_pancake`: the most massive thin shocked sheet of
  the gas and its 1D fit (shock, wavelength and drift from the gas velocity profile
  along its normal, as Paper I did) with the 1D reference (asph.reference.pancake1d);
* :func:`layzer_irvine_snapshots`: the cosmic-energy residual (PHYSICS.md §8.1) from the
  snapshots;
* :func:`health`: NaN, H positive definite within its limits, energies, per snapshot.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .scene import Scene

#: Paper I's temperature unit for the HDM run (its Figs. 3-4): T[K] / 2.57e9
T_UNIT_K = 2.57e9
#: bin edges in that unit (Paper I's symbols are by decade; the lowest bin is the
#: unshocked gas)
T_BINS = (0.0, 1e-5, 1e-4, 1e-3, 1e-2, np.inf)
T_LABELS = ("< 1e-5", "1e-5 - 1e-4", "1e-4 - 1e-3", "1e-3 - 1e-2", "> 1e-2")
#: gas hotter than this (paper units, 2.57e5 K) counts as shocked: the cold Zel'dovich
#: infall stays below ~1e3 K adiabatically (a factor ~(rho/rho_i)^(2/3) above 100 K)
SHOCKED_T = 1e-4


# ----------------------------------------------------------------------------- spectra
def cic_density(x: np.ndarray, m: np.ndarray, n_mesh: int) -> np.ndarray:
    """Density contrast delta = rho/rho_bar - 1 on an n_mesh^D periodic mesh of the unit
    box (cloud in cell, cell-centred at (i + 1/2)/n)."""
    x = np.asarray(x, dtype=float)
    ndim = x.shape[1]
    n = int(n_mesh)
    s = np.mod(x, 1.0) * n - 0.5
    i0 = np.floor(s).astype(np.int64)
    fr = s - i0
    rho = np.zeros(n**ndim)
    for corner in np.ndindex(*(2,) * ndim):
        w = np.asarray(m, dtype=float).copy()
        flat = np.zeros(x.shape[0], dtype=np.int64)
        for d, c in enumerate(corner):
            w *= fr[:, d] if c else 1.0 - fr[:, d]
            flat = flat * n + np.mod(i0[:, d] + c, n)
        rho += np.bincount(flat, weights=w, minlength=n**ndim)
    rho = rho.reshape((n,) * ndim)
    return rho / rho.mean() - 1.0


def power_spectrum(x: np.ndarray, m: np.ndarray, n_mesh: int, n_top: int | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, P(n), modes(n)) for the shells n = 1..n_top (default n_mesh/2 - 1): the mean of
    |delta_n|^2 over the modes with round(|n|) = n, delta_n the mesh's Fourier coefficients
    divided by the CIC window prod_d sinc^2(pi n_d / n_mesh)."""
    delta = cic_density(x, m, n_mesh)
    ndim = delta.ndim
    n = int(n_mesh)
    dk = np.fft.fftn(delta) / n**ndim
    freqs = np.meshgrid(*([np.fft.fftfreq(n, d=1.0 / n)] * ndim), indexing="ij")
    window = np.ones_like(freqs[0])
    for f in freqs:
        window = window * np.sinc(f / n) ** 2
    p = np.abs(dk / window) ** 2
    shell = np.rint(np.sqrt(sum(f**2 for f in freqs))).astype(np.int64)
    top = n_top or n // 2 - 1
    counts = np.bincount(shell.ravel(), minlength=top + 1)[: top + 1]
    sums = np.bincount(shell.ravel(), weights=p.ravel(), minlength=top + 1)[: top + 1]
    ns = np.arange(1, top + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return ns, sums[1:] / counts[1:], counts[1:]


def linear_power(scene: Scene, ns: np.ndarray, a: float) -> tuple[np.ndarray, np.ndarray]:
    """The expected shell power a^2 <|delta_n|^2> of the scene's field and the realised
    input field's shell power a^2 |delta_n|^2 (both on the shells round(|n|) = ns)."""
    from .ic.gaussian_field import make_field, mode_variance_shape
    f = make_field(scene)
    N = f.delta_k.shape[0]
    ndim = f.delta_k.ndim
    freqs = np.meshgrid(*([np.fft.fftfreq(N, d=1.0 / N)] * ndim), indexing="ij")
    nmag = np.sqrt(sum(q**2 for q in freqs))
    shell = np.rint(nmag).astype(np.int64)
    top = int(np.max(ns))
    counts = np.bincount(shell.ravel(), minlength=top + 1)[: top + 1]
    real = np.bincount(shell.ravel(), weights=np.abs(f.delta_k.ravel()) ** 2, minlength=top + 1)[: top + 1]
    included = np.abs(f.delta_k) > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(included, f.amplitude * mode_variance_shape(scene, np.where(nmag > 0, nmag, 1.0)), 0.0)
        expected = np.bincount(shell.ravel(), weights=var.ravel(), minlength=top + 1)[: top + 1]
        exp_s = expected / counts
        real_s = real / counts
    idx = np.asarray(ns, dtype=np.int64)
    return a**2 * exp_s[idx], a**2 * real_s[idx]
