"""docs/fidelity.md §1-2: the 1D pancake's shock position and both views of its error, ASPH
and SPH against the independent Lagrangian VNR reference solver at the same mass resolution.

    python tools/fidelity_1d.py [--n 64 128 256] [--set GROUP.KEY=VALUE ...]

Runs runs/pancake1d.nml at each N (ASPH, and SPH with --sph), and
asph.reference.pancake1d.solve with N/2 zones on the half wave; prints x_s, its error in h,
the per-particle L1 and the Fig. 1 view, and the entropy excess of the shocked layer.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from asph.analysis import pancake_errors, pancake_lagrangian
from asph.driver import Run
from asph.reference.pancake1d import Profile, interpolate_at_q, solve
from asph.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
SPH = ["physics.hydro='sph'", "physics.viscosity='monaghan'", "smoothing.h_rule='pseudo3d'"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--sph", action="store_true", help="also run Paper I's SPH")
    ap.add_argument("--set", action="append", default=[], metavar="GROUP.KEY=VALUE")
    args = ap.parse_args()
    ref = Profile.load(ROOT / "tests" / "data" / "pancake1d_reference_a1.5.npz")
    print(f"{'run':6} {'N':>5} {'x_s':>8} {'err[h]':>7} {'L1T':>6} {'L1rho':>6} {'L1T logd':>8} {'L1rho logd':>10} "
          f"{'dlogA layer':>11}   VNR x_s  (no limiter)")
    for n in args.n:
        vnr = {lim: solve([1.5], n_gas=n // 2, limiter=lim)[1.5].shock_x for lim in (True, False)}
        for label, extra in [("asph", [])] + ([("sph", SPH)] if args.sph else []):
            scene = Scene.read(ROOT / "runs" / "pancake1d.nml", [f"zeldovich.n_side={n}"] + extra + args.set)
            with tempfile.TemporaryDirectory() as tmp:
                run = Run(scene)
                run.evolve(Path(tmp), progress=False, figure=False)
                g = run.sim.gas()
                run.close()
            e = pancake_errors(scene, g.x[:, 0], g.v[:, 0], g.ids, g.rho, g.u, g.h, ref)
            q = pancake_lagrangian(scene, g.ids)
            entropy = (2.0 / 3.0) * g.u / (g.rho / 0.5) ** (2.0 / 3.0)
            entropy_ref = interpolate_at_q(ref, q, "T") / interpolate_at_q(ref, q, "rho") ** (2.0 / 3.0)
            layer = (q > 0.05) & (q < ref.shock_q)
            excess = float(np.mean(np.log10(entropy[layer] / entropy_ref[layer])))
            print(f"{label:6} {n:5d} {e.shock_x:8.5f} {e.shock_error_h:+7.2f} {e.l1_logT_shocked:6.3f} "
                  f"{e.l1_logrho_shocked:6.3f} {e.l1_logT_log:8.3f} {e.l1_logrho_log:10.3f} {excess:+11.3f}   "
                  f"{vnr[True]:.5f}  ({vnr[False]:.5f})", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
