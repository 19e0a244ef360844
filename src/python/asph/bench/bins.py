"""`asph bench --bins`: the global step against the time bins, side by side, per case.

Per run: the steps (global steps, or steps of the smallest active bin), the particle
updates (gas and dark matter kicked: N x steps for the global step), the mean fraction of
the particles active per step, the wall seconds of the evolution, the share of the
neighbour search in the engine's time, the gravity (PM or sheets) milliseconds per step
(one solve per step in both modes), the accuracy (the case's metric), and for the bins
row the ratios global/bins of wall time and of updates.  Timings are of one run on
whatever else the machine is doing; `--repeat` keeps the fastest.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..driver import Run
from ..scene import Scene

BINS = ["time.timestep='bins'"]
ASPH = ["physics.hydro='asph'", "physics.viscosity='shock_tracking'", "smoothing.h_rule='density'"]


def _scene_file(name: str) -> Path:
    from ..resources import scene_file     # the package's copy of runs/<name>
    return scene_file(name)


def _energy(gas: Any) -> float:
    v = np.asarray(gas.v).reshape(gas.m.size, -1)
    return float(np.sum(gas.m * (0.5 * np.sum(v * v, axis=1) + gas.u)))


def _pancake1d(n: int) -> tuple[Scene, Callable[[Run], dict[str, float]]]:
    from ..analysis import pancake_errors
    from ..reference.profiles import reference_profile
    a = 1.5 / 7.0
    scene = Scene.read(_scene_file("pancake1d.nml"), ASPH + [
        f"zeldovich.n_side={n}"])
    ref = reference_profile(1.5)          # the stored 4000-zone reference

    def metric(run: Run) -> dict[str, float]:
        g = run.sim.gas()
        e = pancake_errors(scene, g.x[:, 0], g.v[:, 0], g.ids, g.rho, g.u, g.h, ref)
        return {"error": e.l1_logT_shocked, "note": f"logrho {e.l1_logrho_shocked:.4f} x_s {e.shock_x:.5f} "
                                                     f"preheated {e.preheated}"}
    assert abs(scene["time"]["t_end"] - a) < 1e-12
    return scene, metric


def _pancake2d(quick: bool) -> tuple[Scene, Callable[[Run], dict[str, float]]]:
    from ..analysis import pancake2d as pk
    from ..probes import fold_run
    from ..reference.profiles import reference_profile
    size = ["zeldovich.n_side=32", "pm.n_mesh=64"] if quick else []
    scene = Scene.read(_scene_file("pancake2d_tilted.nml"), size)
    ref = reference_profile(1.5)

    def metric(run: Run) -> dict[str, float]:
        e = pk.errors(fold_run(scene, run.sim), ref)
        return {"error": e.l1_logT_shocked, "note": f"logrho {e.l1_logrho_shocked:.4f} shock {e.shock_error_h:+.2f} h "
                                                     f"preheat max {e.preheat_max:.3f}x"}
    return scene, metric


def _sod(text: str) -> tuple[Scene, Callable[[Run], dict[str, float]]]:
    from ..analysis import along_normal, shocktube_l1
    scene = Scene.from_text(text.replace(" / ", " /\n"))

    def metric(run: Run) -> dict[str, float]:
        g = run.sim.gas()
        s, vs = along_normal(scene, g.x, g.v)
        return {"error": shocktube_l1(scene, s, g.rho, vs, g.pressure, run.sim.time).rho}
    return scene, metric


def _sedov(n: int) -> tuple[Scene, Callable[[Run], dict[str, float]]]:
    from ..analysis import blast_shock_radius
    from ..reference.sedov import shock_radius
    scene = Scene.read(_scene_file("sedov2d.nml"), [f"sedov.n_side={n}", "time.timestep='global'"])

    def metric(run: Run) -> dict[str, float]:
        g = run.sim.gas()
        sd = scene["sedov"]
        r_ref = float(shock_radius(2, scene["hydro"]["gamma"], sd["energy"], sd["rho0"], run.sim.time))
        return {"error": blast_shock_radius(scene, g.x, g.rho) / r_ref - 1.0}
    return scene, metric


def cases(quick: bool) -> dict[str, tuple[str, Callable[[], tuple[Scene, Callable[[Run], dict[str, float]]]]]]:
    from .hydro import CASES, QUICK
    sod = QUICK if quick else CASES
    return {
        "pancake1d": ("L1 logT", lambda: _pancake1d(128 if quick else 512)),
        "pancake2d": ("L1 logT", lambda: _pancake2d(quick)),
        "sod1d": ("L1 rho", lambda: _sod(sod["sod1d"])),
        "sod2d": ("L1 rho", lambda: _sod(sod["sod2d"])),
        "sod3d": ("L1 rho", lambda: _sod(sod["sod3d"])),
        "sedov2d": ("R/Rref-1", lambda: _sedov(32 if quick else 64)),
    }


def measure(scene: Scene, metric: Callable[[Run], dict[str, float]], bins: bool) -> dict[str, float]:
    if bins:
        for item in BINS:
            scene = scene.with_override(item)
    run = Run(scene)
    e0 = _energy(run.sim.gas()) if scene["physics"]["hydro"] != "none" else 0.0
    t0 = time.perf_counter()
    result = run.evolve(out=None, progress=False, figure=False)
    wall = time.perf_counter() - t0
    n = (result.final_gas.m.size if result.final_gas is not None else 0) + \
        (result.final_dm.m.size if result.final_dm is not None else 0)
    counters = run.sim.bins()
    updates = counters["gas_updates"] + counters["dm_updates"] if bins else result.steps * n
    timers = result.timers
    row = {"n": n, "steps": result.steps, "updates": updates, "active": updates / max(1, result.steps * n),
           "wall": wall, "neighbours": timers.get("neighbours", 0.0) / max(1e-30, sum(timers.values())),
           "builds": result.pairs["builds"], "pm_per_step": timers.get("gravity", 0.0) / max(1, result.steps)}
    row.update(metric(run))
    if scene["physics"]["expansion"] == "none" and e0:
        row["dE"] = _energy(run.sim.gas()) / e0 - 1.0
    run.close()
    return row


def main(quick: bool = False, repeat: int = 1, only: list[str] | None = None) -> int:
    table = cases(quick)
    print(f"asph bench --bins ({'quick' if quick else 'full'}; one rank; wall = the evolution, this machine, "
          "as loaded as it is)")
    header = (f"{'case':9} {'timestep':8} {'N':>6} {'steps':>6} {'updates':>9} {'active %':>8} {'wall s':>7} "
              f"{'neighb %':>8} {'grav ms':>7} {'error':>9} {'metric':>9} {'dE/E':>9} {'wall x':>6} {'upd x':>6}")
    print(header)
    print("-" * len(header))
    for label, (metric_name, make) in table.items():
        if only and label not in only:
            continue
        rows = {}
        for mode in ("global", "bins"):
            scene, metric = make()
            runs = [measure(scene, metric, mode == "bins") for _ in range(max(1, repeat))]
            rows[mode] = min(runs, key=lambda r: r["wall"])
        for mode, r in rows.items():
            ratio = ""
            if mode == "bins":
                ratio = f"{rows['global']['wall'] / r['wall']:6.2f} {rows['global']['updates'] / r['updates']:6.2f}"
            de = f"{r['dE']:+9.1e}" if "dE" in r else f"{'':>9}"
            print(f"{label:9} {mode:8} {r['n']:6d} {r['steps']:6d} {r['updates']:9.3e} {100 * r['active']:8.1f} "
                  f"{r['wall']:7.2f} {100 * r['neighbours']:8.1f} {1e3 * r['pm_per_step']:7.2f} {r['error']:9.4f} "
                  f"{metric_name:>9} {de} {ratio:13} {r.get('note', '')}")
    return 0
