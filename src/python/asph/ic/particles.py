"""The particle arrays that initial conditions produce and the engine consumes."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import InitialConditionError


@dataclass
class GasParticles:
    """Gas particles, one row per particle; positions and velocities are (n, ndim).

    ``H`` (n, ndim, ndim), optional: initial ASPH length tensors (eigenvalues = principal
    smoothing lengths), e.g. the lattice deformation F h0; without it ASPH starts from h.
    """

    x: np.ndarray
    v: np.ndarray
    m: np.ndarray
    u: np.ndarray
    h: np.ndarray
    ids: np.ndarray
    H: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.m.shape[0])

    @property
    def ndim(self) -> int:
        return int(self.x.shape[1])

    def check(self, box_size: list[float], periodic: bool) -> None:
        """Refuse arrays the engine must not start from, naming the first offender."""
        n, ndim = self.x.shape
        for name in ("v", "m", "u", "h", "ids"):
            arr = getattr(self, name)
            if arr.shape[0] != n:
                raise InitialConditionError(f"initial conditions: {name} has {arr.shape[0]} rows, x has {n}")
        if self.v.shape != self.x.shape:
            raise InitialConditionError("initial conditions: velocities and positions differ in shape")
        for name in ("x", "v", "m", "u", "h"):
            arr = getattr(self, name)
            bad = ~np.isfinite(arr)
            if bad.any():
                i = int(np.argwhere(bad)[0][0])
                raise InitialConditionError(
                    f"initial conditions: gas particle {i} (id {int(self.ids[i])}): {name} is not finite")
        for name in ("m", "u", "h"):
            arr = getattr(self, name)
            if (arr <= 0).any():
                i = int(np.argmax(arr <= 0))
                raise InitialConditionError(
                    f"initial conditions: gas particle {i} (id {int(self.ids[i])}): {name} = {arr[i]:g} "
                    "is not positive")
        size = np.asarray(box_size[:ndim])
        outside = (self.x < 0) | (self.x > size)
        if outside.any():
            i, d = (int(k) for k in np.argwhere(outside)[0])
            raise InitialConditionError(
                f"initial conditions: gas particle {i} (id {int(self.ids[i])}) lies outside the box: "
                f"x[{d}] = {self.x[i, d]:g} not in [0, {size[d]:g}]")
        if len(np.unique(self.ids)) != n:
            raise InitialConditionError("initial conditions: particle ids are not unique")


@dataclass
class DMParticles:
    """Dark-matter particles (PartType1), one row per particle; positions and velocities (n, ndim)."""

    x: np.ndarray
    v: np.ndarray
    m: np.ndarray
    ids: np.ndarray

    @property
    def n(self) -> int:
        return int(self.m.shape[0])

    @property
    def ndim(self) -> int:
        return int(self.x.shape[1])

    def check(self, box_size: list[float], periodic: bool) -> None:
        """Refuse arrays the engine must not start from, naming the first offender."""
        n, ndim = self.x.shape
        if self.v.shape != self.x.shape or self.m.shape != (n,) or self.ids.shape != (n,):
            raise InitialConditionError("initial conditions: dark-matter arrays differ in length or shape")
        for name in ("x", "v", "m"):
            bad = ~np.isfinite(getattr(self, name))
            if bad.any():
                i = int(np.argwhere(bad)[0][0])
                raise InitialConditionError(
                    f"initial conditions: dark-matter particle {i} (id {int(self.ids[i])}): {name} is not finite")
        if (self.m <= 0).any():
            i = int(np.argmax(self.m <= 0))
            raise InitialConditionError(
                f"initial conditions: dark-matter particle {i} (id {int(self.ids[i])}): m is not positive")
        size = np.asarray(box_size[:ndim])
        outside = (self.x < 0) | (self.x > size)
        if outside.any():
            i, d = (int(k) for k in np.argwhere(outside)[0])
            raise InitialConditionError(
                f"initial conditions: dark-matter particle {i} (id {int(self.ids[i])}) lies outside the box: "
                f"x[{d}] = {self.x[i, d]:g} not in [0, {size[d]:g}]")
        if len(np.unique(self.ids)) != n:
            raise InitialConditionError("initial conditions: dark-matter particle ids are not unique")


@dataclass
class InitialParticles:
    """What a generator returns: gas (None without hydro) and dark matter (None without it)."""

    gas: GasParticles | None = None
    dm: DMParticles | None = None
