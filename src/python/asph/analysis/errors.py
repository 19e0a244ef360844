"""Error norms against reference solutions."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..reference import riemann
from ..scene import Scene


@dataclass
class ShockTubeError:
    """Mean absolute errors over the particles with |x - x0| <= window."""

    rho: float
    velocity: float
    pressure: float
    particles: int

    def as_dict(self) -> dict[str, float]:
        return {"L1_rho": self.rho, "L1_v": self.velocity, "L1_P": self.pressure, "n_window": self.particles}


def shocktube_exact(scene: Scene, x: np.ndarray, t: float) -> dict[str, np.ndarray]:
    """The exact Riemann solution of the scene's shock tube at positions x along the normal.

    In a periodic box the state also jumps at x = 0 (right state | left state); until the
    two problems' waves meet, the solution is the one of the nearer interface.
    """
    from ..ic.shocktube import tube_geometry
    st = scene["shocktube"]
    gamma = scene["hydro"]["gamma"]
    left, right = (st["rho_l"], st["v_l"], st["p_l"]), (st["rho_r"], st["v_r"], st["p_r"])
    x = np.asarray(x, dtype=float)
    main = riemann.sample(x, t, st["x0"], left, right, gamma)
    if not scene["box"]["periodic"]:
        return main
    _, length = tube_geometry(scene)
    x0 = st["x0"]
    # distance to the interface at x0 vs to the one at 0 == length
    xi = np.where(x < 0.5 * x0, x, x - length)
    second = riemann.sample(xi, t, 0.0, right, left, gamma)
    use_second = (x < 0.5 * x0) | (x > 0.5 * (x0 + length))
    return {k: np.where(use_second, second[k], main[k]) for k in main}


def along_normal(scene: Scene, x: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Particle positions (n, ndim) and velocities projected on the tube's normal."""
    from ..ic.shocktube import normal_coordinate, tube_geometry
    normal, _ = tube_geometry(scene)
    return normal_coordinate(scene, x), v @ normal


def shocktube_l1(scene: Scene, x: np.ndarray, rho: np.ndarray, vx: np.ndarray, pressure: np.ndarray,
                 t: float, window: float = 0.5) -> ShockTubeError:
    """L1 errors of density, velocity and pressure within `window` of the interface
    (x, vx: coordinate and velocity along the normal, see along_normal).

    The window keeps the comparison away from the waves of the periodic box's second
    interface at x = 0 (at t = 0.2 in Sod they reach x = 0.26 and 1.63).
    """
    x0 = scene["shocktube"]["x0"]
    sel = np.abs(x - x0) <= window
    ex = shocktube_exact(scene, x[sel], t)
    return ShockTubeError(rho=float(np.mean(np.abs(rho[sel] - ex["rho"]))),
                          velocity=float(np.mean(np.abs(vx[sel] - ex["u"]))),
                          pressure=float(np.mean(np.abs(pressure[sel] - ex["p"]))),
                          particles=int(sel.sum()))


# ------------------------------------------------------------------------------ plane waves
def plane_wave_reference(scene: Scene) -> "PlaneWavePancake":
    """The exact Zel'dovich solution (asph.reference.zeldovich) of an ic = 'zeldovich' or
    'linear_mode' scene (for 'linear_mode': a_c = a_start / amplitude, centre from the phase)."""
    from ..reference.zeldovich import PlaneWavePancake
    ic = scene["scene"]["ic"]
    g = scene[ic]
    ndim = scene.ndim
    n = [int(round(c)) for c in g["wavevector"][:ndim]]
    if ic == "zeldovich":
        return PlaneWavePancake(a_c=g["a_c"], wavevector=n, centre=g["centre"][:ndim])
    k = 2.0 * np.pi * np.asarray(n, dtype=float)
    centre = -g["phase"] * k / float(k @ k)      # k . (q - q_c) = k . q + phase
    return PlaneWavePancake(a_c=scene["time"]["a_start"] / g["amplitude"], wavevector=n, centre=centre)


def lattice_positions(scene: Scene, ids: np.ndarray) -> np.ndarray:
    """Lagrangian positions q (n, ndim) of plane-wave particles from their ids (asph.ic.cosmological:
    gas 1..N, dark matter N+1..2N on the same lattice, N = n_side^ndim; or the same glass,
    &zeldovich lattice = 'glass')."""
    from ..ic.cosmological import unperturbed
    g = scene[scene["scene"]["ic"]]
    npart = int(g["n_side"]) ** scene.ndim
    index = (np.asarray(ids, dtype=np.int64) - 1) % npart
    return unperturbed(scene)[index]


@dataclass
class PlaneWaveError:
    """Largest errors against the exact map: displacement / (b/|k|), momentum / max|p|, rho/rho_exact - 1."""

    a: float
    position: float
    momentum: float
    density: float


def plane_wave_errors(scene: Scene, x: np.ndarray, p: np.ndarray, ids: np.ndarray, a: float) -> PlaneWaveError:
    """Errors of particle positions, momenta and densities against the Zel'dovich map.

    The density of each particle is rho~bar / det(dx/dq), the Jacobian taken spectrally on
    the Lagrangian lattice from the (periodic) displacement field; the same for the exact
    map is 1/(1 - b cos phase)."""
    ref = plane_wave_reference(scene)
    ndim = scene.ndim
    n_side = int(scene[scene["scene"]["ic"]]["n_side"])
    q = lattice_positions(scene, ids)
    order = np.argsort((np.asarray(ids) - 1) % n_side**ndim)
    x, p, q = np.asarray(x)[order].reshape(-1, ndim), np.asarray(p)[order].reshape(-1, ndim), q[order]
    dx = np.mod(x - ref.positions(q, a) + 0.5, 1.0) - 0.5
    pe = ref.momenta(q, a).reshape(-1, ndim)
    disp = np.mod(x - q + 0.5, 1.0) - 0.5
    shape = (n_side,) * ndim
    kk = 2.0 * np.pi * np.fft.fftfreq(n_side, 1.0 / n_side)
    jac = np.zeros((q.shape[0], ndim, ndim))
    for i in range(ndim):
        f = np.fft.fftn(disp[:, i].reshape(shape))
        for j in range(ndim):
            kj = kk.reshape([-1 if m == j else 1 for m in range(ndim)])
            jac[:, i, j] = np.real(np.fft.ifftn(1j * kj * f)).ravel()
        jac[:, i, i] += 1.0
    rho = 1.0 / np.linalg.det(jac)
    amp = ref.b(a) / ref.kmag
    return PlaneWaveError(a=a, position=float(np.abs(dx).max() / amp),
                          momentum=float(np.abs(p - pe).max() / np.abs(pe).max()),
                          density=float(np.abs(rho / ref.density(q, a) - 1.0).max()))


def mode_amplitude(scene: Scene, x: np.ndarray, p: np.ndarray, ids: np.ndarray) -> tuple[float, float]:
    """Amplitudes (b, p_amp) of the plane-wave mode in the displacement and the momentum:
    s = -(b/|k|) k^ sin(phase), p = -p_amp k^ sin(phase), by projection on the lattice."""
    ref = plane_wave_reference(scene)
    q = lattice_positions(scene, ids)
    s = np.sin(ref.phase(q))
    disp = np.mod(np.asarray(x).reshape(q.shape) - q + 0.5, 1.0) - 0.5
    b = -2.0 * float(np.mean((disp @ ref.normal) * s)) * ref.kmag
    p_amp = -2.0 * float(np.mean((np.asarray(p).reshape(q.shape) @ ref.normal) * s))
    return b, p_amp


# -- the 1D pancake ----------------------------------------------------------------------

@dataclass
class PancakeError:
    """Errors of a 1D pancake's gas against the reference solution (PHYSICS.md §6).

    L1 norms are means over gas particles of |log10 f - log10 f_ref|, f_ref the reference
    interpolated to the particle's Lagrangian coordinate |q - q_c| (so shocks that are a
    little misplaced are not double-counted as position errors), in three regions:
    `shocked` (reference q < shock_q), `preshock` (q > shock_q, where preheating shows),
    the shocked region excluding the unconverged centre |x - x_c| < 1e-3 lambda.  The shock
    position is found in the particles as the reference finds its own: the midpoint of the
    velocity jump (the infall speed crossing the mean of the reference's pre- and
    post-shock speeds), over both shocks together; `shock_error` = x_s - x_s,ref, and
    `shock_error_h` the same in units of the smoothing length of the particle just inside.

    The same L1 norms in the view of Paper I's Fig. 1 (`l1_logT_log`, `l1_logrho_log`; see
    `pancake_log_view`): the profile a log-log plot of the particles shows, compared with
    the reference at LOG_VIEW_SAMPLES log-uniform distances from the central plane between
    LOG_VIEW_DMIN and the reference shock.  The particle means weight each particle equally
    (by mass: the particles have equal masses), so the dense core, a few per cent of the
    mass, hardly counts there; the log view gives every decade of distance the same weight,
    which is where SPH's flat core shows.
    """

    l1_logT_shocked: float
    l1_logrho_shocked: float
    l1_logT_preshock: float
    l1_logrho_preshock: float
    shock_x: float
    shock_x_ref: float
    shock_error: float
    shock_error_h: float
    preheated: int           # pre-shock particles beyond beyond_h h of the shock > 1.1x their adiabat
    particles: int
    l1_logT_log: float = float("nan")      # Paper I's Fig. 1 view (pancake_log_view)
    l1_logrho_log: float = float("nan")

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


#: The Fig. 1 view: its innermost distance from the central plane (lambda units; the left
#: edge of Paper I's Fig. 1 and of asph.figures.pancake1d_figure) and its number of samples.
LOG_VIEW_DMIN = 1e-4
LOG_VIEW_SAMPLES = 200


def pancake_log_view(distance: np.ndarray, values: np.ndarray, ref_x: np.ndarray, ref_values: np.ndarray,
                     d_max: float, d_min: float = LOG_VIEW_DMIN, samples: int = LOG_VIEW_SAMPLES) -> float:
    """Mean |log10 f - log10 f_ref| at `samples` log-uniform distances in [d_min, d_max]
    (Paper I's Fig. 1 view).  The code's profile is what a log-log plot of its particles
    sorted by distance shows: straight lines in log-log between neighbouring particles,
    and inside the innermost particle its value (SPH's flat core); the reference's is
    the same interpolation over its zones.  Independent of the particles' Lagrangian labels."""
    d = np.geomspace(d_min, d_max, samples)
    logd = np.log10(d)

    def profile(x: np.ndarray, f: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(-1)
        f = np.asarray(f, dtype=float).reshape(-1)
        keep = x > 0.0
        order = np.argsort(x[keep])
        lx = np.log10(x[keep][order])
        lf = np.log10(f[keep][order])
        return np.interp(logd, lx, lf)            # constant beyond the end points

    return float(np.mean(np.abs(profile(distance, values) - profile(ref_x, ref_values))))


def pancake_lagrangian(scene: Scene, ids: np.ndarray) -> np.ndarray:
    """Each gas particle's Lagrangian distance |q - q_c| from the central plane (its
    lattice site, from the particle id: the zeldovich generator numbers sites in order)."""
    z = scene["zeldovich"]
    n = int(z["n_side"])
    q = (np.asarray(ids, dtype=np.int64) - 1 + 0.5) / n
    d = np.abs(q - float(z["centre"][0]))
    return np.minimum(d, 1.0 - d)


def pancake_errors(scene: Scene, x: np.ndarray, v: np.ndarray, ids: np.ndarray, rho: np.ndarray, u: np.ndarray,
                   h: np.ndarray, reference, beyond_h: float = 2.0) -> PancakeError:
    """The error metric of the class docstring for 1D pancake gas arrays (code units:
    lambda = box = 1; rho in units of the mean total density, as the engine holds it)."""
    from ..reference.pancake1d import interpolate_at_q
    gamma = scene["hydro"]["gamma"]
    omega_b = float(scene["cosmology"]["omega_b"])
    xc = float(scene["zeldovich"]["centre"][0])
    dx = np.abs(np.asarray(x).reshape(-1) - xc)
    dx = np.minimum(dx, 1.0 - dx)
    q = pancake_lagrangian(scene, ids)
    temp = (gamma - 1.0) * np.asarray(u)
    rho_gas = np.asarray(rho) / omega_b                    # in units of the mean gas density
    t_ref = interpolate_at_q(reference, q, "T")
    r_ref = interpolate_at_q(reference, q, "rho")
    outside_core = dx > 1e-3
    shocked = (q < reference.shock_q) & outside_core
    pre = q > reference.shock_q

    def l1(a: np.ndarray, b: np.ndarray, sel: np.ndarray) -> float:
        return float(np.mean(np.abs(np.log10(a[sel]) - np.log10(b[sel])))) if sel.any() else float("nan")

    # shock position, defined as the reference defines its own: the midpoint of the
    # velocity jump, i.e. where the infall speed crosses the mean of the reference's
    # pre- and post-shock speeds (linear interpolation between neighbouring particles)
    d = np.asarray(x).reshape(-1) - xc
    d -= np.round(d)                                     # nearest image of the centre
    v_in = -np.asarray(v).reshape(-1) * np.sign(d)       # speed toward the centre
    dq = 0.01
    v_pre = -float(np.interp(reference.shock_q + dq, reference.q, reference.p))
    v_post = -float(np.interp(reference.shock_q - dq, reference.q, reference.p))
    v_mid = 0.5 * (v_pre + v_post)
    order = np.argsort(dx)
    xs_sorted, v_sorted, h_sorted = dx[order], v_in[order], np.asarray(h)[order]
    fast = np.nonzero(v_sorted > v_mid)[0]
    if fast.size and fast[0] > 0:
        k = fast[0] - 1                       # the particle just inside the innermost fast one
        f = (v_mid - v_sorted[k]) / (v_sorted[k + 1] - v_sorted[k])
        shock_x = float(xs_sorted[k] + f * (xs_sorted[k + 1] - xs_sorted[k]))
        h_shock = float(h_sorted[k])
    else:
        shock_x, h_shock = float("nan"), float("nan")
    shock_ref = float(reference.shock_x)
    # preheating: unshocked gas beyond `beyond_h` smoothing lengths of the shock above
    # 1.1x its adiabatic temperature (the reference's, which is adiabatic there)
    adiabat = interpolate_at_q(reference, q, "T")
    beyond = pre & (dx > shock_x + beyond_h * np.asarray(h))
    preheated = int(np.sum(temp[beyond] > 1.1 * adiabat[beyond]))
    return PancakeError(l1_logT_shocked=l1(temp, t_ref, shocked), l1_logrho_shocked=l1(rho_gas, r_ref, shocked),
                        l1_logT_preshock=l1(temp, t_ref, pre), l1_logrho_preshock=l1(rho_gas, r_ref, pre),
                        shock_x=shock_x, shock_x_ref=shock_ref, shock_error=shock_x - shock_ref,
                        shock_error_h=(shock_x - shock_ref) / h_shock, preheated=preheated,
                        particles=int(dx.size),
                        l1_logT_log=pancake_log_view(dx, temp, reference.x, reference.T, shock_ref),
                        l1_logrho_log=pancake_log_view(dx, rho_gas, reference.x, reference.rho, shock_ref))


def blast_shock_radius(scene: Scene, x: np.ndarray, rho: np.ndarray, nbins: int = 100) -> float:
    """The shock radius of a point explosion (ic = 'sedov') in the particles: the density
    binned in radius about the box centre (out to half the box), and the midpoint between
    the radius of its peak and the outermost radius where it still exceeds half-way between
    the background and the peak (the smoothed jump straddles the true shock: at 48^2 in 2D
    the peak lies 3.6 % inside the self-similar R, the half-way point 3.5 % outside)."""
    nd = scene.ndim
    size = np.asarray(scene["box"]["size"][:nd], dtype=float)
    r = np.sqrt(np.sum((np.asarray(x)[:, :nd] - 0.5 * size) ** 2, axis=1))
    edges = np.linspace(0.0, 0.5 * size.min(), nbins + 1)
    mid = 0.5 * (edges[1:] + edges[:-1])
    k = np.clip(np.digitize(r, edges) - 1, 0, nbins)
    sums = np.bincount(k, weights=np.asarray(rho), minlength=nbins + 1)[:nbins]
    counts = np.bincount(k, minlength=nbins + 1)[:nbins]
    binned = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    peak = int(np.nanargmax(binned))
    half = 0.5 * (float(scene["sedov"]["rho0"]) + binned[peak])
    above = np.nonzero((binned > half) & (np.arange(nbins) >= peak))[0]
    return float(0.5 * (mid[peak] + mid[above[-1]]))
