"""Post-processing of the 2D Hot-Dark-Matter universe (Paper I §5, PHYSICS.md §7): arrays
in, numbers out (it never runs the engine).

* :func:`power_spectrum`: P(|n|) of particles (CIC on a periodic mesh, numpy FFT, the CIC
  window divided out), in the convention of asph.ic.gaussian_field: delta(x) = sum_n
  delta_n exp(i k_n.x), P = mean |delta_n|^2 over the shell round(|n|) = n;
* :func:`linear_power`: the expected P(|n|) of the scene's field at a (D = a);
* :func:`lpt2_positions`: the same realisation by second-order Lagrangian perturbation
  theory (the reference for the large-scale growth, which mode coupling makes depart
  from D = a at the spectrum's peak);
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

from ..scene import Scene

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
    from ..ic.gaussian_field import make_field, mode_variance_shape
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


def lpt2_positions(scene: Scene, ids: np.ndarray, a: float) -> np.ndarray:
    """Positions (n, ndim) at scale factor a of the particles `ids` (sites of the field's
    lattice: dark matter, or gas with layout = 'shared') of the scene's field by
    second-order Lagrangian perturbation theory (2LPT) started as the engine is, from the
    Zel'dovich map at a_i = &time a_start: x = q + a psi1 + D2(a) psi2 with
    div_q psi2 = sum_{i<j} (psi1_i,i psi1_j,j - psi1_i,j^2) (zero in 1D) and, for EdS with
    D2 = 0 = dD2/da at a_i (the ZA start), D2 = -(3/7) a^2 [1 - (7/5)(a_i/a) + (2/5)(a_i/a)^(7/2)].
    An independent numpy reference (shares only the field with the engine): the large-scale
    shells' departure from D = a at the HDM spectrum's peak is this realisation's mode
    coupling, which 2LPT carries and linear theory does not (docs/hdm2d.md)."""
    from ..ic.gaussian_field import lagrangian_positions, make_field
    f = make_field(scene)
    ndim = f.psi.shape[0]
    N = f.psi.shape[-1]
    ai = float(scene["time"]["a_start"])
    psi2 = np.zeros_like(f.psi)
    if ndim > 1:
        src = np.zeros(f.psi.shape[1:])
        for i in range(ndim):
            for j in range(i + 1, ndim):
                src += f.dpsi[i, i] * f.dpsi[j, j] - f.dpsi[i, j] ** 2
        freqs = np.meshgrid(*([np.fft.fftfreq(N, d=1.0 / N)] * ndim), indexing="ij")
        k = [2.0 * np.pi * g for g in freqs]
        k2 = sum(kk**2 for kk in k)
        k2.flat[0] = 1.0
        phik = -np.fft.fftn(src) / k2             # lap phi2 = src, psi2 = grad phi2
        phik.flat[0] = 0.0
        psi2 = np.stack([np.real(np.fft.ifftn(1j * k[d] * phik)) for d in range(ndim)])
    d2 = -3.0 / 7.0 * a**2 * (1.0 - 1.4 * (ai / a) + 0.4 * (ai / a) ** 3.5)
    q = lagrangian_positions(scene, ids)
    site = tuple(np.floor(q[:, d] * N).astype(np.int64) for d in range(ndim))   # cell-centred sites
    disp = a * f.psi[(slice(None),) + site] + d2 * psi2[(slice(None),) + site]
    return np.mod(q + disp.T, 1.0)


# ----------------------------------------------------------------------------- 1D reference family
#: The stored family of 1D reference pancakes at the HDM gas fraction (package data,
#: asph.resources; tests/data of the repository); regenerated by
#: `python -c "from asph.analysis import hdm2d; hdm2d.compute_family(0.0625).save('tests/data/pancake1d_family_omega_b0.0625.npz')"`.
FAMILY_FILE = "pancake1d_family_omega_b{:g}.npz"
FAMILY_B = tuple(float(b) for b in np.round(np.geomspace(1.02, 6.0, 36), 4))
FAMILY_ZONES = 400


@dataclass
class Family:
    """1D reference pancakes (asph.reference.pancake1d, units of their wavelength and of
    H0 lambda, a_c = 1/7) at the ages b = a/a_c in `b`: per b the gas zones' q, x, p, T, rho
    (x ascending, 0 <= x <= 1/2) and the shock position x_s(b) (monotonic in b)."""

    omega_b: float
    b: np.ndarray
    shock_x: np.ndarray
    profiles: list[dict[str, np.ndarray]]
    meta: dict[str, Any] = field(default_factory=dict)

    def a_ref(self, b: float) -> float:
        from ..reference.pancake1d import A_CROSS
        return float(b) * A_CROSS

    def b_of_shock(self, xs_over_lambda: float) -> float:
        """The age whose shock sits at xs/lambda (NaN outside the family)."""
        if not self.shock_x[0] <= xs_over_lambda <= self.shock_x[-1]:
            return float("nan")
        return float(np.interp(xs_over_lambda, self.shock_x, self.b))

    def profile(self, b: float, field: str, x: np.ndarray) -> np.ndarray:
        """field (x, p, T, rho: reference units) at |x| (lambda units) of the age b, linear
        in b between the two nearest members (p odd in x)."""
        k = int(np.clip(np.searchsorted(self.b, b) - 1, 0, self.b.size - 2))
        w = (b - self.b[k]) / (self.b[k + 1] - self.b[k])
        ax = np.abs(x)
        xs_b = (1.0 - w) * self.shock_x[k] + w * self.shock_x[k + 1]
        # each member read at x scaled to its own shock inside 2 x_s (so that the two shocks
        # do not blur into two steps), shifted (continuously) beyond
        vals = []
        for j in (k, k + 1):
            xj = np.where(ax < 2.0 * xs_b, ax * self.shock_x[j] / xs_b, ax + 2.0 * (self.shock_x[j] - xs_b))
            vals.append(np.interp(xj, self.profiles[j]["x"], self.profiles[j][field]))
        out = (1.0 - w) * vals[0] + w * vals[1]
        return np.sign(x) * out if field == "p" else out

    def save(self, path: str | Path) -> None:
        arrays = {"b": self.b, "shock_x": self.shock_x, "omega_b": np.float64(self.omega_b),
                  "meta": np.str_(json.dumps(self.meta, default=float))}
        for k, pr in enumerate(self.profiles):
            arrays.update({f"{f}_{k}": pr[f] for f in ("q", "x", "p", "T", "rho")})
        np.savez_compressed(path, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> "Family":
        with np.load(path, allow_pickle=False) as f:
            b = np.array(f["b"])
            profiles = [{k: np.array(f[f"{k}_{i}"]) for k in ("q", "x", "p", "T", "rho")} for i in range(b.size)]
            return cls(omega_b=float(f["omega_b"]), b=b, shock_x=np.array(f["shock_x"]), profiles=profiles,
                       meta=json.loads(str(f["meta"])))


def compute_family(omega_b: float, bs: tuple[float, ...] = FAMILY_B, n_gas: int = FAMILY_ZONES) -> Family:
    """Run the 1D reference once through every age in bs (minutes at 400 zones)."""
    from ..reference.pancake1d import subsample, solve
    res = solve(list(bs), n_gas=n_gas, omega_b=omega_b)
    profiles, shock = [], []
    for b in bs:
        pr = subsample(res[b], n_log=300, n_lin=200)
        profiles.append({"q": pr.q, "x": pr.x, "p": pr.p, "T": pr.T, "rho": pr.rho})
        shock.append(pr.shock_x)
    meta = {"n_gas": n_gas, "omega_b": omega_b,
            "command": f"asph.analysis.hdm2d.compute_family({omega_b:g})"}
    return Family(omega_b=omega_b, b=np.asarray(bs), shock_x=np.asarray(shock), profiles=profiles, meta=meta)


def reference_family(omega_b: float, directory: str | Path | None = None) -> Family:
    """The stored family for omega_b (directory, $ASPH_REFERENCE_DIR, the package's data:
    asph.resources), else computed and cached in out/reference/."""
    import os

    from ..resources import reference_file
    name = FAMILY_FILE.format(omega_b)
    cache = Path("out") / "reference"
    stored = reference_file(name)
    for base in (directory, os.environ.get("ASPH_REFERENCE_DIR"), None if stored is None else stored.parent, cache):
        if base is not None and (Path(base) / name).is_file():
            return Family.load(Path(base) / name)
    fam = compute_family(omega_b)
    cache.mkdir(parents=True, exist_ok=True)
    fam.save(cache / name)
    return fam


# ----------------------------------------------------------------------------- temperatures
def temperature_paper(scene: Scene, u: np.ndarray, a: float) -> np.ndarray:
    """Gas temperature in Paper I's unit T[K]/2.57e9 (T[K] with mu = 1, asph.units)."""
    from ..units import code_units
    return code_units(scene).temperature_k(u, a, float(scene["hydro"]["gamma"])) / T_UNIT_K


def temperature_histogram(T: np.ndarray, m: np.ndarray) -> dict[str, Any]:
    """Mass fractions in the paper's bins and the shocked mass fraction (T > SHOCKED_T)."""
    edges = np.asarray(T_BINS)
    frac, _ = np.histogram(T, bins=edges, weights=m)
    frac = frac / np.sum(m)
    return {"bins": list(T_LABELS), "mass_fraction": [float(f) for f in frac],
            "shocked_mass_fraction": float(np.sum(m[T > SHOCKED_T]) / np.sum(m)), "shocked_T": SHOCKED_T}


def preheating(scene: Scene, u: np.ndarray, rho: np.ndarray, m: np.ndarray) -> dict[str, Any]:
    """Unshocked gas (T below SHOCKED_T) against its adiabat u~_ad = u~_i (rho/rho_bar)^(2/3)
    (cold isentropic ICs; u~ of adiabatic gas is constant at fixed comoving density): the
    mass fraction above 1.1 and 10 x its adiabat, as the pancakes' preheating count."""
    from ..units import code_units
    g = scene["gaussian_field"]
    gamma = float(scene["hydro"]["gamma"])
    a_i = float(scene["time"]["a_start"])
    u_i = float(g["temperature_k"]) * a_i**2 / ((gamma - 1.0) * code_units(scene).temperature_unit_k)
    u_ad = u_i * (np.asarray(rho) / float(scene["cosmology"]["omega_b"])) ** (2.0 / 3.0)
    ratio = np.asarray(u) / u_ad
    T_units = code_units(scene).temperature_k(np.asarray(u), 1.0, gamma) / T_UNIT_K   # at a = 1 (z = 0)
    cold = T_units < SHOCKED_T
    mt = float(np.sum(m))
    return {"unshocked_mass_fraction": float(np.sum(m[cold]) / mt),
            "above_1.1_adiabat_mass_fraction": float(np.sum(m[cold & (ratio > 1.1)]) / mt),
            "above_10_adiabat_mass_fraction": float(np.sum(m[cold & (ratio > 10.0)]) / mt),
            "median_ratio_unshocked": float(np.median(ratio[cold])) if cold.any() else None}


# ----------------------------------------------------------------------------- pancake finder
def _min_image(d: np.ndarray) -> np.ndarray:
    return d - np.rint(d)


@dataclass
class Pancake:
    """A thin shocked sheet: a point of its central plane, its unit normal, the shocked
    gas within `radius` (count) and its thinness sqrt(lambda_min/lambda_max) of the
    second moment of their positions."""

    centre: np.ndarray
    normal: np.ndarray
    count: int
    thinness: float
    radius: float

    def as_dict(self) -> dict[str, Any]:
        return {"centre": [float(c) for c in self.centre], "normal": [float(c) for c in self.normal],
                "count": self.count, "thinness": self.thinness, "radius": self.radius}


def find_pancake(x: np.ndarray, T: np.ndarray, radius: float = 0.05, shocked_T: float = SHOCKED_T,
                 thin: float = 0.2, n_grid: int = 512, exclude_clusters: bool = True) -> Pancake | None:
    """The most massive thin shocked structure away from clusters, in a periodic unit box.

    The shocked gas (T > shocked_T) is counted on an n_grid^2 mesh; convolutions (FFT)
    with the disc |d| < radius and its first and second moments d_a, d_a d_b give at every
    mesh point g the count n of shocked particles within `radius` and the second moment M
    of their offsets about their centroid.  A sheet has sqrt(lambda_min/lambda_max) of M
    below `thin` (a cluster, or a pancake running into one, is round).  Of the thin
    points, the one with the largest n wins: its centre is the centroid, its normal the
    eigenvector of lambda_min.  With exclude_clusters, thin points within `radius` of a
    round knot (a point with more shocked neighbours than any thin one, or a cell holding
    the hottest 1 % of the shocked gas: a cluster's core) are skipped (within 2 radius: a
    knot's own edge can look thin), unless that leaves none."""
    x = np.asarray(x, dtype=float)[:, :2]
    hot = np.asarray(T) > shocked_T
    if hot.sum() < 10:
        return None
    n = int(n_grid)
    cell = np.floor(np.mod(x[hot], 1.0) * n).astype(np.int64) % n
    grid = np.bincount(cell[:, 0] * n + cell[:, 1], minlength=n * n).reshape(n, n).astype(float)
    # particles sit at their cell centres: offsets d = (cell - g)/n, exact to half a cell
    f = np.fft.fftfreq(n, d=1.0 / n) / n                        # signed offsets in box units
    dx, dy = np.meshgrid(f, f, indexing="ij")
    disc = (dx * dx + dy * dy < radius * radius).astype(float)
    G = np.fft.fft2(grid)

    def corr(kernel: np.ndarray) -> np.ndarray:
        # sum_c grid(c) kernel(c - g): a correlation
        return np.real(np.fft.ifft2(G * np.conj(np.fft.fft2(kernel))))

    cnt = np.rint(corr(disc))
    s1x, s1y = corr(disc * dx), corr(disc * dy)
    sxx, sxy, syy = corr(disc * dx * dx), corr(disc * dx * dy), corr(disc * dy * dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx, my = s1x / cnt, s1y / cnt
        cxx, cxy, cyy = sxx / cnt - mx * mx, sxy / cnt - mx * my, syy / cnt - my * my
        tr, det = cxx + cyy, cxx * cyy - cxy * cxy
        disc_ev = np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
        lmin, lmax = 0.5 * tr - disc_ev, 0.5 * tr + disc_ev
        thinness = np.sqrt(np.maximum(lmin, 0.0) / lmax)
    valid = cnt >= 5
    is_thin = valid & (thinness < thin)
    if not is_thin.any():
        return None
    ok = is_thin.copy()
    if exclude_clusters:
        knots = valid & ~is_thin & (cnt > cnt[is_thin].max())
        # and the cores of clusters: the cells of the hottest 1 % of the shocked gas
        Th = np.asarray(T)[hot]
        core = cell[Th >= np.percentile(Th, 99.0)]
        knots[core[:, 0], core[:, 1]] = True
        if knots.any():
            disc2 = (dx * dx + dy * dy < 4.0 * radius * radius).astype(float)
            near_knot = np.real(np.fft.ifft2(np.fft.fft2(knots.astype(float)) * np.fft.fft2(disc2))) > 0.5
            if (ok & ~near_knot).any():
                ok &= ~near_knot
    flat = int(np.argmax(np.where(ok, cnt, -1.0)))
    i, j = divmod(flat, n)
    centre = np.mod(np.array([(i + 0.5) / n + mx[i, j], (j + 0.5) / n + my[i, j]]), 1.0)
    # the eigenvector of lambda_min of [[cxx, cxy], [cxy, cyy]]
    ev, vec = np.linalg.eigh(np.array([[cxx[i, j], cxy[i, j]], [cxy[i, j], cyy[i, j]]]))
    normal = vec[:, 0]
    normal = normal if (normal[0] > 0 or (normal[0] == 0 and normal[1] > 0)) else -normal
    return Pancake(centre=centre, normal=normal, count=int(cnt[i, j]), thinness=float(thinness[i, j]),
                   radius=radius)


def band(x: np.ndarray, pancake: Pancake, half_width: float, depth: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(indices, s, t) of the particles in the band |t| < half_width along the central
    plane, |s| < depth along the normal, about the pancake's centre (periodic)."""
    d = _min_image(np.asarray(x)[:, :2] - pancake.centre)
    n = pancake.normal
    s = d @ n
    t = d @ np.array([-n[1], n[0]])
    sel = np.flatnonzero((np.abs(t) < half_width) & (np.abs(s) < depth))
    return sel, s[sel], t[sel]


# ----------------------------------------------------------------------------- 1D fit
@dataclass
class PancakeFit:
    """The 1D pancake fitted to the gas velocity along the normal (box units, L = 1):
    central plane at s0 (offset along the normal from the finder's centre), half
    separation x_s of the two shocks, wavelength lambda, age b = a/a_c of the reference,
    bulk drift v_d (p along the normal), and the rms misfit of the velocity profile
    relative to the infall speed at the shock."""

    s0: float
    shock_half: float
    wavelength: float
    b: float
    drift: float
    misfit: float
    shock_plus: float
    shock_minus: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _shock_side(d: np.ndarray, w: np.ndarray, d0: float) -> float:
    """Shock on one side: d >= 0 distances from the centre, w infall speeds.  The running
    median of w (over k particles) in order of d; the jump is the largest rise of it over
    2k particles between d0/4 and 2 d0 (the first guess d0), and the shock the crossing of
    the mean of the values k particles inside and outside the jump (the midpoint of the
    velocity jump, as the 1D reference defines it)."""
    o = np.argsort(d)
    d, w = d[o], w[o]
    k = max(2, min(6, d.size // 20))
    if d.size < 4 * k:
        return float("nan")
    runs = np.array([np.median(w[max(0, i - k // 2): i + k // 2 + 1]) for i in range(d.size)])
    idx = np.arange(k, d.size - k)
    win = idx[(d[idx] > 0.25 * d0) & (d[idx] < 2.0 * d0)]
    if not win.size:
        return float("nan")
    j = int(win[np.argmax(runs[win + k] - runs[win - k])])
    w_post, w_pre = runs[j - k], runs[j + k]
    mid = 0.5 * (w_pre + w_post)
    seg = np.arange(j - k, j + k + 1)
    above = seg[runs[seg] > mid]
    i = int(above[0]) if above.size else j
    if i == 0 or runs[i] == runs[i - 1]:
        return float(d[i])
    f = (mid - runs[i - 1]) / (runs[i] - runs[i - 1])
    return float(d[i - 1] + f * (d[i] - d[i - 1]))


def fit_pancake(s: np.ndarray, p_n: np.ndarray, T: np.ndarray, a: float, family: Family,
                shocked_T: float = SHOCKED_T, window: float = 4.0, n_grid: int = 400) -> PancakeFit | None:
    """Fit the 1D pancake to gas in a band: s signed distances along the normal (box
    units), p_n = p . normal, T (paper units, for the first guess only), at scale factor a.

    1. First guess of the shocked layer: the 2nd and 98th percentiles of s of the gas
       hotter than shocked_T.  Drift: the median p_n inside it.
    2. Shocks from the velocity profile: on each side the midpoint of the jump of the
       infall speed w = -sign (p_n - drift) (:func:`_shock_side`), then the central plane s0
       halfway between them, the half separation x_s, the drift again inside.
    3. Wavelength: for lambda on a log grid (the ages b(x_s/lambda) the family covers),
       the reference infall speed scaled to lambda and a, -p_ref(d/lambda; b) lambda
       (a/a_ref)^(1/2) (the pancake is self-similar in b = a/a_c, PHYSICS.md §5.2), against
       w over |d| < window x_s; the lambda with the least squares misfit."""
    s = np.asarray(s, dtype=float)
    p_n = np.asarray(p_n, dtype=float)
    hot = np.asarray(T) > shocked_T
    if hot.sum() < 6:
        return None
    lo, hi = np.percentile(s[hot], [2.0, 98.0])
    c0 = 0.5 * (lo + hi)
    d0 = 0.5 * (hi - lo)
    inside = np.abs(s - c0) < d0
    drift = float(np.median(p_n[inside]))
    sp = _shock_side(s[s > c0] - c0, -(p_n[s > c0] - drift), d0)
    sm = _shock_side(c0 - s[s < c0], (p_n[s < c0] - drift), d0)
    if not (np.isfinite(sp) and np.isfinite(sm)):
        return None
    s_plus, s_minus = c0 + sp, c0 - sm
    s0 = 0.5 * (s_plus + s_minus)
    xs = 0.5 * (s_plus - s_minus)
    drift = float(np.median(p_n[np.abs(s - s0) < xs]))
    d = s - s0
    use = np.abs(d) < window * xs
    w = -np.sign(d[use]) * (p_n[use] - drift)
    lam_lo = xs / family.shock_x[-1]
    lam_hi = min(xs / family.shock_x[0], 1.0)
    if not lam_hi > lam_lo:
        return None
    best = None
    for lam in np.geomspace(lam_lo * 1.0001, lam_hi * 0.9999, n_grid):
        b = family.b_of_shock(xs / lam)
        if not np.isfinite(b):
            continue
        scale = lam * np.sqrt(a / family.a_ref(b))
        pred = -family.profile(b, "p", np.abs(d[use]) / lam) * scale
        err = float(np.sqrt(np.mean((w - pred) ** 2)))
        if best is None or err < best[0]:
            best = (err, lam, b, scale)
    if best is None:
        return None
    err, lam, b, scale = best
    v_shock = float(-family.profile(b, "p", np.array([1.05 * xs / lam]))[0] * scale)   # pre-shock infall
    return PancakeFit(s0=float(s0), shock_half=float(xs), wavelength=float(lam), b=float(b), drift=drift,
                      misfit=err / max(abs(v_shock), 1e-30), shock_plus=float(s_plus), shock_minus=float(s_minus))


def reference_cut(fit: PancakeFit, family: Family, a: float, d: np.ndarray, omega_b: float
                  ) -> dict[str, np.ndarray]:
    """The fitted 1D pancake at distances |d| from its central plane (box units): T in
    paper units needs the scene (see :func:`cut_metrics`); here T_code = (gamma-1) u~,
    rho/rho_bar_gas and p (infall sign convention of the reference)."""
    lam, b = fit.wavelength, fit.b
    ratio = a / family.a_ref(b)
    xd = np.abs(d) / lam
    return {"T_code": family.profile(b, "T", xd) * lam**2 * ratio,
            "rho": family.profile(b, "rho", xd),
            "p": family.profile(b, "p", xd) * lam * np.sqrt(ratio)}
