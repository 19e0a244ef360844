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
from .ic.particles import DMParticles, GasParticles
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


@dataclass(frozen=True)
class FieldSpec:
    """One row of the engine's per-particle field table (asph_particles.f90)."""

    part: str           #: 'gas' or 'dm'
    index: int          #: the row (1-based), as the engine counts it
    name: str           #: the gas_t / dm_t component
    comps: int          #: 1 one value, 2 ndim (a vector), 3 ndim x ndim (a tensor)
    kind: int           #: 1 real, 2 integer, 3 integer(8)
    need: str           #: the predicate that allocates it ('always', 'asph', 'switch', ...)
    run_state: bool     #: a checkpoint needs it
    dataset: str        #: its snapshot dataset ('' none)
    alias: str          #: the dataset's second name ('' none)
    dims: tuple[int, ...]
    a_exp: float
    a_exp_gamma: float
    description: str
    needed: bool        #: the predicate holds for this run
    allocated: bool     #: this rank holds it

    def words(self, ndim: int) -> int:
        return (1, ndim, ndim * ndim)[self.comps - 1]


@dataclass
class DMState:
    """The dark-matter particles as the engine holds them; acc is g~ of the last force
    evaluation (velocities are p = a^2 dx/dt with expansion)."""

    x: np.ndarray
    v: np.ndarray
    m: np.ndarray
    acc: np.ndarray
    ids: np.ndarray

    @property
    def n(self) -> int:
        return int(self.m.shape[0])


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
            facts = None
            if int(ierr) == 3:   # a state error: its step, particle, dt, criterion, quantity
                step, particle, dt, criterion, quantity = self.ext.asph_api.api_error_facts()
                facts = {"step": int(step), "particle": int(particle), "dt": float(dt),
                         "criterion": _text(criterion), "quantity": _text(quantity)}
            raise FortranError(message or f"engine error {ierr} while {doing}", code=int(ierr), facts=facts)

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
        if ngas == 0:  # a dark-matter-only run has no gas arrays
            e, e2 = np.zeros(0), np.zeros((0, ndim))
            return GasState(x=e2, v=e2.copy(), m=e, u=e.copy(), h=e.copy(), rho=e.copy(), pressure=e.copy(),
                            dudt=e.copy(), viscosity_on=e.copy(), ids=np.zeros(0, dtype=np.int64))
        x, v, m, u, h, rho, pres, dudt, von, ids = self.ext.asph_api.api_get_gas(ndim, ngas)
        return GasState(x=np.array(x.T), v=np.array(v.T), m=m, u=u, h=h, rho=rho, pressure=pres,
                        dudt=dudt, viscosity_on=von, ids=ids)

    def load_dm(self, dm: DMParticles) -> None:
        ndim = self.scene.ndim
        if dm.ndim != ndim:
            raise FortranError(f"dark matter has {dm.ndim} dimensions, the scene {ndim}", code=2)
        x = np.ascontiguousarray(dm.x, dtype=np.float64).T
        v = np.ascontiguousarray(dm.v, dtype=np.float64).T
        ierr = self.ext.asph_gravity_api.api_load_dm(x, v, np.ascontiguousarray(dm.m, dtype=np.float64),
                                                     np.ascontiguousarray(dm.ids, dtype=np.int64))
        self._raise(ierr, "loading the dark matter")

    def dm(self) -> DMState:
        _, ndm, ndim = self.ext.asph_api.api_counts()
        if ndm == 0:
            e2 = np.zeros((0, ndim))
            return DMState(x=e2, v=e2.copy(), m=np.zeros(0), acc=e2.copy(), ids=np.zeros(0, dtype=np.int64))
        x, v, m, acc, ids = self.ext.asph_gravity_api.api_get_dm(ndim, ndm)
        return DMState(x=np.array(x.T), v=np.array(v.T), m=m, acc=np.array(acc.T), ids=ids)

    def gas_gravity(self) -> np.ndarray:
        """g~ at the gas particles (n, ndim) of the last force evaluation (zeros without gravity)."""
        ngas, _, ndim = self.ext.asph_api.api_counts()
        if ngas == 0:
            return np.zeros((0, ndim))
        return np.array(self.ext.asph_gravity_api.api_get_gravity(ndim, ngas).T)

    def decomposition(self) -> dict[str, float]:
        """This rank's share of the slab decomposition (local, not collective): its own gas,
        its halo copies of other ranks' gas, its own dark matter, its slab [slab_lo, slab_hi)
        along `axis` (0-based), and how far its own particles lie outside it ("outside", 0 when
        all are inside: gas migrates when the pair list is rebuilt)."""
        ngas, nghost, ndm, axis, lo, hi, outside = self.ext.asph_api.api_decomposition()
        return {"gas": int(ngas), "halo": int(nghost), "dm": int(ndm), "axis": int(axis) - 1,
                "slab_lo": float(lo), "slab_hi": float(hi), "outside": float(outside)}

    def allocations(self) -> dict[str, int]:
        """What the engine holds: gas and dark-matter arrays, the PM mesh/plans (1 or 0),
        and the number of pair-list builds."""
        gas, dm, pm, builds = self.ext.asph_gravity_api.api_allocations()
        return {"gas": int(gas), "dm": int(dm), "pm": int(pm), "pair_builds": int(builds)}

    def cosmic_clock(self) -> dict[str, float]:
        """Superconformal time tau and d ln a/d tau of the state (expansion only; else 0)."""
        tau, hubble = self.ext.asph_gravity_api.api_cosmic_clock()
        return {"a": self.time, "tau": float(tau), "hubble_tau": float(hubble)}

    def fields(self) -> list[FieldSpec]:
        """The engine's field table, gas then dark matter, with this run's predicates and
        this rank's allocations (local)."""
        api = self.ext.asph_api
        ngas, ndm = api.api_field_count()
        out = []
        for part, count in ((0, ngas), (1, ndm)):
            for k in range(1, count + 1):
                (name, comps, kind, need, run_state, dataset, alias, dims, a_exp, a_exp_gamma, description,
                 needed, allocated) = api.api_field_info(part, k)
                out.append(FieldSpec(part=("gas", "dm")[part], index=k, name=_text(name), comps=int(comps),
                                     kind=int(kind), need=_text(need), run_state=bool(run_state),
                                     dataset=_text(dataset), alias=_text(alias), dims=tuple(int(d) for d in dims),
                                     a_exp=float(a_exp), a_exp_gamma=float(a_exp_gamma),
                                     description=_text(description), needed=bool(needed),
                                     allocated=bool(allocated)))
        return out

    def field_values(self, specs: list[FieldSpec], as_dataset: bool = False) -> list[np.ndarray]:
        """Fields of one particle type for every particle in the loaded order (one gather):
        (n,) or (n, ndim) or (n, ndim, ndim); float64, int32 for integers, int64 for
        integer(8).  `as_dataset`: as their snapshot datasets store them (the ASPH metric as
        the length tensor H).  Collective."""
        if not specs:
            return []
        ngas, ndm, ndim = self.ext.asph_api.api_counts()
        part = specs[0].part
        n = ngas if part == "gas" else ndm
        words = [f.words(ndim) for f in specs]
        raw = self.ext.asph_api.api_get_fields(0 if part == "gas" else 1,
                                               np.array([f.index for f in specs], dtype=np.int32),
                                               int(as_dataset), sum(words), n)
        table = np.ascontiguousarray(np.asarray(raw).T)            # (n, words of all)
        out = []
        start = 0
        for f, w in zip(specs, words):
            values = np.ascontiguousarray(table[:, start:start + w])
            start += w
            if f.kind == 3:
                values = values.view(np.int64)                      # integer(8) bit for bit
            elif f.kind == 2:
                values = values.astype(np.int32)
            if f.comps == 1:
                values = values[:, 0].copy()
            elif f.comps == 3:
                values = values.reshape(n, ndim, ndim)   # column-major (a, b) -> [i, b, a]; H is symmetric
            out.append(values)
        return out

    def snapshot_datasets(self, part: str) -> dict[str, np.ndarray]:
        """Every allocated field of `part` ('gas' or 'dm') that has a snapshot dataset, as it
        stores it: the loop over the engine's table that asphpm's writer makes too.  Collective."""
        mine = [f for f in self.fields() if f.part == part]
        held = np.any(self.comm.allgather([f.allocated for f in mine]), axis=0)   # every rank asks alike
        specs = [f for f, on in zip(mine, held) if f.dataset and on]
        return dict(zip((f.dataset for f in specs), self.field_values(specs, as_dataset=True)))

    def load_tensors(self, h_tensor: np.ndarray) -> None:
        """ASPH: initial length tensors H (n, ndim, ndim), eigenvalues = smoothing lengths."""
        h = np.asarray(h_tensor, dtype=np.float64)
        # (n, ndim, ndim) C order -> (ndim, ndim, n) Fortran order; H is symmetric
        ierr = self.ext.asph_api.api_load_tensors(np.ascontiguousarray(h).T)
        self._raise(ierr, "loading the smoothing tensors")

    def tensors(self) -> dict[str, np.ndarray]:
        """ASPH length tensors H (n, ndim, ndim), velocity gradients sigma[i, a, b] =
        dv_a/dx_b, the shortest and longest principal lengths, and the switch states."""
        ngas, _, ndim = self.ext.asph_api.api_counts()
        h, sigma, von, h_lo, h_hi = self.ext.asph_api.api_get_tensors(ndim, ngas)
        return {"H": np.array(h.T), "sigma": np.array(np.transpose(sigma, (2, 0, 1))),
                "viscosity_on": von, "h_min": h_lo, "h_max": h_hi}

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
            self._emit_warnings()
            self._raise(ierr, f"evolving to t = {target}")
            yield self.time
            if reached:
                return

    @property
    def time(self) -> float:
        """The state's time: t, or the scale factor a with expansion = 'eds'."""
        return float(self.ext.asph_api.api_clock()[0])

    @property
    def steps(self) -> int:
        return int(self.ext.asph_api.api_clock()[2])

    # -- warnings ------------------------------------------------------------------
    #: Called with each new warning line (rate-limited by the engine); None: printed on
    #: stderr as ``asph: warning: ...`` by rank 0.
    on_warning: Any = None

    def _emit_warnings(self) -> None:
        import sys
        while True:
            text, got = self.ext.asph_api.api_next_warning()
            if not got:
                return
            line = _text(text)
            if self.on_warning is not None:
                self.on_warning(line)
            elif self.comm.Get_rank() == 0:
                print(f"asph: warning: {line}", file=sys.stderr, flush=True)

    def warnings(self) -> tuple[int, list[str]]:
        """The warnings raised so far: every occurrence counted, and one line per kind
        ('kind: N times (steps a-b); first: <message>'), as /Code WarningCount, Warnings."""
        total, nkinds = self.ext.asph_api.api_warning_counts()
        return int(total), [_text(self.ext.asph_api.api_warning_summary(k + 1)) for k in range(int(nkinds))]

    # -- diagnostics ---------------------------------------------------------------
    def timers(self) -> dict[str, float]:
        nphase, names = self.ext.asph_api.api_phase_names()
        seconds = self.ext.asph_api.api_timers(nphase)
        return dict(zip(_text(names).split(), (float(s) for s in seconds)))

    def pairs(self) -> dict[str, int]:
        """Pair-list counters: pairs listed, whole builds, reuses, distance tests of the last
        build, and partial (per-particle) rebuilds of the time bins."""
        npairs, builds, reuses, candidates, partial = self.ext.asph_api.api_pairs()
        return {"pairs": int(npairs), "builds": int(builds), "reuses": int(reuses),
                "candidates": int(candidates), "partial": int(partial)}

    def pair_list(self) -> tuple[np.ndarray, np.ndarray]:
        """This rank's pair list as the ids of the two particles of each pair."""
        npairs = self.ext.asph_api.api_pairs()[0]
        return self.ext.asph_api.api_pair_list(npairs)

    def last_active(self) -> tuple[np.ndarray, np.ndarray]:
        """Time bins: this rank's own gas particles' ids and whether each was active at the
        last tick (its step ended there), for tests of what the active particles' pairs need."""
        n = self.ext.asph_api.api_counts()[0]
        ids, active = self.ext.asph_api.api_last_active(n)
        return np.array(ids), np.array(active, dtype=bool)

    def bins(self, local: bool = False) -> dict[str, Any]:
        """Time bins (timestep = 'bins'): steps of the smallest active bin (`syncs`), gas and
        dark-matter particle updates, limiter wake-ups (this rank's), and the occupation of
        each bin (`gas_hist`, `dm_hist`: particles on bin k at index k) over all ranks
        (collective), or with `local` this rank's own particles only."""
        counters, gas_hist, dm_hist = self.ext.asph_api.api_bins(0 if local else 1)
        return {"syncs": int(counters[0]), "gas_updates": int(counters[1]), "dm_updates": int(counters[2]),
                "wakes": int(counters[3]), "gas_hist": np.array(gas_hist), "dm_hist": np.array(dm_hist)}

    def time_bins(self) -> tuple[np.ndarray, np.ndarray]:
        """Each gas and dark-matter particle's time bin in the loaded order (-1 without
        bins).  Collective."""
        ngas, ndm, _ = self.ext.asph_api.api_counts()
        gb, db = self.ext.asph_api.api_get_bins(ngas, ndm)
        return np.array(gb, dtype=np.int32), np.array(db, dtype=np.int32)

    def active_physics(self) -> str:
        return _text(self.ext.asph_api.api_physics())

    def write_resolved(self, path: str | Path) -> None:
        self._raise(self.ext.asph_api.api_write_resolved(str(path)), f"writing {path}")

    def close(self) -> None:
        self.ext.asph_api.api_release()
