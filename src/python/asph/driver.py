"""The Python driver: scene -> initial conditions -> engine -> snapshots -> figure.

Every check of the input (scene, initial conditions, the engine's own reading of the
scene and of the particles, the output directory) happens before anything is written.
Under MPI every rank evolves the engine; rank 0 writes files and prints.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import AsphError, FortranError, __version__
from . import ic as ic_makers
from .engine import DMState, GasState, Simulation
from .ic.particles import DMParticles, GasParticles
from .scene import Scene


def git_revision() -> str:
    try:
        from ._build_info import GIT_REVISION
        return GIT_REVISION
    except ImportError:
        return "unknown"


def default_out(scene: Scene) -> Path:
    return Path("out") / scene.name


def check_out_dir(out: Path, force: bool) -> None:
    """An existing, non-empty output directory is only reused with force."""
    if out.exists() and not out.is_dir():
        raise AsphError(f"output path '{out}' exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise AsphError(f"output directory '{out}' exists and is not empty; use --force to overwrite it")


def gas_datasets(gas: GasState | GasParticles, scene: Scene,
                 h_tensor: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Snapshot dataset names (DESIGN.md) for the gas arrays; the smoothing tensor only
    with ASPH, the switch state only where shock tracking exists."""
    data = {"Coordinates": gas.x, "Velocities": gas.v, "Masses": gas.m, "ParticleIDs": gas.ids,
            "InternalEnergy": gas.u, "SmoothingLength": gas.h}
    if scene["physics"]["hydro"] == "asph":
        if h_tensor is None and isinstance(gas, GasParticles):
            h_tensor = gas.H
        if h_tensor is not None:
            data["SmoothingTensor"] = h_tensor
    if isinstance(gas, GasState):
        data.update({"Density": gas.rho, "Pressure": gas.pressure})
        if scene["physics"]["viscosity"] == "shock_tracking":
            data["ViscosityOn"] = gas.viscosity_on
    return data


def dm_datasets(dm: DMState | DMParticles) -> dict[str, np.ndarray]:
    """Snapshot dataset names of /PartType1 for the dark-matter arrays."""
    return {"Coordinates": dm.x, "Velocities": dm.v, "Masses": dm.m, "ParticleIDs": dm.ids}


@dataclass
class RunResult:
    out: Path
    snapshots: list[Path] = field(default_factory=list)
    figure: Path | None = None
    wall: float = 0.0
    steps: int = 0
    timers: dict[str, float] = field(default_factory=dict)
    pairs: dict[str, int] = field(default_factory=dict)
    final_gas: GasState | None = None
    final_dm: DMState | None = None


class Run:
    """One run of a scene through the engine (used by `asph run`, `asph ic` and `asph bench`)."""

    def __init__(self, scene: Scene, comm: Any | None = None) -> None:
        from mpi4py import MPI
        self.scene = scene
        self.comm = comm if comm is not None else MPI.COMM_WORLD
        self.rank = self.comm.Get_rank()
        self.sim = Simulation(scene, self.comm)  # the engine checks the scene first
        particles = ic_makers.make_particles(scene)
        self.gas0: GasParticles | None = particles.gas
        self.dm0: DMParticles | None = particles.dm
        box = scene["box"]
        if self.gas0 is not None:
            self.gas0.check(box["size"], box["periodic"])
            self.sim.load_gas(self.gas0)
            if self.gas0.H is not None and scene["physics"]["hydro"] == "asph":
                self.sim.load_tensors(self.gas0.H)
        if self.dm0 is not None:
            self.dm0.check(box["size"], box["periodic"])
            self.sim.load_dm(self.dm0)
        self.sim.start()  # the engine checks the particles and computes the first forces

    def _h_tensor(self) -> np.ndarray | None:
        return self.sim.tensors()["H"] if self.scene["physics"]["hydro"] == "asph" else None

    # -- files ---------------------------------------------------------------------
    def _code(self, bins: bool = True) -> dict[str, Any]:
        """/Code's attributes; with `bins` the time-bin histograms (collective: every rank
        must call it then)."""
        code: dict[str, Any] = {"Version": __version__, "GitRevision": git_revision(),
                                "ActivePhysics": self.sim.active_physics()}
        code.update({f"Timer_{k}": v for k, v in self.sim.timers().items()})
        pairs = self.sim.pairs()
        code.update({"NeighbourListBuilds": np.int64(pairs["builds"]), "NeighbourListReuses": np.int64(pairs["reuses"])})
        if bins and self.scene["time"]["timestep"] == "bins":    # particles per bin 0..max_bins
            gas_bins, dm_bins = self.sim.time_bins()
            nbins = int(self.scene["time"]["max_bins"]) + 1
            for key, bins in (("TimeBinHistogramGas", gas_bins), ("TimeBinHistogramDM", dm_bins)):
                if bins.size and bins.min() >= 0:
                    code[key] = np.bincount(bins, minlength=nbins)[:nbins].astype(np.int64)
        return code

    def _write(self, path: Path, gas: dict[str, np.ndarray] | None, t: float, ic: bool = False,
               dm: dict[str, np.ndarray] | None = None, code: dict[str, Any] | None = None) -> None:
        from . import snapshot
        from .units import snapshot_units
        box = self.scene["box"]
        units, cosmology = snapshot_units(self.scene)  # None, None in a static box
        kwargs: dict[str, Any] = {} if ic else {"steps": self.sim.steps}
        writer = snapshot.write_ic if ic else snapshot.write_snapshot
        writer(str(path), ndim=self.scene.ndim, box_size=box["size"][: self.scene.ndim],
               periodic=box["periodic"], time=t, gas=gas, dm=dm, scene_text=self.scene.to_text(),
               scene_attrs=None, code=code if code is not None else self._code(bins=False), units=units,
               cosmology=cosmology, **kwargs)  # attributes from the text, as asphpm does

    def write_crash_dump(self, out: Path, error: FortranError) -> Path:
        """After a state error: the state the engine holds (the failing step's) as
        <out>/<prefix>_crash.h5 (a name no good snapshot has), marked /Code CrashDump = 1
        with the error's message and facts.  Collective; rank 0 writes."""
        prefix = self.scene["output"]["snapshot_prefix"]
        path = out / f"{prefix}_crash.h5"
        data = self._datasets(self.sim.gas(), self.sim.dm())
        code = self._code()
        code.update({"CrashDump": np.int32(1), "CrashMessage": str(error),
                     "CrashStep": np.int64(error.step if error.step is not None else -1),
                     "CrashParticle": np.int64(error.particle if error.particle is not None else -1),
                     "CrashDt": float(error.dt or 0.0), "CrashCriterion": error.criterion or "none",
                     "CrashQuantity": error.quantity or "none"})
        if self.rank == 0:
            out.mkdir(parents=True, exist_ok=True)
            self._write(path, t=self.sim.time, code=code, **data)
        return path

    def _datasets(self, gas: GasState | GasParticles | None,
                  dm: DMState | DMParticles | None) -> dict[str, Any]:
        h_tensor = self._h_tensor() if isinstance(gas, GasState) else None
        data = {"gas": gas_datasets(gas, self.scene, h_tensor) if gas is not None and gas.m.size else None,
                "dm": dm_datasets(dm) if dm is not None and dm.m.size else None}
        if isinstance(gas, GasState) and self.scene["time"]["timestep"] == "bins":
            gas_bins, dm_bins = self.sim.time_bins()     # collective; -1 before the first block
            for key, bins in (("gas", gas_bins), ("dm", dm_bins)):
                if data[key] is not None and bins.size and bins.min() >= 0:
                    data[key]["TimeBin"] = bins
        return data

    def write_inputs(self, out: Path) -> None:
        """The resolved scene and the IC file (what `asphpm` reads)."""
        if self.rank != 0:
            return
        out.mkdir(parents=True, exist_ok=True)
        self.scene.write(out / "scene.nml")
        self._write(out / self.scene["scene"]["ic_file"], t=self.sim.time, ic=True,
                    **self._datasets(self.gas0, self.dm0))

    # -- evolution -----------------------------------------------------------------
    def evolve(self, out: Path | None, progress: bool = True, figure: bool = True) -> RunResult:
        result = RunResult(out=out or Path("."))
        prefix = self.scene["output"]["snapshot_prefix"]
        t_end = self.scene["time"]["t_end"]
        bar = None
        if progress and self.rank == 0:
            from tqdm import tqdm
            label = "a" if self.scene.comoving else "t"   # scale factors with expansion
            bar = tqdm(total=t_end, initial=self.sim.time, unit=label, desc=self.scene.name, leave=False,
                       disable=None,
                       bar_format="{l_bar}{bar}| " + label + "={n:.4g}/{total:.4g} [{elapsed}<{remaining}]")
        start = time.perf_counter()
        t_last = self.sim.time
        for k, t_out in enumerate(self.scene.output_times()):
            try:
                for t in self.sim.steps_to(t_out, chunk=20):
                    if bar is not None:
                        bar.update(t - t_last)
                        if self.scene["time"]["timestep"] == "bins":   # the occupied bins (gas, then DM)
                            b = self.sim.bins(local=True)
                            bar.set_postfix_str("bins " + " ".join(f"{k}:{c}" for k, c in
                                                                   enumerate(b["gas_hist"] + b["dm_hist"]) if c))
                    t_last = t
            except FortranError as exc:
                if bar is not None:
                    bar.close()
                if exc.code == 3 and out is not None:   # the state went bad: keep it for a post-mortem
                    exc.crash_dump = self.write_crash_dump(out, exc)
                raise
            if out is not None:     # the engine gathers the particles on every rank (collective)
                data = self._datasets(self.sim.gas(), self.sim.dm())
                code = self._code()
                path = out / f"{prefix}_{k:03d}.h5"
                if self.rank == 0:
                    self._write(path, t=self.sim.time, code=code, **data)
                result.snapshots.append(path)
        if bar is not None:
            bar.close()
        result.wall = time.perf_counter() - start
        result.steps = self.sim.steps
        result.timers = self.sim.timers()
        result.pairs = self.sim.pairs()
        result.final_gas = self.sim.gas()
        result.final_dm = self.sim.dm()
        h_tensor = self._h_tensor()          # collective: every rank asks
        if figure and out is not None and self.rank == 0 and self.scene["output"]["figure"]:
            result.figure = self.figure(out, result.final_gas, result.snapshots, h_tensor)
        return result

    def figure(self, out: Path, gas: GasState, snapshots: list[Path] | None = None,
               h_tensor: np.ndarray | None = None) -> Path | None:
        """The scene's figure (asph.figures: one entry point per scene kind)."""
        from . import figures
        return figures.draw(figures.FigureInput(self.scene, out, self.sim.time, snapshots or [],
                                                lambda: gas_datasets(gas, self.scene, h_tensor)))

    def close(self) -> None:
        self.sim.close()
