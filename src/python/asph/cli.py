"""`asph`: the command line.

    asph run SCENE [--out DIR] [--set group.key=value ...] [--force] [--no-figure] [--restart DIR]
    asph ic SCENE [--out DIR] [--set ...] [--force]
    asph check SCENE [--set ...]
    asph check --stability [--quick]
    asph info SNAPSHOT
    asph compare SNAPSHOT --reference [FILE]
    asph plot --ellipses SNAPSHOT [--region X0 X1 Y0 Y1] [--scale 0.15]
    asph bench [--quick] [--pm] [--pancake2d] [--bins] [--hdm2d [--budget S]]
    asph study STUDY [--out DIR] [--cache DIR] [--jobs N] [--repeat N] [--predict SIZE] [--list]
    asph power SNAPSHOT [--species dm|gas|all] [--mesh N] [--out PNG]

Exit codes: 0 success; 2 bad input (scene, initial conditions, output directory), with
one line `asph: error: ...` on stderr and nothing written; 3 the run failed (the state
went bad: the message names the step, the particle and the quantity; `asph study`: a run
failed, recorded in the study's table); 1 anything else.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from . import AsphError, FortranError, SceneError, __version__
from .checkpoint import CheckpointError

EXAMPLES = """examples:
  asph run runs/sod1d.nml                       run the default scene into out/sod1d/
  asph run runs/sod2d.nml --out /tmp/s2 --set time.t_end=0.05
  asph ic runs/sod3d.nml && mpirun -np 2 asphpm runs/sod3d.nml
  asph info out/sod1d/snap_000.h5
  asph study runs/studies/sod1d.nml             error against wall time of SPH and ASPH
"""


def _add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", type=Path, help="scene file (a Fortran namelist, e.g. runs/sod1d.nml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="GROUP.KEY=VALUE",
                   help="override one scene key, value in namelist syntax (repeatable), e.g. time.t_end=0.1")


def _add_out_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default: out/<scene name>); must be new or empty unless --force")
    p.add_argument("--force", action="store_true", help="write into an existing, non-empty output directory")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="asph", description="Adaptive SPH + particle-mesh gravity (Shapiro et al. 1996).",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"asph {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("run", help="make the initial conditions, evolve, write snapshots and the figure",
                       description="Make the scene's initial conditions, evolve them with the engine, write "
                                   "HDF5 snapshots at the scene's output times (&time outputs) and draw the "
                                   "scene's figure. Writes <out>/scene.nml (the resolved scene), <out>/ic.h5, "
                                   "<out>/<prefix>_NNN.h5 and <out>/<name>.png.")
    _add_scene_args(p)
    _add_out_args(p)
    p.add_argument("--no-figure", action="store_true", help="skip the figure")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--restart", type=Path, default=None, metavar="DIR",
                   help="continue from the newest good checkpoint DIR/<prefix>_checkpoint.h5 (DIR is also the "
                        "output directory): the same snapshot names and output times; the scene may change only "
                        "t_end, outputs, figure and the checkpoint cadence (docs/restart.md). Exit code 75: the run "
                        "was stopped by SIGTERM/SIGINT after writing a checkpoint; 6: the checkpoint is corrupt")
    p.add_argument("--restart-fallback", action="store_true",
                   help="with --restart: a corrupt newest checkpoint falls back to the previous one")

    p = sub.add_parser("ic", help="write the resolved scene and the initial-condition file only",
                       description="Check the scene and its initial conditions (through the engine, as a run "
                                   "would) and write <out>/scene.nml and <out>/ic.h5, which the standalone "
                                   "program `asphpm` reads.")
    _add_scene_args(p)
    _add_out_args(p)

    p = sub.add_parser("check", help="check a scene and print it resolved (every key, defaults filled in); "
                                     "--stability: run the stability suite",
                       description="Check SCENE and print it resolved (every key, defaults filled in). With "
                                   "--stability (no SCENE) run the stability suite instead (docs/stability.md): "
                                   "Noh in 1D/2D/3D with SPH and ASPH, the strong 1D shock tubes and stream "
                                   "collisions, 1000x compression with ASPH, a collapsing timestep; print each "
                                   "case's numbers against the exact answer and its bound; exit 3 if any case is "
                                   "outside its bound.")
    p.add_argument("scene", type=Path, nargs="?", default=None,
                   help="scene file (a Fortran namelist, e.g. runs/sod1d.nml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="GROUP.KEY=VALUE",
                   help="override one scene key, value in namelist syntax (repeatable), e.g. time.t_end=0.1")
    p.add_argument("--stability", action="store_true", help="run the stability suite and print its table")
    p.add_argument("--quick", action="store_true", help="with --stability: four 1D cases only (a smoke test)")

    p = sub.add_parser("plot", help="draw a figure from a snapshot (ASPH smoothing ellipses)",
                       description="Draw the ASPH smoothing ellipses of a 2D snapshot's gas in a region "
                                   "(Paper I, Fig. 4 style): semi-axes scaled by --scale, coloured by a "
                                   "gas dataset.")
    p.add_argument("snapshot", type=Path, help="a 2D HDF5 snapshot of an ASPH run")
    p.add_argument("--ellipses", action="store_true", required=True, help="draw the smoothing ellipses")
    p.add_argument("--region", type=float, nargs=4, metavar=("X0", "X1", "Y0", "Y1"), default=None,
                   help="the region to draw (default: the central eighth of the box)")
    p.add_argument("--scale", type=float, default=0.15, help="semi-axes drawn as scale x h_k (Paper I: 0.15)")
    p.add_argument("--colour", default="Density", help="gas dataset for the colour (default Density)")
    p.add_argument("--out", type=Path, default=None, help="PNG file (default: <snapshot>_ellipses.png)")

    p = sub.add_parser("compare", help="error metric of a 1D pancake snapshot against the reference solution",
                       description="L1 of log10 T and log10 rho over gas particles against the reference "
                                   "solution (asph.reference.pancake1d, independent of the engine) interpolated "
                                   "to each particle's Lagrangian coordinate: in the shocked region (excluding "
                                   "the unconverged centre |x| < 1e-3 lambda) and in the pre-shock region (where "
                                   "preheating shows); the shock position (midpoint of the velocity jump) and its "
                                   "error in smoothing lengths; the number of pre-shock particles beyond 2 h of the "
                                   "shock hotter than 1.1x their adiabat; and the L1 norms in Paper I's Fig. 1 view ('log d': at "
                                   "200 log-uniform distances from the central plane, 1e-4 lambda to the reference "
                                   "shock, the particles' profile as a log-log plot draws it). See docs/pancake1d.md.")
    p.add_argument("snapshot", type=Path, help="a snapshot of runs/pancake1d.nml (Paper I's 1D pancake)")
    p.add_argument("--reference", nargs="?", const="compute", default="compute", metavar="FILE",
                   help="a stored reference profile (.npz, e.g. tests/data/pancake1d_reference_a1.5.npz); "
                        "without FILE it is computed at the snapshot's a/a_c with --reference-zones zones")
    p.add_argument("--reference-zones", type=int, default=1000, help="zones of the computed reference (1000)")
    p.add_argument("--json", action="store_true", help="print the metric as JSON")

    p = sub.add_parser("info", help="summarise a snapshot or IC file")
    p.add_argument("snapshot", type=Path, help="an HDF5 snapshot written by asph or asphpm")

    p = sub.add_parser("bench", help="print the benchmark table (wall time, throughput, error)",
                       description="Run the Sod shock tubes in 1D, 2D and 3D and print particles, steps, wall "
                                   "seconds, particle-updates and neighbour pairs per second, and the density "
                                   "L1 error against the exact Riemann solution.")
    p.add_argument("--quick", action="store_true", help="smaller problems (a smoke test of the table)")
    p.add_argument("--repeat", type=int, default=1, help="run each case this many times, report the fastest")
    p.add_argument("--pm", action="store_true",
                   help="the PM gravity step instead: one force computation (2D 1024^2 mesh, 512^2 particles; 3D "
                        "128^3, 128^3) by phase, against the bare FFTW transforms (runs under mpirun too)")
    p.add_argument("--pancake2d", action="store_true",
                   help="the 2D tilted pancake (runs/pancake2d_tilted.nml) to a/a_c = 1.5 with SPH and ASPH: steps, "
                        "wall time, shares of hydro, neighbour search and PM, errors (docs/pancake2d.md)")
    p.add_argument("--bins", action="store_true",
                   help="the global step against the time bins (&time timestep), side by side: the 1D pancake (ASPH, "
                        "N = 512), the 2D tilted pancake (ASPH), Sod 1D/2D/3D, the 2D Sedov blast: steps, particle "
                        "updates, fraction active, wall, accuracy, ratios (docs/timebins.md)")

    p.add_argument("--hdm2d", action="store_true",
                   help="the paper-resolution 2D HDM universe (runs/hdm2d.nml) for --budget seconds: how far it "
                        "gets, the phase table, the extrapolated z = 24 -> 0 cost (docs/hdm2d.md; mpirun too)")
    p.add_argument("--budget", type=float, default=180.0, help="--hdm2d: wall seconds to run (default 180)")
    p.add_argument("--no-small", action="store_true",
                   help="--hdm2d: skip the small universe's step count (used for the extrapolation)")
    p.add_argument("--set", action="append", default=[], metavar="GROUP.KEY=VALUE", dest="overrides",
                   help="--hdm2d: a scene override for both universes (repeatable), e.g. "
                        "--set \"time.timestep='bins'\"")

    p = sub.add_parser("study", help="error against wall time of every method: runs, table, frontier figure, fits",
                       description="Run a study (a namelist in runs/studies/, docs/study.md): every combination of "
                                   "the varied scene keys, each run in its own process, judged against the study's "
                                   "reference. Writes <out>/study.csv, study.md, study.json and frontier.png (error "
                                   "against engine wall time, Pareto front marked) and prints the fits error ∝ N^-p, "
                                   "time ∝ N^q and what each halving of the error costs. Runs whose resolved scene "
                                   "and code version the cache holds are not repeated.")
    p.add_argument("study", type=Path, help="study file (e.g. runs/studies/pancake1d.nml)")
    p.add_argument("--out", type=Path, default=None, help="the study's folder (default: out/studies/<name>)")
    p.add_argument("--cache", type=Path, default=None, help="the run cache (default: <out>/cache)")
    p.add_argument("--jobs", type=int, default=1, help="runs at once, each in its own process (default 1)")
    p.add_argument("--repeat", type=int, default=1,
                   help="run each this many times; timings are the minimum (default 1)")
    p.add_argument("--timeout", type=float, default=0.0,
                   help="record a run that takes longer than this many seconds as failed (default: no limit)")
    p.add_argument("--predict", type=float, default=None, metavar="SIZE",
                   help="run nothing: estimate error and wall time of a run at this value of the size key "
                        "(e.g. zeldovich.n_side) from the fits of the study's last results, with the fit's error bar")
    p.add_argument("--list", action="store_true", help="run nothing: list the runs and which are cached")
    p.add_argument("--force", action="store_true", help="write into an existing folder that is not this study's")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="GROUP.KEY=VALUE",
                   help="override one scene key in every run (repeatable; part of each run's cache key)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    p = sub.add_parser("power", help="the matter power spectrum of a snapshot against linear theory",
                       description="P(|n|) of a snapshot's particles (CIC on a periodic mesh, window divided out; "
                                   "asph.analysis.hdm2d.power_spectrum) in shells of |n| = L/lambda, printed and plotted, with "
                                   "the linear prediction (D = a) of the scene's field for ic = 'gaussian_field'.")
    p.add_argument("snapshot", type=Path, help="an HDF5 snapshot (2D or 3D, periodic unit box)")
    p.add_argument("--species", choices=("dm", "gas", "all"), default="dm", help="which particles (default dm)")
    p.add_argument("--mesh", type=int, default=0, help="mesh points per dimension (default: the scene's PM mesh)")
    p.add_argument("--top", type=int, default=64, help="largest shell |n| printed and plotted (default 64)")
    p.add_argument("--out", type=Path, default=None, help="PNG file (default: <snapshot>_power.png)")
    return parser


def _study(args: argparse.Namespace) -> int:
    from . import study as st
    if args.jobs < 1 or args.repeat < 1:
        raise AsphError("--jobs and --repeat must be >= 1")
    study = st.read_study(args.study, args.overrides)        # every check of the study and its runs' scenes
    out = args.out or Path("out") / "studies" / study.name
    cache = args.cache or out / "cache"
    if args.list:
        print(st.list_runs(study, cache), end="")
        return 0
    if args.predict is not None:
        table = st.load_results(out, study)
        fitted = st.fits(table, study.metric, study.fit_from)
        if not fitted:
            raise AsphError(f"study '{study.name}': no variant has successful runs at two sizes to fit")
        name = st.METRIC_NAMES.get(study.metric, study.metric)
        print(f"asph: study {study.name}: predicted at {study.size_key or 'size'} = {args.predict:g} "
              f"(fits of {out / 'study.json'}; x/ is the fit's 1-sigma error bar as a factor)")
        for p in st.predict(fitted, args.predict):
            bar = lambda f: f" (x/ {f:.2f})" if f == f else " (no error bar: two points)"  # noqa: E731
            note = ", extrapolated" if p["extrapolated"] else ""
            print(f"  {p['variant']:24} N = {p['n_gas']:.0f}: {name} = {p['error']:.3g}{bar(p['error_factor'])}, "
                  f"wall {p['wall_s']:.3g} s{bar(p['wall_factor'])}{note}")
        return 0
    table = st.run_study(study, out, cache, jobs=args.jobs, repeat=args.repeat, timeout=args.timeout,
                         progress=not args.no_progress, force=args.force)
    paths = st.write_outputs(study, table, out, cache)
    done = sum(1 for r in table if not r.get("cached"))
    failed = [r for r in table if r.get("status") != "ok"]
    print(f"asph: study {study.name}: {len(table)} runs ({done} run now, {len(table) - done} from the cache, "
          f"{len(failed)} failed) against {study.reference_label}")
    print(json.loads(paths["json"].read_text())["sentence"][0].upper()
          + json.loads(paths["json"].read_text())["sentence"][1:] + ".")
    for label, path in paths.items():
        print(f"asph: {label}: {path}")
    return 3 if failed else 0


def _run(args: argparse.Namespace, write_only_inputs: bool) -> int:
    from .driver import Run, check_out_dir, default_out
    from .scene import Scene
    scene = Scene.read(args.scene, args.overrides)
    restart = getattr(args, "restart", None)
    if getattr(args, "restart_fallback", False) and restart is None:
        raise AsphError("--restart-fallback needs --restart DIR")
    if restart is not None:          # the run's own directory: its snapshots are continued
        out = restart
        run = Run(scene, restart=restart, fallback=args.restart_fallback)
    else:
        out = args.out or default_out(scene)
        check_out_dir(out, args.force)
        run = Run(scene)
        run.write_inputs(out)
    if write_only_inputs:
        if run.rank == 0:
            ngas = run.gas0.n if run.gas0 is not None else 0
            ndm = run.dm0.n if run.dm0 is not None else 0
            print(f"asph: wrote {out / 'scene.nml'} and {out / scene['scene']['ic_file']} "
                  f"({ngas} gas, {ndm} dark-matter particles)")
        return 0
    result = run.evolve(out, progress=not args.no_progress, figure=not args.no_figure)
    if run.rank == 0:
        clock = "a" if scene.comoving else "t"
        print(f"asph: {scene.name}: {result.steps} steps to {clock} = {run.sim.time:g} in {result.wall:.2f} s "
              f"({run.sim.active_physics()})")
        print(f"asph: snapshots: {', '.join(str(p) for p in result.snapshots)}")
        if result.figure is not None:
            print(f"asph: figure: {result.figure}")
        total, kinds = run.sim.warnings()          # also in every snapshot's /Code Warnings
        if total:
            print(f"asph: the run raised {total} warnings:\n" + "\n".join(f"  {k}" for k in kinds), file=sys.stderr)
    run.close()
    return 0


def _compare(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from .analysis import pancake_errors
    from .figures.pancake1d import print_pancake_errors
    from .reference.profiles import is_paper_pancake, pancake_reference
    from .reference.pancake1d import Profile
    from .scene import Scene
    from .snapshot import read_snapshot
    if not args.snapshot.is_file():
        raise AsphError(f"snapshot '{args.snapshot}' does not exist")
    snap = read_snapshot(args.snapshot)
    scene = Scene.from_text(snap.scene_text)
    if not is_paper_pancake(scene):
        raise AsphError(f"{args.snapshot}: not Paper I's 1D pancake (runs/pancake1d.nml): no reference for it")
    a_over_ac = snap.time / float(scene["zeldovich"]["a_c"])
    if args.reference == "compute":
        ref = pancake_reference(round(a_over_ac, 6), Path(args.snapshot).resolve().parent, args.reference_zones)
    else:
        ref = Profile.load(args.reference)
        if abs(ref.a_over_ac - a_over_ac) > 1e-6 * a_over_ac:
            raise AsphError(f"the reference is at a/a_c = {ref.a_over_ac:g}, the snapshot at {a_over_ac:g}")
    g = snap.gas
    err = pancake_errors(scene, np.asarray(g["Coordinates"])[:, 0], np.asarray(g["Velocities"])[:, 0],
                         np.asarray(g["ParticleIDs"]), np.asarray(g["Density"]), np.asarray(g["InternalEnergy"]),
                         np.asarray(g["SmoothingLength"]), ref)
    row = err.as_dict() | {"wall_s": float(sum(v for k, v in snap.code.items() if k.startswith("Timer_")))}
    if args.json:
        print(json.dumps(row, indent=2))
    else:
        print(f"{args.snapshot}: a/a_c = {a_over_ac:.4g}, {scene.active_physics()}")
        print_pancake_errors({scene.name: row})
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "run":
            return _run(args, write_only_inputs=False)
        if args.command == "ic":
            return _run(args, write_only_inputs=True)
        if args.command == "check" and args.stability:
            if args.scene is not None:
                raise AsphError("asph check --stability runs the built-in suite: give no SCENE")
            from .stability import main as stability_main
            return stability_main(quick=args.quick)
        if args.command == "check":
            from .scene import Scene
            if args.scene is None:
                raise AsphError("asph check needs a SCENE (or --stability)")
            scene = Scene.read(args.scene, args.overrides)
            print(scene.to_text(), end="")
            return 0
        if args.command == "plot":
            from .figures import plots
            if not args.snapshot.is_file():
                raise AsphError(f"snapshot '{args.snapshot}' does not exist")
            out = args.out or args.snapshot.with_name(args.snapshot.stem + "_ellipses.png")
            try:
                path = plots.ellipses_figure(args.snapshot, out, tuple(args.region) if args.region else None,
                                             args.scale, args.colour)
            except (ValueError, KeyError) as exc:
                raise AsphError(str(exc)) from None
            print(f"asph: figure: {path}")
            return 0
        if args.command == "study":
            return _study(args)
        if args.command == "compare":
            return _compare(args)
        if args.command == "info":
            from . import snapshot
            if not args.snapshot.is_file():
                raise AsphError(f"snapshot '{args.snapshot}' does not exist")
            print(snapshot.summarise(str(args.snapshot)))
            return 0
        if args.command == "bench" and args.pm:
            from .bench.pm import main as bench_pm_main
            return bench_pm_main(quick=args.quick, repeat=args.repeat)
        if args.command == "bench" and args.bins:
            from .bench.bins import main as bench_bins_main
            return bench_bins_main(quick=args.quick, repeat=args.repeat)
        if args.command == "power":
            from .figures.hdm2d import power_command
            return power_command(args.snapshot, args.species, args.mesh, args.top, args.out)
        if args.command == "bench" and args.hdm2d:
            from .bench.hdm2d import main as bench_hdm2d_main
            return bench_hdm2d_main(budget=args.budget, small=not args.no_small, overrides=args.overrides)
        if args.command == "bench" and args.pancake2d:
            from .bench.hydro import pancake2d as bench_pancake2d
            return bench_pancake2d(quick=args.quick, repeat=args.repeat)
        if args.command == "bench":
            from .bench.hydro import main as bench_main
            return bench_main(quick=args.quick, repeat=args.repeat)
    except FortranError as exc:
        print(f"asph: error: {exc}", file=sys.stderr)
        if exc.crash_dump is not None:
            print(f"asph: crash dump: {exc.crash_dump}", file=sys.stderr)
        return 2 if exc.is_input_error else 3
    except CheckpointError as exc:
        print(f"asph: error: {exc}", file=sys.stderr)
        return 6
    except (SceneError, AsphError) as exc:
        print(f"asph: error: {exc}", file=sys.stderr)
        return 2
    return 1


if __name__ == "__main__":
    sys.exit(main())
