"""`asph bench`: the benchmark table (numbers about speed live here, not in tests).

For each case, with standard SPH (viscosity always on) and with ASPH (Paper I's shock
tracking): gas particles, steps, wall seconds of the evolution, particle-updates per
second (particles x steps / wall), neighbour pairs per second (pairs evaluated in the
density and force loops / wall), pair-list builds and reuses, and the density L1 error
against the exact Riemann solution over |x - x0| <= 0.5.  `startup` is the wall time of
a fresh `python -c "import asph.engine, asph.driver"` plus initial conditions and the
first forces, so `startup + wall` is the whole run on one core.
"""
from __future__ import annotations

import subprocess
import sys
import time


from ..analysis import along_normal, shocktube_l1
from ..driver import Run
from ..scene import Scene

#: (label, scene text) of the benchmark cases; the 1D case is runs/sod1d.nml's problem.
CASES = {
    "sod1d": "&scene name='bench_sod1d', ndim=1 / &box size=2.0 / &time t_end=0.2 / &shocktube x0=1.0, n_left=800 /",
    "sod2d": "&scene name='bench_sod2d', ndim=2 / &box size=2.0, 0.3125 / &time t_end=0.2 / "
             "&shocktube x0=1.0, n_left=96 /",
    "sod3d": "&scene name='bench_sod3d', ndim=3 / &box size=2.0, 0.375, 0.375 / &smoothing h_factor=1.0 / "
             "&time t_end=0.2 / &shocktube x0=1.0, n_left=48 /",
}
QUICK = {
    "sod1d": "&scene name='bench_sod1d', ndim=1 / &box size=2.0 / &time t_end=0.05 / &shocktube x0=1.0, n_left=200 /",
    "sod2d": "&scene name='bench_sod2d', ndim=2 / &box size=2.0, 0.625 / &time t_end=0.02 / "
             "&shocktube x0=1.0, n_left=48 /",
    "sod3d": "&scene name='bench_sod3d', ndim=3 / &box size=2.0, 0.75, 0.75 / &smoothing h_factor=1.0 / "
             "&time t_end=0.01 / &shocktube x0=1.0, n_left=24 /",
}


def _import_seconds() -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import asph.engine, asph.driver, asph._engine"], check=True)
    return time.perf_counter() - start


def measure(text: str, overrides: list[str] | None = None) -> dict[str, float]:
    scene = Scene.from_text(text.replace(" / ", " /\n"))
    for item in overrides or []:
        scene = scene.with_override(item)
    t0 = time.perf_counter()
    run = Run(scene)
    t_start = time.perf_counter() - t0
    pairs_per_eval = run.sim.pairs()["pairs"]
    result = run.evolve(out=None, progress=False, figure=False)
    gas = result.final_gas
    assert gas is not None
    s, vs = along_normal(scene, gas.x, gas.v)
    err = shocktube_l1(scene, s, gas.rho, vs, gas.pressure, run.sim.time)
    n = gas.m.size
    steps = result.steps
    # each step evaluates the listed pairs twice (density and force loops)
    pair_evals = 2.0 * steps * 0.5 * (pairs_per_eval + result.pairs["pairs"])
    run.close()
    return {"particles": n, "steps": steps, "wall": result.wall, "start": t_start,
            "updates_per_s": n * steps / result.wall, "pairs_per_s": pair_evals / result.wall,
            "builds": result.pairs["builds"], "reuses": result.pairs["reuses"], "L1_rho": err.rho}


METHODS = {  # label -> overrides: standard SPH against ASPH with Paper I's shock tracking
    "sph": ["physics.hydro='sph'", "physics.viscosity='monaghan'"],
    "asph": ["physics.hydro='asph'", "physics.viscosity='shock_tracking'", "viscosity.switch_time=5.0"],
}


def main(quick: bool = False, repeat: int = 1) -> int:
    cases = QUICK if quick else CASES
    imports = _import_seconds()
    print(f"asph bench ({'quick' if quick else 'full'}; one rank; python start-up + imports {imports:.2f} s)")
    header = (f"{'case':8} {'method':6} {'particles':>9} {'steps':>6} {'wall s':>8} {'startup s':>9} "
              f"{'updates/s':>10} {'pairs/s':>10} {'builds':>6} {'reuses':>6} {'L1 rho':>9}")
    print(header)
    print("-" * len(header))
    ratios = []
    for label, text in cases.items():
        rows = {}
        for method, overrides in METHODS.items():
            def once() -> dict[str, float]:
                return measure(text, overrides)
            best = min((once() for _ in range(max(1, repeat))), key=lambda r: r["wall"])
            rows[method] = best
            print(f"{label:8} {method:6} {best['particles']:9d} {best['steps']:6d} {best['wall']:8.3f} "
                  f"{imports + best['start']:9.3f} {best['updates_per_s']:10.3e} {best['pairs_per_s']:10.3e} "
                  f"{best['builds']:6d} {best['reuses']:6d} {best['L1_rho']:9.2e}")
        # cost of one pair evaluation (density + force loops and everything per step,
        # divided by the pairs evaluated): ASPH over SPH at their own neighbour counts
        ratios.append((label, rows["sph"]["pairs_per_s"] / rows["asph"]["pairs_per_s"],
                       rows["sph"]["updates_per_s"] / rows["asph"]["updates_per_s"]))
    print()
    for label, per_pair, per_update in ratios:
        print(f"{label}: ASPH/SPH cost per pair evaluation {per_pair:.2f}x, per particle-update {per_update:.2f}x")
    if not quick:
        print("target (1D SPH): L1 rho <= 2.6e-3 with 900 particles in < 1.4 s wall including start-up")
    return 0


def pancake2d(quick: bool = False, repeat: int = 1) -> int:
    """`asph bench --pancake2d`: runs/pancake2d_tilted.nml to a/a_c = 1.5 with SPH and ASPH
    (--quick: 32 x 32, mesh 64): steps, wall seconds and the engine's phase timers, the
    shares of hydro (density + forces + smoothing), neighbour search and PM, and the L1
    errors against the 1D reference (asph.analysis.pancake2d, docs/pancake2d.md).  Under
    `mpirun -np N` the run is shared out over the slabs; the timers are the maximum over
    ranks and rank 0 prints."""
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    say = print if comm.Get_rank() == 0 else (lambda *a, **k: None)

    from ..analysis import pancake2d as pk
    from ..probes import fold_run
    from ..reference.profiles import reference_profile
    from ..resources import scene_file
    scene_path = scene_file("pancake2d_tilted.nml")      # the package's copy of runs/
    size = ["zeldovich.n_side=32", "pm.n_mesh=64"] if quick else []
    ref = reference_profile(1.5)
    ranks = comm.Get_size()
    say(f"asph bench --pancake2d ({'quick: 32^2, mesh 64' if quick else '64^2 gas + 64^2 DM, mesh 128'}; "
        f"{ranks} rank{'s' if ranks > 1 else ''})")
    header = (f"{'method':6} {'steps':>6} {'wall s':>8} {'hydro %':>8} {'neighb %':>8} {'PM %':>6} {'other %':>7} "
              f"{'builds':>6} {'L1 logT':>8} {'L1 logrho':>9} {'shock/h':>7}")
    say(header)
    say("-" * len(header))
    for method, overrides in METHODS.items():
        rows = []
        for _ in range(max(1, repeat)):
            scene = Scene.read(scene_path, size + [o for o in overrides if "switch_time" not in o])
            run = Run(scene)
            result = run.evolve(out=None, progress=False, figure=False)
            result.wall = comm.allreduce(result.wall, op=MPI.MAX)
            result.timers = {k: comm.allreduce(v, op=MPI.MAX) for k, v in result.timers.items()}
            e = pk.errors(fold_run(scene, run.sim), ref)
            rows.append((result, e))
            run.close()
        result, e = min(rows, key=lambda r: r[0].wall)
        t = result.timers
        total = sum(t.values())
        hydro = t.get("density", 0) + t.get("forces", 0) + t.get("smoothing", 0)
        share = {k: 100.0 * v / total for k, v in (("hydro", hydro), ("neighbours", t.get("neighbours", 0)),
                                                    ("pm", t.get("gravity", 0)))}
        other = 100.0 - sum(share.values())
        say(f"{method:6} {result.steps:6d} {result.wall:8.2f} {share['hydro']:8.1f} {share['neighbours']:8.1f} "
              f"{share['pm']:6.1f} {other:7.1f} {result.pairs['builds']:6d} {e.l1_logT_shocked:8.3f} "
              f"{e.l1_logrho_shocked:9.3f} {e.shock_error_h:7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(quick="--quick" in sys.argv))
