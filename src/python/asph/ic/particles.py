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
        check_particles("gas", self, ("m", "u", "h"), box_size)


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
        check_particles("dark-matter", self, ("m",), box_size)


@dataclass
class InitialParticles:
    """What a generator returns: gas (None without hydro) and dark matter (None without it)."""

    gas: GasParticles | None = None
    dm: DMParticles | None = None


def check_particles(kind: str, p: GasParticles | DMParticles, positive: tuple[str, ...],
                    box_size: list[float]) -> None:
    """Shapes, finiteness, positivity of `positive`, inside the box, unique ids: the first
    offender is named (index and id) in an InitialConditionError."""
    n, ndim = p.x.shape
    where = f"initial conditions: {kind} particle"
    if p.v.shape != p.x.shape:
        raise InitialConditionError(f"initial conditions: {kind} velocities and positions differ in shape")
    for name in ("m", "ids") + positive:
        arr = getattr(p, name)
        if arr.shape[0] != n:
            raise InitialConditionError(f"initial conditions: {kind} {name} has {arr.shape[0]} rows, x has {n}")
    for name in ("x", "v") + positive:
        bad = ~np.isfinite(getattr(p, name))
        if bad.any():
            i = int(np.argwhere(bad)[0][0])
            raise InitialConditionError(f"{where} {i} (id {int(p.ids[i])}): {name} is not finite")
    for name in positive:
        arr = getattr(p, name)
        if (arr <= 0).any():
            i = int(np.argmax(arr <= 0))
            raise InitialConditionError(f"{where} {i} (id {int(p.ids[i])}): {name} = {arr[i]:g} is not positive")
    size = np.asarray(box_size[:ndim])
    outside = (p.x < 0) | (p.x > size)
    if outside.any():
        i, d = (int(k) for k in np.argwhere(outside)[0])
        raise InitialConditionError(f"{where} {i} (id {int(p.ids[i])}) lies outside the box: "
                                    f"x[{d}] = {p.x[i, d]:g} not in [0, {size[d]:g}]")
    if len(np.unique(p.ids)) != n:
        raise InitialConditionError(f"initial conditions: {kind} particle ids are not unique")
