"""`asph bench --hdm2d`: the paper-resolution 2D HDM universe (runs/hdm2d.nml) for a wall
budget: how far it gets, the engine's phase timers, and an extrapolation of the whole
z = 24 -> 0 run.

The run starts from the paper's ICs (16,384 gas + 245,760 DM, PM 1024^2) and steps until
`budget` seconds of wall time have passed (or a = 1).  Printed: steps, a reached, wall,
seconds per step, the share of each phase (the engine's timers, the maximum over ranks),
and two extrapolations of the whole run: (1) at the measured cost per step, with the step
count of the small universe (runs/hdm2d_small.nml, run here to z = 0 first unless
--no-small) scaled by the ratio of the gas lattice spacings (the Courant and tensor limits
scale with the smoothing lengths, 4x smaller at the paper's resolution); (2) the
measured steps per unit ln a kept constant (a lower bound: the steps get shorter once the
pancakes shock).  Under `mpirun -np N` the ranks share the run; rank 0 prints, with a
per-rank table (each rank's phase seconds, its own gas, halo and dark matter, its slab and
peak memory) after each run.
"""
from __future__ import annotations

import math
import resource
import time
from pathlib import Path

import numpy as np

#: Paper I: "approximately 10 hours of Cray Y-MP time running at 153 Megaflops"
PAPER_SECONDS = 10 * 3600.0


def _scene_path(name: str) -> Path:
    from ..resources import scene_file     # the package's copy of runs/<name>
    return scene_file(name)


def _timers_max(comm, timers: dict[str, float]) -> dict[str, float]:
    from mpi4py import MPI
    return {k: comm.allreduce(v, op=MPI.MAX) for k, v in timers.items()}


def rank_table(comm, sim) -> list[str]:
    """Lines of the per-rank table (collective): every rank's phase seconds, its own gas,
    halo gas and dark matter, and its peak memory, so that an imbalance between the slabs
    is seen (the phase table above it is the maximum over ranks)."""
    timers = sim.timers()
    dec = sim.decomposition()
    row = {"timers": timers, "dec": dec, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    rows = comm.gather(row, root=0)
    if comm.Get_rank() != 0 or rows is None:
        return []
    names = sorted(timers, key=lambda k: -max(r["timers"][k] for r in rows))
    lines = ["  per rank: " + " ".join(f"{k[:10]:>10}" for k in names)
             + f" {'gas':>7} {'halo':>6} {'dm':>7} {'slab':>13} {'peak MB':>8}"]
    for r, row in enumerate(rows):
        d = row["dec"]
        lines.append(f"  rank {r:3d}: " + " ".join(f"{row['timers'][k]:10.2f}" for k in names)
                     + f" {d['gas']:7d} {d['halo']:6d} {d['dm']:7d} {d['slab_lo']:6.3f}-{d['slab_hi']:.3f}"
                     + f" {row['peak_mb']:8.0f}")
    return lines


def steps_profile(scene_name: str, overrides: list[str] | None = None
                  ) -> tuple[list[tuple[float, int]], float, list[str]]:
    """(a, steps) at every chunk of a run of the scene to its t_end, its wall time and the
    per-rank table at its end (rank 0; empty elsewhere)."""
    from ..driver import Run
    from ..scene import Scene
    scene = Scene.read(_scene_path(scene_name), overrides or [])
    run = Run(scene)
    rows = [(run.sim.time, 0)]
    t0 = time.perf_counter()
    for t in run.sim.steps_to(float(scene["time"]["t_end"]), chunk=10):
        rows.append((t, run.sim.steps))
    wall = run.comm.bcast(time.perf_counter() - t0, root=0)
    table = rank_table(run.comm, run.sim)
    run.close()
    return rows, wall, table


def main(budget: float = 180.0, small: bool = True, overrides: list[str] | None = None) -> int:
    from mpi4py import MPI

    from ..driver import Run
    from ..scene import Scene
    comm = MPI.COMM_WORLD
    rank, ranks = comm.Get_rank(), comm.Get_size()
    say = print if rank == 0 else (lambda *a, **k: None)
    say(f"asph bench --hdm2d: runs/hdm2d.nml (16,384 gas + 245,760 DM, PM 1024^2), {ranks} rank"
        f"{'s' if ranks > 1 else ''}, wall budget {budget:g} s (a busy shared machine: timings are indicative)")
    small_rows = None
    if small:
        small_rows, small_wall, table = steps_profile("hdm2d_small.nml", overrides)
        say(f"  small universe (runs/hdm2d_small.nml) to z = 0: {small_rows[-1][1]} steps, {small_wall:.1f} s")
        for line in table:
            say(line)
    scene = Scene.read(_scene_path("hdm2d.nml"), overrides or [])
    t0 = time.perf_counter()
    run = Run(scene)
    t_ic = time.perf_counter() - t0
    a0 = run.sim.time
    t0 = time.perf_counter()
    wall = 0.0
    for _ in run.sim.steps_to(float(scene["time"]["t_end"]), chunk=5):
        wall = comm.bcast(time.perf_counter() - t0, root=0)
        if wall > budget:
            break
    a, steps = run.sim.time, run.sim.steps
    timers = _timers_max(comm, run.sim.timers())
    bins = run.sim.bins() if scene["time"]["timestep"] == "bins" else None
    peak_mb = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, op=MPI.MAX)
    table = rank_table(comm, run.sim)
    run.close()
    per_step = wall / max(steps, 1)
    say(f"  initial conditions + first forces {t_ic:.1f} s; {steps} steps from a = {a0:g} to a = {a:.4g} "
        f"(z = {1 / a - 1:.2f}) in {wall:.1f} s: {per_step:.3f} s per step; peak memory per rank {peak_mb:.0f} MB")
    if bins is not None:
        n_dm = max(int(bins["dm_hist"].sum()), 1)
        say(f"  time bins: {bins['syncs']} ticks, {bins['gas_updates']} gas and {bins['dm_updates']} dark-matter "
            f"updates ({bins['dm_updates'] / n_dm:.0f} per dark-matter particle: with &time long_range = 'step' "
            f"the long-range steps, i.e. PM solves), gas on bins {np.nonzero(bins['gas_hist'])[0].tolist()}")
    total = sum(timers.values()) or 1.0
    say(f"  {'phase':14} {'seconds':>8} {'share %':>8}")
    for k, v in sorted(timers.items(), key=lambda kv: -kv[1]):
        say(f"  {k:14} {v:8.2f} {100.0 * v / total:8.1f}")
    say(f"  {'(sum)':14} {total:8.2f}")
    for line in table:
        say(line)
    if a < 1.0 and steps:
        rate = steps / math.log(a / a0)
        low = rate * math.log(1.0 / a0) * per_step
        say(f"  extrapolation (1), constant steps per ln a ({rate:.0f}): {low:.0f} s for z = 24 -> 0 (a lower bound)")
        if small_rows is not None:
            small_steps = small_rows[-1][1]
            # steps of the small run up to the a reached here, for the scaling of the rest
            done_small = max(s for t, s in small_rows if t <= a) or 1
            scale = steps / done_small
            est = small_steps * max(scale, 4.0) * per_step
            say(f"  extrapolation (2), the small run's {small_steps} steps x {max(scale, 4.0):.1f} (measured "
                f"{scale:.1f}x its steps to this a; 4x = the spacing ratio): {est:.0f} s = {est / 60:.1f} min")
        say(f"  Paper I: ~{PAPER_SECONDS / 3600:.0f} h on a Cray Y-MP (153 Mflop/s); target <= 120 s on 2 ranks")
    return 0
