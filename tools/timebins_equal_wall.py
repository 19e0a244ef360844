"""docs/timebins-equal-wall.png: the 1D pancake's L1(log T) of the shocked gas against the
wall time of the evolution, ASPH and SPH each on the time bins and on the global step
(each method's best timestep choice is the lower of its two curves), N = 64 ... 1024 (runs/pancake1d.nml to a/a_c = 1.5; the stored 4000-zone
reference).  Runs the cases alternately, one at a time; prints the table it draws."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from asph.analysis import pancake_errors  # noqa: E402
from asph.driver import Run  # noqa: E402
from asph.reference.pancake1d import Profile  # noqa: E402
from asph.scene import Scene  # noqa: E402
from asph.study import method_overrides  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REF = Profile.load(ROOT / "tests" / "data" / "pancake1d_reference_a1.5.npz")


def one(method: str, n: int, bins: bool) -> tuple[float, float, float]:
    extra = ["time.timestep='bins'"] if bins else []
    scene = Scene.read(ROOT / "runs" / "pancake1d.nml", method_overrides(method, 1) + extra + [
        f"zeldovich.n_side={n}"])
    run = Run(scene)
    t0, c0 = time.perf_counter(), time.process_time()
    run.evolve(None, progress=False, figure=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    g = run.sim.gas()
    e = pancake_errors(scene, g.x[:, 0], g.v[:, 0], g.ids, g.rho, g.u, g.h, REF)
    run.close()
    return cpu, wall, e.l1_logT_shocked


def main(sizes: list[int]) -> None:
    curves = {"ASPH, time bins": ("asph", True), "ASPH, global step": ("asph", False),
              "SPH, global step": ("sph", False), "SPH, time bins": ("sph", True)}
    rows: dict[str, list[tuple[int, float, float]]] = {k: [] for k in curves}
    for n in sizes + [2 * sizes[-1]]:
        for label, (method, bins) in curves.items():
            if method == "asph" and n > sizes[-1] or method == "asph" and not bins and n > 512:
                continue
            cpu, wall, err = one(method, n, bins)
            rows[label].append((n, cpu, err))
            print(f"{label:18} N = {n:5d}  cpu {cpu:8.2f} s  wall {wall:8.2f} s  L1 logT {err:.4f}", flush=True)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for (label, pts), style in zip(rows.items(), ("o-", "s--", "^-", "v--")):
        ax.loglog([p[1] for p in pts], [p[2] for p in pts], style, label=label)
        for n, w, e in pts:
            ax.annotate(str(n), (w, e), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xlabel("CPU time of the evolution [s] (one rank; a shared machine)")
    ax.set_ylabel("L1 log10 T, shocked gas")
    ax.set_title("1D pancake to a/a_c = 1.5: error against cost", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "timebins-equal-wall.png", dpi=110)


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [64, 128, 256, 512, 1024])
