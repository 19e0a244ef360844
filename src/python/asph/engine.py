"""A thin, typed wrapper of the Fortran engine (the f2py extension ``asph._engine``).

The engine owns the time loop and every particle loop; this class only hands arrays
across (checking dtype and memory order, so that f2py never copies silently), turns
``ierr`` into :class:`asph.FortranError`, and reads results back.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from . import FortranError
from .ic.particles import GasParticles
from .scene import Scene

#: Engine error codes (asph_errors.f90) that are the user's input, not the engine's fault.
INPUT_ERRORS = {2, 4, 6}


def _engine() -> Any:
    from . import _engine as ext  # the compiled extension, imported on first use
    return ext


def _comm(comm: Any | None) -> Any:
    if comm is None:
        from mpi4py import MPI
        comm = MPI.COMM_WORLD
    return comm


def _text(raw: Any) -> str:
    if isinstance(raw, (bytes, np.bytes_)):
        return raw.decode(errors="replace").strip()
    if isinstance(raw, np.ndarray):
        return raw.tobytes().decode(errors="replace").strip()
    return str(raw).strip()


@dataclass
class GasState:
    """The gas particles as the engine holds them (positions (n, ndim))."""

    x: np.ndarray
    v: np.ndarray
    m: np.ndarray
    u: np.ndarray
    h: np.ndarray
    rho: np.ndarray
    pressure: np.ndarray
    dudt: np.ndarray
    viscosity_on: np.ndarray
    ids: np.ndarray

    def totals(self) -> dict[str, Any]:
        """Mass, momentum and energy (kinetic + thermal) of the gas."""
        kinetic = 0.5 * float(np.sum(self.m * np.sum(self.v**2, axis=1)))
        thermal = float(np.sum(self.m * self.u))
        return {"mass": float(self.m.sum()), "momentum": (self.m[:, None] * self.v).sum(axis=0),
                "kinetic": kinetic, "thermal": thermal, "energy": kinetic + thermal}


class Simulation:
    """One run of the engine: configure from a scene, load particles, evolve, read back.

    The engine keeps one simulation per process (module state in Fortran); creating a
    second Simulation resets the first.
    """

    def __init__(self, scene: Scene, comm: Any | None = None) -> None:
        self.scene = scene
        self.comm = _comm(comm)
        self.ext = _engine()
        fd, name = tempfile.mkstemp(prefix="asph-scene-", suffix=".nml")
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(scene.to_text(engine_only=True))
            ierr = self.ext.asph_api.api_init(self.comm.py2f(), name)
        finally:
            os.unlink(name)
        self._raise(ierr, "reading the scene")

    # -- errors --------------------------------------------------------------------
    def _raise(self, ierr: int, doing: str) -> None:
        if ierr != 0:
            message = _text(self.ext.asph_api.api_error_message())
            raise FortranError(message or f"engine error {ierr} while {doing}", code=int(ierr))

    # -- particles -----------------------------------------------------------------
    def load_gas(self, gas: GasParticles) -> None:
        ndim = self.scene.ndim
        if gas.ndim != ndim:
            raise FortranError(f"gas has {gas.ndim} dimensions, the scene {ndim}", code=2)

        def f64(a: np.ndarray) -> np.ndarray:
            return np.ascontiguousarray(a, dtype=np.float64)

        # (n, ndim) C order is (ndim, n) Fortran order: the transpose is passed without a copy
        x, v = f64(gas.x).T, f64(gas.v).T
        ierr = self.ext.asph_api.api_load_gas(x, v, f64(gas.m), f64(gas.u), f64(gas.h),
                                              np.ascontiguousarray(gas.ids, dtype=np.int64))
        self._raise(ierr, "loading the gas")

    def gas(self) -> GasState:
        ngas, _, ndim = self.ext.asph_api.api_counts()
        x, v, m, u, h, rho, pres, dudt, von, ids = self.ext.asph_api.api_get_gas(ndim, ngas)
        return GasState(x=np.array(x.T), v=np.array(v.T), m=m, u=u, h=h, rho=rho, pressure=pres,
                        dudt=dudt, viscosity_on=von, ids=ids)

    # -- time ----------------------------------------------------------------------
    def start(self) -> None:
        """Check the loaded state and compute its forces (done by the first evolve)."""
        self.evolve_to(self.time, chunk=1)

    def evolve_to(self, target: float, chunk: int = 1_000_000_000) -> None:
        for _ in self.steps_to(target, chunk):
            pass

    def steps_to(self, target: float, chunk: int = 20) -> Iterator[float]:
        """Advance to `target`, yielding the time after every `chunk` steps.

        The engine never shortens a step to suit the caller, so the sequence of steps
        (and the answer) does not depend on `chunk`.
        """
        while True:
            reached, ierr = self.ext.asph_api.api_evolve(float(target), int(chunk))
            self._raise(ierr, f"evolving to t = {target}")
            yield self.time
            if reached:
                return

    @property
    def time(self) -> float:
        return float(self.ext.asph_api.api_clock()[0])

    @property
    def steps(self) -> int:
        return int(self.ext.asph_api.api_clock()[2])

    # -- diagnostics ---------------------------------------------------------------
    def timers(self) -> dict[str, float]:
        nphase, names = self.ext.asph_api.api_phase_names()
        seconds = self.ext.asph_api.api_timers(nphase)
        return dict(zip(_text(names).split(), (float(s) for s in seconds)))

    def pairs(self) -> dict[str, int]:
        npairs, builds, reuses, candidates = self.ext.asph_api.api_pairs()
        return {"pairs": int(npairs), "builds": int(builds), "reuses": int(reuses),
                "candidates": int(candidates)}

    def active_physics(self) -> str:
        return _text(self.ext.asph_api.api_physics())

    def write_resolved(self, path: str | Path) -> None:
        self._raise(self.ext.asph_api.api_write_resolved(str(path)), f"writing {path}")

    def close(self) -> None:
        self.ext.asph_api.api_release()
