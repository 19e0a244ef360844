"""The Python driver: scene -> initial conditions -> engine -> snapshots -> figure.

Every check of the input (scene, initial conditions, the engine's own reading of the
scene and of the particles, the output directory) happens before anything is written.
Under MPI every rank evolves the engine; rank 0 writes files and prints.
"""
from __future__ import annotations

import os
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

    def __init__(self, scene: Scene, comm: Any | None = None, restart: Path | None = None,
                 fallback: bool = False) -> None:
        """`restart`: continue from the newest good checkpoint in that directory instead of
        making initial conditions (docs/restart.md); `fallback`: a corrupt newest one falls
        back to the previous generation."""
        from mpi4py import MPI
        self.scene = scene
        self.comm = comm if comm is not None else MPI.COMM_WORLD
        self.rank = self.comm.Get_rank()
        self.sim = Simulation(scene, self.comm)  # the engine checks the scene first
        self.first_output = 0                     # the index of the first output time to write
        if restart is not None:
            from . import checkpoint
            next_output, path = checkpoint.restore(self.sim, restart, scene, fallback, self.comm)
            self.first_output = next_output - 1
            self.gas0 = self.dm0 = None
            if self.rank == 0:
                print(f"asph: restart from '{path}' (step {self.sim.steps}, "
                      f"{'a' if scene.comoving else 't'} = {self.sim.time:.6g}; next snapshot {self.first_output:03d})")
            return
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
        total, lines = self.sim.warnings()          # the run's non-fatal anomalies (asph_warnings)
        code.update({"WarningCount": np.int64(total), "Warnings": list(lines) if lines else "none"})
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
        if isinstance(gas, GasState):   # the engine's state: every allocated field with a dataset (collective)
            return {"gas": self.sim.snapshot_datasets("gas") if gas.m.size else None,
                    "dm": self.sim.snapshot_datasets("dm") if dm is not None and dm.m.size else None}
        return {"gas": gas_datasets(gas, self.scene) if gas is not None and gas.m.size else None,
                "dm": dm_datasets(dm) if dm is not None and dm.m.size else None}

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
        # the bar's measure of progress: t, or with expansion the superconformal time tau =
        # -2 a^(-1/2) (EdS, PHYSICS.md §1.4) as a fraction of the run's: the steps are
        # (Courant) short in tau once structure forms, so the time to go, from the recent
        # wall per unit of it (tqdm's smoothed rate), is not a fraction of a or of steps
        if self.scene.comoving:
            tau0, tau1 = -2.0 / np.sqrt(self.sim.time), -2.0 / np.sqrt(t_end)

            def measure(t: float) -> float:
                return (-2.0 / np.sqrt(t) - tau0) / (tau1 - tau0)
        else:
            def measure(t: float) -> float:
                return t
        if progress and self.rank == 0:
            from tqdm import tqdm
            if self.scene.comoving:
                fmt = "{l_bar}{bar}| [{elapsed}<{remaining} by superconformal time{postfix}]"
                bar = tqdm(total=1.0, initial=0.0, desc=f"{self.scene.name} z={1.0 / self.sim.time - 1.0:.3g}",
                           leave=False, disable=None, bar_format=fmt)
            else:
                bar = tqdm(total=t_end, initial=self.sim.time, unit="t", desc=self.scene.name, leave=False,
                           disable=None, bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} [{elapsed}<{remaining}]")
        start = time.perf_counter()
        t_last = self.sim.time
        cadence = _Cadence(self, out)
        for k, t_out in enumerate(self.scene.output_times()):
            if k < self.first_output:             # written before the checkpoint it restarted from
                result.snapshots.append((out or Path(".")) / f"{prefix}_{k:03d}.h5")
                continue
            try:
                for t in self.sim.steps_to(t_out, chunk=cadence.chunk):
                    cadence.after_steps(next_output=k + 1)
                    if bar is not None:
                        if self.scene.comoving:
                            bar.set_description_str(f"{self.scene.name} z={1.0 / t - 1.0:.3g}", refresh=False)
                        if self.scene["time"]["timestep"] == "bins":   # the occupied bins (gas, then DM)
                            b = self.sim.bins(local=True)
                            bar.set_postfix_str("bins " + " ".join(f"{k}:{c}" for k, c in
                                                                   enumerate(b["gas_hist"] + b["dm_hist"]) if c),
                                                refresh=False)
                        bar.update(measure(t) - measure(t_last))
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
                cadence.after_output(next_output=k + 2)
        cadence.close()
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


class _Cadence:
    """When `asph run` writes checkpoints (&output checkpoint_every, checkpoint_steps,
    checkpoint_at_outputs) and what SIGTERM/SIGINT do: finish the step, checkpoint, exit
    with checkpoint.STOPPED (docs/restart.md).  The ranks agree on both after each chunk."""

    def __init__(self, run: Run, out: Path | None) -> None:
        import signal
        self.run, self.out = run, out
        output = run.scene["output"]
        self.every = float(output["checkpoint_every"])
        self.steps = int(output["checkpoint_steps"])
        self.at_outputs = bool(output["checkpoint_at_outputs"])
        self.last_step = run.sim.steps
        self.last_wall = time.monotonic()
        self.signal = 0
        self.chunk = 20 if self.steps == 0 else max(1, min(20, self.steps))
        self.previous: dict[int, Any] = {}
        if out is not None:
            for sig in (signal.SIGTERM, signal.SIGINT):
                try:
                    self.previous[sig] = signal.signal(sig, self._caught)
                except ValueError:     # not the main thread: signals stay as they are
                    break

    def _caught(self, signum: int, frame: Any) -> None:
        self.signal = signum

    def after_steps(self, next_output: int) -> None:
        if self.out is None:
            return
        hook = os.environ.get("ASPH_TEST_SIGNAL_AT_STEP")    # tests only: SIGTERM at a known step
        if hook and self.run.sim.steps >= int(hook) and not self.signal:
            import signal
            os.kill(os.getpid(), signal.SIGTERM)
        wall = 1 if self.run.rank == 0 and self.every > 0 and time.monotonic() - self.last_wall >= self.every else 0
        from mpi4py import MPI
        stop = self.run.comm.allreduce(self.signal, op=MPI.MAX)
        wall = self.run.comm.allreduce(wall, op=MPI.MAX)
        due = wall or (self.steps > 0 and self.run.sim.steps - self.last_step >= self.steps)
        if (due and self.run.sim.steps != self.last_step) or stop:
            self._write(next_output)
        if stop:
            if self.run.rank == 0:
                print(f"asph: stopped by signal {stop} at step {self.run.sim.steps}; checkpoint written; "
                      f"continue with --restart (exit {STOPPED_CODE})", flush=True)
            raise SystemExit(STOPPED_CODE)

    def after_output(self, next_output: int) -> None:
        if self.out is not None and self.at_outputs:
            self._write(next_output)
        self.after_steps(next_output)

    def _write(self, next_output: int) -> None:
        from . import checkpoint
        assert self.out is not None
        checkpoint.write(self.run, self.out, next_output)
        self.last_step = self.run.sim.steps
        self.last_wall = time.monotonic()

    def close(self) -> None:
        import signal
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


STOPPED_CODE = 75     # checkpoint.STOPPED, without importing h5py here
