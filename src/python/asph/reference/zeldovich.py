"""Exact Zel'dovich growing mode of a plane-wave pancake in an Einstein-de Sitter universe.

Code variables and units of PHYSICS.md §1.3, §1.6: comoving positions x (box side L = 1 by
default), H0 = 1, 4 pi G = 3/2, mean total comoving density 1, canonical momentum
p = a^2 dx/dt, superconformal time d tau = dt/a^2.

For a wave vector k = (2 pi / L) n (n integer, so the wave is periodic in the box), unit normal
k^ = k/|k| and a point q_c on the central plane, the growing mode is (PHYSICS.md §5.2, §5.5):

    phase(q) = k . (q - q_c)
    b(a)     = a / a_c                                    (EdS growing mode D ∝ a)
    x(q, a)  = q - (b/|k|) k^ sin(phase)                  (caustic on the plane q = q_c at b = 1)
    p(q, a)  = a^2 dx/dt = -(H0/|k|) (a^{3/2}/a_c) k^ sin(phase)
    F = dx/dq = I - b cos(phase) k^ k^T,   rho~/rho~bar = 1/det F = 1/(1 - b cos phase)
    g~       = -(3/2) H0^2 (q - x) = -(3/2) (b/|k|) k^ sin(phase)    (comoving acceleration)

and it satisfies dx/dtau = p and dp/dtau = a g~ exactly (PHYSICS.md §1.3, §5.2).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["PlaneWavePancake"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PlaneWavePancake:
    """Plane-wave Zel'dovich pancake collapsing at a = a_c (EdS, H0 = 1, 4 pi G = 3/2).

    Args:
        a_c: scale factor of the caustic (shell crossing on the central plane).
        wavevector: integer components n of k = (2 pi / box_size) n, e.g. (1,) in 1D with
            box_size = lambda, or (1, 1) for the 45-degree 2D pancake (lambda = L/sqrt 2).
        centre: a point q_c on the central plane (defaults to the origin).
        ndim: number of dimensions (defaults to len(wavevector); must agree with it).
        box_size: periodic box side L (default 1).

    Array conventions: q and x have shape (n, ndim); in 1D a flat array of shape (n,) is also
    accepted and the results are then flat as well.
    """

    a_c: float
    wavevector: Sequence[int] = (1,)
    centre: Sequence[float] | None = None
    ndim: int | None = None
    box_size: float = 1.0
    _k: Array = field(init=False, repr=False, compare=False)
    _khat: Array = field(init=False, repr=False, compare=False)
    _qc: Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not np.isfinite(self.a_c) or self.a_c <= 0.0:
            raise ValueError(f"PlaneWavePancake: a_c = {self.a_c!r} must be finite and > 0")
        if not np.isfinite(self.box_size) or self.box_size <= 0.0:
            raise ValueError(f"PlaneWavePancake: box_size = {self.box_size!r} must be > 0")
        n = np.asarray(self.wavevector, dtype=np.float64).reshape(-1)
        ndim = len(n) if self.ndim is None else int(self.ndim)
        if ndim not in (1, 2, 3) or len(n) != ndim:
            raise ValueError(f"PlaneWavePancake: wavevector {tuple(self.wavevector)} does not match "
                             f"ndim = {self.ndim}")
        if not np.all(np.isfinite(n)) or np.any(n != np.round(n)) or not np.any(n != 0):
            raise ValueError("PlaneWavePancake: wavevector must be non-zero integers (units of "
                             f"2 pi / L), got {tuple(self.wavevector)}")
        qc = np.zeros(ndim) if self.centre is None else np.asarray(self.centre, dtype=np.float64)
        if qc.shape != (ndim,):
            raise ValueError(f"PlaneWavePancake: centre must have {ndim} components")
        k = 2.0 * np.pi / self.box_size * n
        object.__setattr__(self, "ndim", ndim)
        object.__setattr__(self, "_k", k)
        object.__setattr__(self, "_khat", k / np.linalg.norm(k))
        object.__setattr__(self, "_qc", qc)

    # ------------------------------------------------------------------ basic quantities
    @property
    def k(self) -> Array:
        """Wave vector k = (2 pi / L) n (copy)."""
        return self._k.copy()

    @property
    def kmag(self) -> float:
        """|k|."""
        return float(np.linalg.norm(self._k))

    @property
    def normal(self) -> Array:
        """Unit normal k^ = k / |k| of the pancake planes (copy)."""
        return self._khat.copy()

    @property
    def wavelength(self) -> float:
        """lambda_p = 2 pi / |k|."""
        return 2.0 * np.pi / self.kmag

    def b(self, a: ArrayLike) -> Array | float:
        """Growth amplitude b(a) = a / a_c (PHYSICS.md §5.2)."""
        arr = np.asarray(a, dtype=np.float64)
        out = arr / self.a_c
        return float(out) if out.ndim == 0 else out

    def _b_scalar(self, a: float) -> float:
        a = float(a)
        if not np.isfinite(a) or a <= 0.0:
            raise ValueError(f"PlaneWavePancake: scale factor a = {a!r} must be finite and > 0")
        return a / self.a_c

    def _as_points(self, q: ArrayLike) -> tuple[Array, bool]:
        arr = np.asarray(q, dtype=np.float64)
        assert self.ndim is not None
        flat = False
        if self.ndim == 1 and arr.ndim <= 1:
            flat = True
            arr = arr.reshape(-1, 1)
        elif arr.ndim == 1 and arr.shape[0] == self.ndim:
            arr = arr.reshape(1, -1)
        if arr.ndim != 2 or arr.shape[1] != self.ndim:
            raise ValueError(f"PlaneWavePancake: points must have shape (n, {self.ndim}), "
                             f"got {np.shape(q)}")
        return arr, flat

    def phase(self, q: ArrayLike) -> Array:
        """phase(q) = k . (q - q_c), shape (n,)."""
        pts, _ = self._as_points(q)
        return (pts - self._qc) @ self._k

    # ------------------------------------------------------------------ the map
    def positions(self, q: ArrayLike, a: float) -> Array:
        """Eulerian comoving positions x = q - (b/|k|) k^ sin(phase) (PHYSICS.md §5.2, §5.5).

        Not wrapped into the box; the displacement x - q is periodic for integer wavevectors.
        """
        pts, flat = self._as_points(q)
        b = self._b_scalar(a)
        x = pts - (b / self.kmag) * np.sin((pts - self._qc) @ self._k)[:, None] * self._khat
        return x[:, 0] if flat else x

    def momenta(self, q: ArrayLike, a: float) -> Array:
        """Canonical momenta p = a^2 dx/dt = -(1/|k|)(a^{3/2}/a_c) k^ sin(phase) (H0 = 1)."""
        pts, flat = self._as_points(q)
        a = float(a)
        self._b_scalar(a)
        amp = a ** 1.5 / (self.a_c * self.kmag)
        p = -amp * np.sin((pts - self._qc) @ self._k)[:, None] * self._khat
        return p[:, 0] if flat else p

    def peculiar_velocities(self, q: ArrayLike, a: float) -> Array:
        """Proper peculiar velocities u_pec = a dx/dt = p / a (PHYSICS.md §1.3)."""
        return self.momenta(q, a) / float(a)

    def accelerations(self, q: ArrayLike, a: float) -> Array:
        """Comoving gravitational acceleration g~ = -grad Phi~ = -(3/2)(q - x) (PHYSICS.md §5.2).

        Exact for the plane-parallel mass distribution before shell crossing; dp/dtau = a g~.
        """
        pts, flat = self._as_points(q)
        x = self.positions(pts, a)
        g = -1.5 * (pts - x)
        return g[:, 0] if flat else g

    def deformation(self, q: ArrayLike, a: float) -> Array:
        """Jacobian F = dx/dq = I - b cos(phase) k^ k^T, shape (n, ndim, ndim)."""
        pts, _ = self._as_points(q)
        b = self._b_scalar(a)
        assert self.ndim is not None
        c = np.cos((pts - self._qc) @ self._k)
        return np.eye(self.ndim)[None, :, :] - (b * c)[:, None, None] * np.outer(self._khat,
                                                                                 self._khat)

    def density(self, q: ArrayLike, a: float) -> Array:
        """Comoving density relative to the mean, rho~/rho~bar = 1/(1 - b cos phase), shape (n,).

        After shell crossing (b > 1) the modulus 1/|1 - b cos phase| is returned, i.e. the
        density of the single stream through q.
        """
        pts, _ = self._as_points(q)
        b = self._b_scalar(a)
        return 1.0 / np.abs(1.0 - b * np.cos((pts - self._qc) @ self._k))

    # ------------------------------------------------------------------ inverse map
    def lagrangian_of(self, x: ArrayLike, a: float) -> Array:
        """Lagrangian positions q of Eulerian positions x at scale factor a (requires b < 1).

        Writing q = x + s k^ and psi = phase(q), the map reduces to Kepler's equation along the
        normal,  psi - b sin(psi) = k . (x - q_c),  which for b < 1 has a unique root; it is
        solved by vectorised Newton iteration safeguarded by the bracket
        [phi - b, phi + b], then q = x + (b/|k|) sin(psi) k^.

        Raises:
            ValueError: if b >= 1 (the map is multi-valued after the caustic).
        """
        pts, flat = self._as_points(x)
        b = self._b_scalar(a)
        if b >= 1.0:
            raise ValueError(f"PlaneWavePancake.lagrangian_of: b = a/a_c = {b:.6g} >= 1; the "
                             "Zel'dovich map is multi-valued after shell crossing")
        phi = (pts - self._qc) @ self._k
        # Reduce to [-pi, pi): sin(psi) is invariant under psi -> psi + 2 pi m (and so is the
        # equation with phi -> phi + 2 pi m).
        shift = 2.0 * np.pi * np.floor((phi + np.pi) / (2.0 * np.pi))
        phr = phi - shift
        lo = phr - b
        hi = phr + b
        psi = phr + b * np.sin(phr) / np.maximum(1.0 - b * np.cos(phr), 1e-300)
        psi = np.clip(psi, lo, hi)
        for _ in range(100):
            f = psi - b * np.sin(psi) - phr
            lo = np.where(f < 0.0, psi, lo)
            hi = np.where(f > 0.0, psi, hi)
            df = 1.0 - b * np.cos(psi)
            new = psi - f / df
            bad = ~((new > lo) & (new < hi))
            new = np.where(bad, 0.5 * (lo + hi), new)
            done = np.abs(new - psi) <= 4.0 * np.finfo(np.float64).eps * np.maximum(1.0, np.abs(psi))
            psi = new
            if np.all(done):
                break
        q = pts + (b / self.kmag) * np.sin(psi)[:, None] * self._khat
        return q[:, 0] if flat else q
