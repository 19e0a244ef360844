#!/usr/bin/env python3
"""Are the answers unchanged?  Snapshots of a few scenes from both drivers, compared bit for bit.

    python tools/snapshot_identity.py make DIR [RANKS]  # run the scenes into DIR (before a change)
    python tools/snapshot_identity.py compare A B   # every particle dataset and its attributes
    python tools/snapshot_identity.py rel A B       # the largest relative difference per file

`make` runs sod1d, sod1d_asph, pancake1d (N = 64), the small 2D tilted pancake (32^2 + 32^2,
mesh 64, to a/a_c = 0.5) and two scenes with time bins (a small sedov2d, pancake1d) with the Python driver (`asph run`, h5py writer) and with asphpm
(`asph ic` + asphpm, the Fortran writer; under `mpirun -np RANKS` when RANKS > 1, which
moves particle records between ranks).  `compare` checks that the two trees hold the same
files, each with the same groups and datasets, every dataset equal in dtype, shape and every
byte, and every dataset attribute equal; /Code (timers, versions) is provenance, not the answer,
and is left out.  Exit status 1 on any difference.  A refactoring that claims "nothing changes
in the answers" runs `make` on the old commit, `make` on the new, and `compare`.  A change
that claims "the answers change by round-off only" (a different order of the pair sums)
runs `rel`: per file, the largest difference of any floating-point particle dataset
relative to that dataset's largest magnitude, the particles matched by ParticleIDs (the
order of the particles may change too).
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENES = {
    "sod1d": ("sod1d", []),
    "sod1d_asph": ("sod1d_asph", []),
    "pancake1d": ("pancake1d", ["zeldovich.n_side=64"]),
    "pancake2d_small": ("pancake2d_tilted", ["zeldovich.n_side=32", "pm.n_mesh=64",
                                             "time.outputs=0.07142857142857142",
                                             "time.t_end=0.07142857142857142"]),
    # and the time bins' per-particle state (SPH; ASPH with dark matter and sheet gravity)
    "sedov2d_bins": ("sedov2d", ["sedov.n_side=32", "time.outputs=0.01", "time.t_end=0.01"]),
    "pancake1d_bins": ("pancake1d", ["zeldovich.n_side=64", "time.timestep='bins'"]),
}


def _sets(overrides: list[str]) -> list[str]:
    return [arg for o in overrides for arg in ("--set", o)]


def make(out: Path, ranks: int = 1) -> None:
    asphpm = ROOT / "build" / "cp311" / "asphpm"
    launch = ["mpirun", "-np", str(ranks)] if ranks > 1 else []
    for label, (scene, overrides) in SCENES.items():
        nml = str(ROOT / "runs" / f"{scene}.nml")
        py = out / label / "python"
        subprocess.run([sys.executable, "-m", "asph", "run", nml, "--out", str(py), "--no-figure",
                        "--no-progress", *_sets(overrides)], check=True)
        fo = out / label / "asphpm"
        subprocess.run([sys.executable, "-m", "asph", "ic", nml, "--out", str(fo), *_sets(overrides)], check=True)
        subprocess.run([*launch, str(asphpm), str(fo / "scene.nml"), "--out", str(fo)], check=True,
                       stdout=subprocess.DEVNULL)
        print(f"{label}: done")


def _attrs(obj: h5py.HLObject) -> dict[str, bytes]:
    return {k: np.asarray(v).tobytes() + str(np.asarray(v).dtype).encode() for k, v in obj.attrs.items()}


def _compare_file(a: Path, b: Path) -> list[str]:
    bad: list[str] = []
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        names_a: list[str] = []
        names_b: list[str] = []
        fa.visit(names_a.append)
        fb.visit(names_b.append)
        skip = ("Code",)
        keep_a = sorted(n for n in names_a if not n.startswith(skip))
        keep_b = sorted(n for n in names_b if not n.startswith(skip))
        if keep_a != keep_b:
            bad.append(f"{a.name}: objects differ: {sorted(set(keep_a) ^ set(keep_b))}")
        for name in keep_a:
            if name not in fb:
                continue
            oa, ob = fa[name], fb[name]
            if isinstance(oa, h5py.Dataset):
                x, y = oa[()], ob[()]
                if x.dtype != y.dtype or x.shape != y.shape or np.asarray(x).tobytes() != np.asarray(y).tobytes():
                    bad.append(f"{a.name}:/{name}: values differ")
            if _attrs(oa) != _attrs(ob):
                bad.append(f"{a.name}:/{name}: attributes differ")
    return bad


def compare(a: Path, b: Path) -> int:
    files_a = sorted(p.relative_to(a) for p in a.rglob("*.h5"))
    files_b = sorted(p.relative_to(b) for p in b.rglob("*.h5"))
    bad: list[str] = []
    if files_a != files_b:
        bad.append(f"files differ: {sorted(set(files_a) ^ set(files_b))}")
    n = 0
    for rel in files_a:
        if (b / rel).exists():
            bad += [f"{rel.parent}/{line}" for line in _compare_file(a / rel, b / rel)]
            n += 1
    for line in bad:
        print(line)
    print(f"{n} files compared, {len(bad)} differences")
    return 1 if bad else 0


def _by_id(f: h5py.File) -> dict[str, np.ndarray]:
    """Every floating-point particle dataset, its rows in ascending ParticleIDs."""
    out: dict[str, np.ndarray] = {}
    for group in (k for k in f if k.startswith("PartType")):
        order = np.argsort(f[group]["ParticleIDs"][()])
        for name, ds in f[group].items():
            if ds.dtype.kind == "f":
                out[f"{group}/{name}"] = ds[()][order]
    return out


def relative(a: Path, b: Path) -> int:
    files = sorted(p.relative_to(a) for p in a.rglob("*.h5"))
    worst_all = 0.0
    for rel in files:
        with h5py.File(a / rel, "r") as fa, h5py.File(b / rel, "r") as fb:
            da, db = _by_id(fa), _by_id(fb)
        if sorted(da) != sorted(db) or any(da[k].shape != db[k].shape for k in da):
            print(f"{rel}: datasets differ")
            return 1
        worst, where = 0.0, ""
        for k in da:
            scale = float(np.max(np.abs(da[k]))) if da[k].size else 0.0
            if scale == 0.0:
                continue
            d = float(np.max(np.abs(da[k] - db[k]))) / scale
            if d > worst:
                worst, where = d, k
        worst_all = max(worst_all, worst)
        print(f"{rel}: {worst:.2e} {where}")
    print(f"{len(files)} files, largest relative difference {worst_all:.2e}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) in (3, 4) and sys.argv[1] == "make":
        make(Path(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) == 4 else 1)
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(Path(sys.argv[2]), Path(sys.argv[3])))
    elif len(sys.argv) == 4 and sys.argv[1] == "rel":
        sys.exit(relative(Path(sys.argv[2]), Path(sys.argv[3])))
    else:
        print(__doc__)
        sys.exit(2)
