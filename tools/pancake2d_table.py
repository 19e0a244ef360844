"""The table of docs/pancake2d.md: the 2D pancake at three angles (ASPH) and at 45 degrees
(SPH) to a/a_c = 1.5, against the 1D reference, with the metrics of asph.pancake2d.

    python tools/pancake2d_table.py [--set GROUP.KEY=VALUE ...]   (about 5 min on one core)

Overrides apply to every run (e.g. --set viscosity.heating='shared').
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from asph.analysis import pancake2d as pk
from asph.probes import fold_run
from asph.reference.profiles import reference_profile
from asph.driver import Run
from asph.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
RUNS = [("ASPH 45°", "pancake2d_tilted", []),
        ("ASPH 0°", "pancake2d_aligned", []),
        ("ASPH (2,1)", "pancake2d_21", []),
        ("SPH 45°", "pancake2d_tilted", ["physics.hydro='sph'", "physics.viscosity='monaghan'"])]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", action="append", default=[], metavar="GROUP.KEY=VALUE")
    args = ap.parse_args()
    ref = reference_profile(1.5)
    print(f"{'run':11} {'steps':>5} {'L1 logT':>7} {'L1 logrho':>9} {'x_s':>7} {'err/h_n':>7} "
          f"{'preheat>2h':>10} {'n':>4} {'precursor':>9} {'H angle med/p90/max':>22} {'wall s':>6}")
    folded = {}
    for label, name, extra in RUNS:
        scene = Scene.read(ROOT / "runs" / f"{name}.nml", extra + args.set)
        run = Run(scene)
        result = run.evolve(None, progress=False, figure=False)
        f = fold_run(scene, run.sim)
        run.close()
        e = pk.errors(f, ref)
        folded[label] = f
        angles = "—"
        if f.H is not None:
            al = pk.tensor_alignment(f, pk.geometry(scene).normal, np.abs(f.q) < ref.shock_q)
            angles = f"{al['median']:.2g}/{al['p90']:.2g}/{al['max']:.2g}"
        print(f"{label:11} {result.steps:5d} {e.l1_logT_shocked:7.3f} {e.l1_logrho_shocked:9.3f} "
              f"{e.shock_x:7.4f} {e.shock_error_h:+7.2f} {e.preheat_max:10.3f} {e.preheated:4d} "
              f"{e.precursor_h:9.2f} {angles:>22} {result.wall:6.1f}", flush=True)
    print("orientation: row-averaged Lagrangian profiles, 6 bins over 0.02 < |q|/lambda < 0.25, mean |dlog10|")
    asph = [label for label, _, _ in RUNS if label.startswith("ASPH")]
    for i, a in enumerate(asph):
        for b in asph[i + 1:]:
            d = pk.orientation_difference(folded[a], folded[b], nbins=6)
            print(f"  {a} vs {b}: T {d['dlogT']:.3f}  rho {d['dlogrho']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
