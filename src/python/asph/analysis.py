"""Error norms against reference solutions."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .reference import riemann
from .scene import Scene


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
    from .ic.shocktube import tube_geometry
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
    from .ic.shocktube import normal_coordinate, tube_geometry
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
    from .reference.zeldovich import PlaneWavePancake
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
    gas 1..N, dark matter N+1..2N on the same lattice, N = n_side^ndim)."""
    from .ic.cosmological import lattice
    g = scene[scene["scene"]["ic"]]
    npart = int(g["n_side"]) ** scene.ndim
    index = (np.asarray(ids, dtype=np.int64) - 1) % npart
    return lattice(scene.ndim, int(g["n_side"]))[index]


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
