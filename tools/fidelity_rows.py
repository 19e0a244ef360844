"""Row-by-row diagnostic of the 2D pancake (issue 15, docs/fidelity.md §3): run a pancake
scene to a/a_c = 1.5 one step at a time, log per lattice row when its switch fires and when
its entropy first jumps, and print the rows of shocked gas at the end with the metrics.

    python tools/fidelity_rows.py runs/pancake2d_tilted.nml --set zeldovich.n_side=32 --set pm.n_mesh=64

--rows N: how many rows on each side to print (from the centre out).  The run goes straight
to t_end unless --stop-at-outputs: asph run stops at every output time, which changes the
step sequence, and the shocked layer is sensitive to it at the 5-10 % level in L1 (0 deg
23^2: 0.203 / 0.269 straight, 0.212 / 0.301 as asph run).
--lattice: experiment lattices (unperturbed positions replaced for this run only; H
rescaled to h_factor x the lattice's own mean spacing):
  'staggered M'  2M rows along x at spacing 1/(2M), M sites per row at spacing 1/M, odd rows
                 offset by half of it: for a (1, 0) wave this is the 45-degree lattice of
                 n_side = 2M seen in the pancake's own frame (rows 1/(2M) lambda apart, in-row
                 spacing 1/M lambda), so a 0-degree run on it isolates the lattice geometry
                 from the box, the mesh and the angle of the axes;
  'offset M'     M rows of M sites, odd rows offset by half the in-row spacing: the staggered
                 rows at the 0-degree lattice's in-row spacing (rows as far apart as sites);
  'diamond M'    the square lattice rotated by 45 degrees, lattice vectors (1, 1)/M and
                 (1, -1)/M (M^2/2 sites): for a (1, 1) wave its rows are plain sheets
                 as the 0-degree lattice's, at 45 degrees to the box and the mesh.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from asph.analysis import pancake2d as pk
from asph.analysis import rows as rw
from asph.driver import Run
from asph.probes import fold_run
from asph.reference.pancake1d import interpolate_at_q
from asph.reference.profiles import reference_profile
from asph.scene import Scene


def experiment_lattice(kind: str, m: int) -> np.ndarray:
    if kind == "staggered":
        i, j = np.meshgrid(np.arange(2 * m), np.arange(m), indexing="ij")
        x = (i + 0.5) / (2 * m)
        y = np.mod((j + 0.5 + 0.5 * (i % 2)) / m, 1.0)
    elif kind == "offset":
        i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
        x = (i + 0.5) / m
        y = np.mod((j + 0.5 + 0.5 * (i % 2)) / m, 1.0)
    elif kind == "diamond":
        i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
        keep = (i + j) % 2 == 0                       # the sublattice i + j even of the M x M grid
        x, y = (i[keep] + 0.5) / m, (j[keep] + 0.5) / m
    else:
        raise SystemExit(f"unknown experiment lattice {kind!r}")
    return np.stack([x.ravel(), y.ravel()], axis=1)


def use_lattice(scene: Scene, kind: str, m: int) -> None:
    """Replace the unperturbed positions (ICs and the analysis' Lagrangian sites) for this
    process, and rescale the ICs' H = h0 F to h0 = h_factor (1/N)^(1/2)."""
    import asph.analysis.errors as errors
    import asph.ic.cosmological as cosmo
    q = experiment_lattice(kind, m)
    q.setflags(write=False)
    original = cosmo.plane_wave
    nside = int(scene["zeldovich"]["n_side"])

    def plane_wave(sc: Scene):
        out = original(sc)
        if out.gas is not None and out.gas.H is not None:
            out.gas.H = out.gas.H * (nside / np.sqrt(q.shape[0]))
        return out

    def lattice_positions(sc: Scene, ids: np.ndarray) -> np.ndarray:
        return q[(np.asarray(ids, dtype=np.int64) - 1) % q.shape[0]]

    cosmo.unperturbed = lambda sc: q
    cosmo.plane_wave = plane_wave
    errors.lattice_positions = lattice_positions
    rw.lattice_positions = lattice_positions


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene")
    ap.add_argument("--set", action="append", default=[], metavar="GROUP.KEY=VALUE")
    ap.add_argument("--rows", type=int, default=16)
    ap.add_argument("--chunk", type=int, default=1, help="steps between switch samples")
    ap.add_argument("--quiet", action="store_true", help="metrics only, no row table")
    ap.add_argument("--stop-at-outputs", action="store_true",
                    help="stop at the scene's output times on the way, as asph run does (the step "
                         "sequence, and so the shocked layer, differs from a straight run)")
    ap.add_argument("--dump", type=float, nargs="*", default=[], metavar="A_OVER_AC",
                    help="save the folded state (npz) at the first step past each a/a_c")
    ap.add_argument("--dump-to", default="rows_dump", help="npz file prefix for --dump")
    ap.add_argument("--lattice", nargs=2, metavar=("KIND", "M"), default=None)
    args = ap.parse_args()
    scene = Scene.read(args.scene, args.set)
    if args.lattice:
        use_lattice(scene, args.lattice[0], int(args.lattice[1]))
    ref = reference_profile(1.5)
    wall = time.time()
    run = Run(scene)
    g = pk.geometry(scene)
    glass = scene["zeldovich"]["lattice"] == "glass"
    gas = run.sim.gas()
    rows = None if glass else rw.row_index(scene, gas.ids)
    log = None if glass else rw.SwitchLog(rows)
    t_end = float(scene["time"]["t_end"])
    dumps = sorted(args.dump)
    targets = [t_end]
    if args.stop_at_outputs:
        targets = sorted({float(v) for v in scene["time"]["outputs"] if float(v) < t_end} | {t_end})

    def steps():
        for target in targets:
            yield from run.sim.steps_to(target, args.chunk)

    for t in steps():
        if log is not None:
            f = fold_run(scene, run.sim)
            log.record(t / g.a_c, f.T, f.rho, f.viscosity_on)
        if dumps and t / g.a_c >= dumps[0]:
            f = fold_run(scene, run.sim)
            tens = run.sim.tensors()
            np.savez(f"{args.dump_to}_{dumps.pop(0):.3f}.npz", a=t / g.a_c, s=f.s, q=f.q, T=f.T, rho=f.rho,
                     p_in=f.p_in, H=f.H, x=f.x, von=f.viscosity_on, sigma=tens["sigma"],
                     rows=rows if rows is not None else np.zeros(0), normal=g.normal, lam=g.wavelength,
                     ids=run.sim.gas().ids)
    f = fold_run(scene, run.sim)
    steps = run.sim.steps
    run.close()
    e = pk.errors(f, ref)
    print(f"{args.scene} {' '.join(args.set)}: steps {steps}, wall {time.time() - wall:.0f} s")
    print(f"  L1 log T {e.l1_logT_shocked:.3f}  L1 log rho {e.l1_logrho_shocked:.3f}  x_s {e.shock_x:.4f} "
          f"err/h_n {e.shock_error_h:+.2f}  preheat {e.preheat_max:.3f}")
    if glass:
        return 0
    tab = rw.row_table(rows, f.q, f.T, f.rho, f.viscosity_on, f.s)
    ref_a = np.log10(interpolate_at_q(ref, tab.q, "T")) - (2.0 / 3.0) * np.log10(interpolate_at_q(ref, tab.q, "rho"))
    sc = rw.neighbour_scatter(tab, 0.02, ref.shock_q, ref_a)
    print(f"  row scatter of log A - log A_ref: neighbours median {sc['median']:.3f} mean {sc['mean']:.3f}  "
          f"alternation {sc['alternation']:.3f}  rows overtaken {rw.overtaken(tab, 0.02, ref.shock_q)}")
    if args.quiet:
        return 0
    k_of = {int(k): i for i, k in enumerate(log.keys)}
    print(f"  {'row':>4} {'side':>4} {'|q|/lam':>8} {'n':>3} {'log A':>7} {'log T':>7} {'log rho':>7} "
          f"{'dlogA':>6} {'spread':>7} {'switch a/ac':>11} {'shock a/ac':>10}")
    for side in (1, -1):
        sel = np.nonzero(tab.side == side)[0][: args.rows]
        for i in sel:
            k = k_of[int(tab.row[i])]
            print(f"  {tab.row[i]:4d} {side:+4d} {tab.q[i]:8.4f} {tab.count[i]:3d} {tab.log_a[i]:7.3f} "
                  f"{tab.log_t[i]:7.3f} {tab.log_rho[i]:7.3f} {tab.log_a[i] - ref_a[i]:+6.2f} {tab.spread[i]:7.1e} {log.switch_time[k]:11.3f} "
                  f"{log.shock_time[k]:10.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
