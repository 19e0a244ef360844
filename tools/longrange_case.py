"""One run of a scene with `&time timestep = 'bins'` for the long-range-step measurements of
docs/timebins.md and docs/hdm2d.md: wall time, ticks, particle updates, PM solves, the
Layzer-Irvine residual (expansion; 40 samples in ln a) and the phase timers.

    python tools/longrange_case.py runs/hdm2d_small.nml [--set KEY=VALUE ...] [--a-end A]

`--set "time.long_range='tick'"` gives the every-tick solve to compare with.
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    from asph.analysis import pancake2d as pk
    from asph.driver import Run
    from asph.probes import state_energies
    from asph.scene import Scene
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--a-end", type=float, default=None)
    ap.add_argument("--samples", type=int, default=40)
    args = ap.parse_args()
    scene = Scene.read(args.scene, ["time.timestep='bins'", *args.set])
    run = Run(scene)
    sim = run.sim
    a0 = float(scene["time"]["a_start"]) if scene["physics"]["expansion"] == "eds" else 0.0
    t_end = args.a_end or float(scene["time"]["t_end"])
    expanding = scene["physics"]["expansion"] == "eds"
    grid = np.geomspace(a0, t_end, args.samples + 1)[1:] if expanding else np.linspace(0, t_end, args.samples + 1)[1:]
    outs = [t for t in scene.output_times() if t <= t_end]
    samples = [state_energies(scene, sim)] if expanding else []
    t0 = time.perf_counter()
    engine_wall = 0.0
    for t in sorted(set(np.round(grid, 12)) | set(np.round(outs, 12))):
        w = time.perf_counter()
        sim.evolve_to(float(t))
        engine_wall += time.perf_counter() - w
        if expanding:
            samples.append(state_energies(scene, sim))
    wall = time.perf_counter() - t0
    b = sim.bins()
    ndm = int(b["dm_hist"].sum())
    timers = sim.timers()
    if run.comm.Get_rank() == 0:
        li = pk.layzer_irvine(samples).max() if expanding else float("nan")
        print(f"{args.scene} {' '.join(args.set)}: engine wall {engine_wall:.1f} s (with samples {wall:.1f} s), "
              f"ticks {b['syncs']}, gas updates {b['gas_updates']}, dm updates {b['dm_updates']} "
              f"({b['dm_updates'] / max(ndm, 1):.0f} per DM particle), LI max {li:.2e}")
        print("  gas bins", np.nonzero(b["gas_hist"])[0].min(), "-", np.nonzero(b["gas_hist"])[0].max(),
              " dm bins", np.nonzero(b["dm_hist"])[0].min(), "-", np.nonzero(b["dm_hist"])[0].max())
        tot = sum(timers.values())
        print("  " + ", ".join(f"{k} {v:.1f} s ({100 * v / tot:.0f} %)"
                                for k, v in sorted(timers.items(), key=lambda kv: -kv[1])))
    run.close()


if __name__ == "__main__":
    main()
