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

from . import AsphError, __version__
from . import ic as ic_makers
from .engine import GasState, Simulation
from .ic.particles import GasParticles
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


def gas_datasets(gas: GasState | GasParticles, scene: Scene) -> dict[str, np.ndarray]:
    """Snapshot dataset names (DESIGN.md) for the gas arrays; the switch state only
    where shock tracking exists."""
    data = {"Coordinates": gas.x, "Velocities": gas.v, "Masses": gas.m, "ParticleIDs": gas.ids,
            "InternalEnergy": gas.u, "SmoothingLength": gas.h}
    if isinstance(gas, GasState):
        data.update({"Density": gas.rho, "Pressure": gas.pressure})
        if scene["physics"]["viscosity"] == "shock_tracking":
            data["ViscosityOn"] = gas.viscosity_on
    return data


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


class Run:
    """One run of a scene through the engine (used by `asph run`, `asph ic` and `asph bench`)."""

    def __init__(self, scene: Scene, comm: Any | None = None) -> None:
        from mpi4py import MPI
        self.scene = scene
        self.comm = comm if comm is not None else MPI.COMM_WORLD
        self.rank = self.comm.Get_rank()
        self.gas0 = ic_makers.make(scene)
        self.gas0.check(scene["box"]["size"], scene["box"]["periodic"])
        self.sim = Simulation(scene, self.comm)
        self.sim.load_gas(self.gas0)
        self.sim.start()  # the engine checks the particles and computes the first forces

    # -- files ---------------------------------------------------------------------
    def _code(self) -> dict[str, Any]:
        code: dict[str, Any] = {"Version": __version__, "GitRevision": git_revision(),
                                "ActivePhysics": self.sim.active_physics()}
        code.update({f"Timer_{k}": v for k, v in self.sim.timers().items()})
        return code

    def _write(self, path: Path, gas: dict[str, np.ndarray], t: float, ic: bool = False) -> None:
        from . import snapshot
        writer = snapshot.write_ic if ic else snapshot.write_snapshot
        box = self.scene["box"]
        writer(str(path), ndim=self.scene.ndim, box_size=box["size"][: self.scene.ndim],
               periodic=box["periodic"], time=t, gas=gas, dm=None, scene_text=self.scene.to_text(),
               scene_attrs=None, code=self._code())  # attributes from the text, as asphpm does

    def write_inputs(self, out: Path) -> None:
        """The resolved scene and the IC file (what `asphpm` reads)."""
        if self.rank != 0:
            return
        out.mkdir(parents=True, exist_ok=True)
        self.scene.write(out / "scene.nml")
        self._write(out / self.scene["scene"]["ic_file"], gas_datasets(self.gas0, self.scene), self.sim.time, ic=True)

    # -- evolution -----------------------------------------------------------------
    def evolve(self, out: Path | None, progress: bool = True, figure: bool = True) -> RunResult:
        result = RunResult(out=out or Path("."))
        prefix = self.scene["output"]["snapshot_prefix"]
        t_end = self.scene["time"]["t_end"]
        bar = None
        if progress and self.rank == 0:
            from tqdm import tqdm
            bar = tqdm(total=t_end, unit="t", desc=self.scene.name, leave=False, disable=None,
                       bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} [{elapsed}<{remaining}]")
        start = time.perf_counter()
        t_last = self.sim.time
        for k, t_out in enumerate(self.scene.output_times()):
            for t in self.sim.steps_to(t_out, chunk=20):
                if bar is not None:
                    bar.update(t - t_last)
                t_last = t
            if out is not None and self.rank == 0:
                path = out / f"{prefix}_{k:03d}.h5"
                self._write(path, gas_datasets(self.sim.gas(), self.scene), self.sim.time)
                result.snapshots.append(path)
        if bar is not None:
            bar.close()
        result.wall = time.perf_counter() - start
        result.steps = self.sim.steps
        result.timers = self.sim.timers()
        result.pairs = self.sim.pairs()
        result.final_gas = self.sim.gas()
        if figure and out is not None and self.rank == 0 and self.scene["output"]["figure"]:
            result.figure = self.figure(out, result.final_gas)
        return result

    def figure(self, out: Path, gas: GasState) -> Path | None:
        from . import plots
        if self.scene["scene"]["ic"] == "shocktube":
            data = gas_datasets(gas, self.scene)
            return plots.shocktube_figure(self.scene, data, self.sim.time, out / f"{self.scene.name}.png")
        return None

    def close(self) -> None:
        self.sim.close()
