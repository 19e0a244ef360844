"""One case of `asph bench --bins` in its own process, for `farm-bench` (docs/timebins.md).

    python tools/bins_case.py p1|p2 bins|global [quick] [override ...]

p1: the 1D pancake, ASPH, N = 512 (128 with `quick`); p2: the 2D tilted pancake
(runs/pancake2d_tilted.nml; 32^2 with `quick`).  Prints the evolution's wall seconds, the
steps, the pair-list and bin counters, the engine's phase timers and the case's errors.
Run from the repository (the bench reads runs/).
"""
from __future__ import annotations

import sys
import time

from asph.bench import bins as bb
from asph.driver import Run


def main(argv: list[str]) -> int:
    case, mode = argv[0], argv[1]
    quick = len(argv) > 2 and argv[2] == "quick"
    make = {"p1": lambda: bb._pancake1d(128 if quick else 512), "p2": lambda: bb._pancake2d(quick)}[case]
    scene, metric = make()
    if mode == "bins":
        scene = scene.with_override(bb.BINS[0])
    for item in argv[3:]:
        scene = scene.with_override(item)
    run = Run(scene)
    t0 = time.perf_counter()
    res = run.evolve(out=None, progress=False, figure=False)
    wall = time.perf_counter() - t0
    counters = {k: v for k, v in run.sim.bins().items() if "hist" not in k}
    print(case, mode, f"wall {wall:.2f} s, steps {res.steps}", res.pairs, counters)
    total = sum(res.timers.values())
    print(" ".join(f"{k} {v:.2f} s ({100 * v / total:.0f} %)" for k, v in res.timers.items()))
    print(metric(run))
    run.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
