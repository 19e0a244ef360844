"""The 2D tilted, shifted pancake (PHYSICS.md §5.5): particles folded onto the pancake's
normal, the 1D reference scaled to its wavelength, and the error metrics of issue 6.

Geometry.  A scene with ic = 'zeldovich' in a periodic unit box has the wave vector
k = 2 pi n (n integer), unit normal k^ = n/|n|, wavelength lambda_p = L/|n| (box units,
L = 1) and a central plane through q_c (&zeldovich centre): phase = k.(q - q_c).  A
particle's signed distance from the central plane is s = (x - q_c).k^ folded into
[-lambda_p/2, lambda_p/2) (integer n makes this periodic in the box); its Lagrangian
coordinate along the normal, q_n, is the same fold of its lattice site (from its id).

Reference.  asph.reference.pancake1d's profiles are in units of their own wavelength
(lambda = 1, H0 = 1, u0 = 1e-8 (H0 lambda)^2).  The pancake problem is scale free in
units of lambda_p and H0 lambda_p once the initial temperature is scaled too (the scenes
set u_start = 1e-8 lambda_p^2), so lengths scale by lambda_p, velocities by H0 lambda_p,
temperatures and u~ by (H0 lambda_p)^2, densities (over the mean gas density) not at all.
All metrics below are reported in units of lambda_p (lengths) and in the reference's
temperature unit, i.e. after dividing the particles' values by the scalings.

Metrics (as the 1D pancake's asph.analysis.pancake_errors, so that the numbers compare):
L1 norms are means of |log10 f - log10 f_ref| with f_ref interpolated to the particle's
Lagrangian coordinate |q_n| (a slightly misplaced shock is not counted twice), over the
shocked region (reference |q_n| < shock_q) outside the unconverged core |s| < 1e-3
lambda_p; the shock position is the midpoint of the velocity jump, measured in equal-count
bins of |s| (both sides folded together) as the infall speed crossing the mean of the
reference's pre- and post-shock speeds; preheating compares unshocked gas with the
reference's adiabat at its q (the reference's pre-shock gas is adiabatic to 2e-5).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..scene import Scene

GAMMA = 5.0 / 3.0
CORE = 1e-3            # |s|/lambda_p excluded from the L1 norms (PHYSICS.md §6.3)


# ----------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class Geometry:
    """Normal k^, wavelength lambda_p (box units) and central point q_c of a plane-wave pancake."""

    normal: np.ndarray
    wavelength: float
    centre: np.ndarray
    a_c: float

    def fold(self, d: np.ndarray) -> np.ndarray:
        lam = self.wavelength
        return np.mod(d + 0.5 * lam, lam) - 0.5 * lam

    def distance(self, x: np.ndarray) -> np.ndarray:
        """Signed distance s of positions (n, ndim) from the central plane, in [-lambda/2, lambda/2)."""
        return self.fold((np.asarray(x)[:, : self.normal.size] - self.centre) @ self.normal)

    def angle_degrees(self) -> float:
        """Angle of the normal to the x axis."""
        return float(np.degrees(np.arctan2(self.normal[1], self.normal[0]))) if self.normal.size > 1 else 0.0


def geometry(scene: Scene) -> Geometry:
    z = scene["zeldovich"]
    ndim = scene.ndim
    n = np.asarray(z["wavevector"][:ndim], dtype=float)
    size = float(scene["box"]["size"][0])
    return Geometry(normal=n / np.linalg.norm(n), wavelength=size / float(np.linalg.norm(n)),
                    centre=np.asarray(z["centre"][:ndim], dtype=float), a_c=float(z["a_c"]))


def lagrangian_normal(scene: Scene, ids: np.ndarray) -> np.ndarray:
    """Signed Lagrangian coordinate q_n = (q - q_c).k^ (folded) of particles from their ids."""
    from .errors import lattice_positions
    g = geometry(scene)
    return g.fold((lattice_positions(scene, ids) - g.centre) @ g.normal)


def normal_lengths(H: np.ndarray | None, h: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Smoothing length along the normal: the kernel ellipse's half-extent sqrt(k^T H^2 k^)
    for ASPH length tensors H (n, D, D), the scalar h for SPH."""
    if H is None:
        return np.asarray(h, dtype=float)
    Hn = np.asarray(H) @ normal
    return np.sqrt(np.sum(Hn * Hn, axis=1))


# ----------------------------------------------------------------------------- data
@dataclass
class Folded:
    """Gas (and dark matter) of one 2D pancake state, folded onto the normal and scaled
    to the reference's units: lengths / lambda_p, T_code / lambda_p^2, p / lambda_p."""

    a_over_ac: float
    s: np.ndarray          # signed distance from the central plane / lambda_p
    q: np.ndarray          # signed Lagrangian coordinate / lambda_p
    rho: np.ndarray        # gas density / mean gas density
    T: np.ndarray          # T_code = (gamma - 1) u~, / lambda_p^2
    p_in: np.ndarray       # infall momentum -p.k^ sign(s), / lambda_p
    h_n: np.ndarray        # smoothing length along the normal / lambda_p
    H: np.ndarray | None   # length tensors (box units)
    x: np.ndarray          # positions (box units)
    viscosity_on: np.ndarray | None
    dm_s: np.ndarray | None = None
    dm_p: np.ndarray | None = None   # p.k^ / lambda_p (signed)


def fold_state(scene: Scene, a: float, x: np.ndarray, v: np.ndarray, ids: np.ndarray, rho: np.ndarray,
               u: np.ndarray, h: np.ndarray, H: np.ndarray | None = None, viscosity_on: np.ndarray | None = None,
               dm_x: np.ndarray | None = None, dm_v: np.ndarray | None = None) -> Folded:
    g = geometry(scene)
    lam = g.wavelength
    ndim = scene.ndim
    x = np.asarray(x)[:, :ndim]
    v = np.asarray(v)[:, :ndim]
    s = g.distance(x)
    pn = v @ g.normal
    gamma = float(scene["hydro"]["gamma"])
    omega_b = float(scene["cosmology"]["omega_b"])
    out = Folded(a_over_ac=a / g.a_c, s=s / lam, q=lagrangian_normal(scene, ids) / lam,
                 rho=np.asarray(rho) / omega_b, T=(gamma - 1.0) * np.asarray(u) / lam**2,
                 p_in=-pn * np.sign(s) / lam, h_n=normal_lengths(H, h, g.normal) / lam, H=H, x=x,
                 viscosity_on=viscosity_on)
    if dm_x is not None:
        out.dm_s = g.distance(np.asarray(dm_x)[:, :ndim]) / lam
        out.dm_p = (np.asarray(dm_v)[:, :ndim] @ g.normal) / lam
    return out


def fold_snapshot(path: str | Path) -> tuple[Scene, Folded]:
    """Read a snapshot of a 2D pancake run and fold it (its scene from /Scene)."""
    from ..snapshot import read_snapshot
    snap = read_snapshot(path)
    scene = Scene.from_text(snap.scene_text)
    gas = snap.gas
    H = np.asarray(gas["SmoothingTensor"])[:, : scene.ndim, : scene.ndim] if "SmoothingTensor" in gas else None
    dm = snap.dm or {}
    f = fold_state(scene, snap.time, gas["Coordinates"], gas["Velocities"], gas["ParticleIDs"], gas["Density"],
                   gas["InternalEnergy"], gas["SmoothingLength"], H, gas.get("ViscosityOn"),
                   dm.get("Coordinates"), dm.get("Velocities"))
    return scene, f


# ----------------------------------------------------------------------------- metrics
def shock_position(f: Folded, reference: Any, per_bin: int | None = None) -> tuple[float, float]:
    """Midpoint of the velocity jump along the normal (lambda_p units) and the smoothing
    length along the normal just inside it (median over the three bins inside the shock:
    rows of a tilted lattice alternate in h_n): equal-count bins of |s| (per_bin particles,
    default sqrt(N) = the particles of one lattice row parallel to the pancake; both sides
    together), medians of |s|, infall momentum and h_n per bin; the outermost
    bin within 0.2 lambda whose infall is below v_mid = mean of the reference's pre- and
    post-shock infall (0.01 lambda in q on either side of its shock), and linear
    interpolation between it and the next bin out."""
    dq = 0.01
    v_pre = -float(np.interp(reference.shock_q + dq, reference.q, reference.p))
    v_post = -float(np.interp(reference.shock_q - dq, reference.q, reference.p))
    v_mid = 0.5 * (v_pre + v_post)
    per_bin = per_bin or int(round(np.sqrt(f.s.size)))
    order = np.argsort(np.abs(f.s))
    nb = order.size // per_bin
    bins = order[: nb * per_bin].reshape(nb, per_bin)
    s_b = np.median(np.abs(f.s)[bins], axis=1)
    v_b = np.median(f.p_in[bins], axis=1)
    h_b = np.median(f.h_n[bins], axis=1)
    # the outermost slow bin inside 0.2 lambda (the infall slows again toward the
    # symmetry plane at lambda/2, reference p = -0.080 at 0.2); outermost, because the
    # post-shock flow of a coarse 2D lattice can have fast bins of its own
    slow = np.nonzero((v_b <= v_mid) & (s_b < 0.2))[0]
    if not slow.size or slow[-1] + 1 >= nb:
        return float("nan"), float("nan")
    k = slow[-1]
    w = (v_mid - v_b[k]) / (v_b[k + 1] - v_b[k])
    return float(s_b[k] + w * (s_b[k + 1] - s_b[k])), float(np.median(h_b[max(0, k - 2): k + 1]))


@dataclass
class Pancake2DError:
    """Errors of a 2D pancake's gas against the 1D reference (class docstring of the module).

    Lengths in units of lambda_p.  `preheat_max` is the largest T/T_adiabat of unshocked gas
    beyond 2 h_n of the shock, `preheated` how many exceed 1.1, and `precursor_h` the
    largest distance ahead of the shock, in units of that particle's h_n, at which gas is
    more than 10 % above its adiabat (the thermal precursor of the smoothed shock).
    """

    l1_logT_shocked: float
    l1_logrho_shocked: float
    l1_logT_shocked_euler: float
    l1_logrho_shocked_euler: float
    shock_x: float
    shock_x_ref: float
    shock_error: float
    h_shock: float
    shock_error_h: float
    preheat_max: float
    preheated: int
    precursor_h: float
    preshock: int
    shocked: int
    particles: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def errors(f: Folded, reference: Any) -> Pancake2DError:
    """The metrics of Pancake2DError for a folded state against a reference Profile."""
    from ..reference.pancake1d import interpolate_at_q
    q = np.abs(f.q)
    d = np.abs(f.s)
    t_ref = interpolate_at_q(reference, q, "T")
    r_ref = interpolate_at_q(reference, q, "rho")
    shocked = (q < reference.shock_q) & (d > CORE)
    pre = q > reference.shock_q

    def l1(a: np.ndarray, b: np.ndarray, sel: np.ndarray) -> float:
        return float(np.mean(np.abs(np.log10(a[sel]) - np.log10(b[sel])))) if sel.any() else float("nan")

    # Eulerian: the reference at the particle's own |s| (what the Fig. 2 comparison shows)
    euler = (d > CORE) & (d < reference.shock_x)
    t_x = np.interp(d, reference.x, reference.T)
    r_x = np.interp(d, reference.x, reference.rho)
    shock_x, h_shock = shock_position(f, reference)
    ratio = f.T / t_ref
    beyond = pre & (d > shock_x + 2.0 * f.h_n)
    hot = pre & (ratio > 1.1) & (d > shock_x)
    precursor = float(np.max((d[hot] - shock_x) / f.h_n[hot])) if hot.any() else 0.0
    return Pancake2DError(
        l1_logT_shocked=l1(f.T, t_ref, shocked), l1_logrho_shocked=l1(f.rho, r_ref, shocked),
        l1_logT_shocked_euler=l1(f.T, t_x, euler), l1_logrho_shocked_euler=l1(f.rho, r_x, euler),
        shock_x=shock_x, shock_x_ref=float(reference.shock_x), shock_error=shock_x - float(reference.shock_x),
        h_shock=h_shock, shock_error_h=(shock_x - float(reference.shock_x)) / h_shock,
        preheat_max=float(ratio[beyond].max()) if beyond.any() else float("nan"),
        preheated=int(np.sum(ratio[beyond] > 1.1)), precursor_h=precursor, preshock=int(beyond.sum()),
        shocked=int(shocked.sum()), particles=int(q.size))


def binned_profile(f: Folded, edges: np.ndarray, field: str = "T") -> np.ndarray:
    """Mean of log10(field) in bins of |q_n|/lambda_p (NaN for empty bins): the profile
    in Lagrangian coordinate, for comparing runs at different orientations (the mean, not
    the median, so that rows alternating about the profile average out)."""
    vals = np.log10(getattr(f, field))
    q = np.abs(f.q)
    idx = np.digitize(q, edges) - 1
    out = np.full(edges.size - 1, np.nan)
    for b in range(edges.size - 1):
        sel = idx == b
        if sel.any():
            out[b] = np.mean(vals[sel])
    return out


def orientation_difference(f1: Folded, f2: Folded, q_max: float = 0.25, q_min: float = 0.02,
                           nbins: int = 12) -> dict[str, float]:
    """Mean |difference| of the binned Lagrangian profiles log10 T and log10 rho of two runs
    over q_min < |q_n|/lambda_p < q_max (the shocked gas outside the core), and the
    difference of their shock positions (lambda_p units, needs a reference: see errors)."""
    edges = np.linspace(q_min, q_max, nbins + 1)
    out = {}
    for field in ("T", "rho"):
        a, b = binned_profile(f1, edges, field), binned_profile(f2, edges, field)
        ok = np.isfinite(a) & np.isfinite(b)
        out[f"dlog{field}"] = float(np.mean(np.abs(a[ok] - b[ok]))) if ok.any() else float("nan")
    return out


def tensor_alignment(f: Folded, normal: np.ndarray, select: np.ndarray) -> dict[str, float]:
    """Angle (degrees) between the shortest principal axis of H and the normal for the
    selected particles: median, 90th percentile, max; and their aspect ratios."""
    if f.H is None:
        raise ValueError("no smoothing tensors (the run was not ASPH)")
    lam, vec = np.linalg.eigh(f.H[select])
    short = vec[:, :, 0]                                    # eigh sorts ascending
    cosang = np.clip(np.abs(short @ normal), 0.0, 1.0)
    ang = np.degrees(np.arccos(cosang))
    aspect = lam[:, -1] / lam[:, 0]
    return {"median": float(np.median(ang)), "p90": float(np.percentile(ang, 90)), "max": float(ang.max()),
            "aspect_median": float(np.median(aspect)), "n": int(select.sum())}


def stability(H: np.ndarray | None, arrays: dict[str, np.ndarray], aspect_max: float) -> dict[str, Any]:
    """No NaN in any array; every H symmetric positive definite; largest aspect ratio."""
    out: dict[str, Any] = {"finite": all(bool(np.all(np.isfinite(v))) for v in arrays.values())}
    if H is not None:
        lam = np.linalg.eigvalsh(H)
        out["symmetric"] = float(np.max(np.abs(H - np.swapaxes(H, 1, 2))) / np.max(np.abs(H)))
        out["min_eigenvalue"] = float(lam.min())
        out["aspect_max"] = float(np.max(lam[:, -1] / lam[:, 0]))
        out["aspect_limit"] = float(aspect_max)
    return out


# ----------------------------------------------------------------------------- Layzer-Irvine
def mesh_potential_energy(x: np.ndarray, m: np.ndarray, n_mesh: int, a: float) -> float:
    """W = (1/2) sum_i m_i phi(x_i), phi = Phi~/a, with Phi~ from an independent numpy PM:
    CIC deposit on an n_mesh^2 periodic mesh of the unit box, the discrete 5-point
    Green's function -4 pi G/K^2, K^2 = (4/Delta^2) sum sin^2(pi n_d/N), mean subtracted
    (k = 0 set to zero), 4 pi G = 3/2 (PHYSICS.md §1.6, §9).  With CIC interpolation of
    the potential (the adjoint of the deposit), sum_i m_i Phi(x_i) = Delta^2 sum_c rho_c Phi_c."""
    x = np.asarray(x)
    ndim = x.shape[1]
    n = int(n_mesh)
    delta = 1.0 / n
    rho = np.zeros((n,) * ndim)
    s = np.mod(x, 1.0) / delta
    i0 = np.floor(s).astype(np.int64)
    fr = s - i0
    for corner in np.ndindex(*(2,) * ndim):
        w = np.ones(x.shape[0])
        idx = []
        for d, c in enumerate(corner):
            w = w * (fr[:, d] if c else 1.0 - fr[:, d])
            idx.append(np.mod(i0[:, d] + c, n))
        np.add.at(rho, tuple(idx), m * w)
    rho /= delta**ndim
    rk = np.fft.rfftn(rho)
    freqs = [np.fft.fftfreq(n)] * (ndim - 1) + [np.fft.rfftfreq(n)]
    grids = np.meshgrid(*freqs, indexing="ij")
    k2 = sum((4.0 / delta**2) * np.sin(np.pi * g) ** 2 for g in grids)
    k2.flat[0] = 1.0
    phik = -1.5 * rk / k2
    phik.flat[0] = 0.0
    phi = np.fft.irfftn(phik, s=rho.shape, axes=tuple(range(ndim)))
    return 0.5 * float(np.sum(rho * phi)) * delta**ndim / a


def energies(x_all: np.ndarray, p_all: np.ndarray, m_all: np.ndarray, m_gas: np.ndarray, u_gas: np.ndarray,
             a: float, n_mesh: int) -> tuple[float, float, float]:
    """K = sum m p^2/(2 a^2), U = sum m u~/a^2 (gas), W (mesh_potential_energy): PHYSICS.md §8.1."""
    K = 0.5 * float(np.sum(m_all * np.sum(p_all**2, axis=1))) / a**2
    U = float(np.sum(m_gas * u_gas)) / a**2
    return K, U, mesh_potential_energy(x_all, m_all, n_mesh, a)


def layzer_irvine(samples: list[tuple[float, float, float, float]]) -> np.ndarray:
    """|C(a)|/(a|W|) at every sample (a, K, U, W) after the first:
    C(a) = a(K+U+W) - a_i(K+U+W)_i + int_{a_i}^a (K+U) da  (trapezoid), PHYSICS.md §8.1."""
    arr = np.asarray(samples, dtype=float)
    a, K, U, W = arr.T
    E = a * (K + U + W)
    integral = np.concatenate(([0.0], np.cumsum(0.5 * np.diff(a) * ((K + U)[1:] + (K + U)[:-1]))))
    C = E - E[0] + integral
    return np.abs(C[1:]) / (a[1:] * np.abs(W[1:]))
